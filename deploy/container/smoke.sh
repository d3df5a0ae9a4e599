#!/usr/bin/env bash
# Build the server image, run it with a committed checkpoint, wait until its health check passes, step
# a 5-step episode from the host with the Python client, stop it with SIGTERM and check it exited 0.
#
#   deploy/container/smoke.sh        Docker when a daemon answers, else podman (rootful)
#
# Environment: ENGINE=docker|podman, IMAGE (slotvla-serve:smoke), CHECKPOINT (checkpoints/slotvla-orc-tiny),
# PORT (the host's gRPC port; a free one by default), PYTHON (a host Python with grpcio, protobuf and
# numpy; the client is taken from client/), KEEP_IMAGE=1 keeps the image, TORCH_WHEEL (a CPU torch wheel
# for the build; podman only). The last line printed is one JSON object: base_s (making the base image,
# 0 when it was there), build_s, image_bytes, serving_s (container start to its first passing health
# check), episode_steps, exit_code.
#
# What a Debian machine without registry access needs, handled here for podman:
# - the Dockerfile's FROM (python:3.11-slim) is made with mmdebstrap and `podman import` when missing
#   (Debian bookworm's Python 3.11 with pip allowed to install system-wide, as in the real image);
# - a private containers.conf through CONTAINERS_CONF: nofile and nproc ulimits within the host's hard
#   limits (podman's defaults are refused), runc (crun refuses hybrid cgroups), cgroupfs and file events (no
#   systemd);
# - the host's CA bundle is mounted into the RUN steps, so pip trusts what the host trusts;
# - torch is the host's CPU wheel (pip's find-links, or TORCH_WHEEL), given through the existing
#   TORCH_SPEC build argument and mounted into the build, so pip never resolves a CUDA build;
# - --format docker, or podman drops the HEALTHCHECK; with no systemd its timer never runs, so the
#   check is run with `podman healthcheck run`.
set -euo pipefail

ROOT="$(cd "$(dirname "$0")/../.." && pwd)"
IMAGE="${IMAGE:-slotvla-serve:smoke}"
CHECKPOINT="$(cd "${CHECKPOINT:-$ROOT/checkpoints/slotvla-orc-tiny}" && pwd)"
PYTHON="${PYTHON:-python3}"
NAME="slotvla-smoke-$$"
CPORT=46430  # given as a flag after the image name: the health check must follow it, not 50051
BASE="$(sed -n 's/^ARG BASE_IMAGE=//p' "$ROOT/Dockerfile")"
WORK="$(mktemp -d)"
now() { date +%s.%N; }
since() { awk -v a="$1" -v b="$(now)" 'BEGIN { printf "%.1f", b - a }'; }
say() { echo "smoke: $*" >&2; }

if [[ -z "${ENGINE:-}" ]]; then
    if command -v docker >/dev/null && docker info >/dev/null 2>&1; then ENGINE=docker
    elif command -v podman >/dev/null; then ENGINE=podman
    else say "neither a Docker daemon nor podman here (Debian: apt-get install podman runc mmdebstrap)"; exit 2
    fi
fi
PORT="${PORT:-$("$PYTHON" -c 'import socket; s = socket.socket(); s.bind(("127.0.0.1", 0)); print(s.getsockname()[1])')}"

cleanup() {
    "$ENGINE" rm -f "$NAME" >/dev/null 2>&1 || true
    [[ "${KEEP_IMAGE:-0}" == 1 ]] || "$ENGINE" rmi -f "$IMAGE" >/dev/null 2>&1 || true
    rm -rf "$WORK"
}
trap cleanup EXIT

build_args=()
base_s=0  # making the base image, when it had to be made
if [[ "$ENGINE" == podman ]]; then
    # podman's default rlimits (nofile and nproc 1048576) exceed the hard limits of a machine where
    # root lacks CAP_SYS_RESOURCE; its monitor (conmon) runs with at most 32768 processes
    nproc=$(ulimit -Hu); [[ "$nproc" == unlimited || "$nproc" -gt 32768 ]] && nproc=32768
    cat >"$WORK/containers.conf" <<CONF
[containers]
default_ulimits = ["nofile=$(ulimit -Hn):$(ulimit -Hn)", "nproc=$nproc:$nproc"]
[engine]
runtime = "runc"
cgroup_manager = "cgroupfs"
events_logger = "file"
CONF
    export CONTAINERS_CONF="$WORK/containers.conf"
    if ! podman image exists "$BASE"; then
        command -v mmdebstrap >/dev/null || { say "no $BASE image and no mmdebstrap to make one"; exit 2; }
        say "making $BASE locally with mmdebstrap (Debian bookworm, python3.11)"
        t0=$(now)
        mmdebstrap --quiet --variant=minbase --include=python3,python3-pip,python-is-python3 \
            --customize-hook='rm -f "$1"/usr/lib/python3*/EXTERNALLY-MANAGED' \
            --customize-hook='rm -rf "$1"/var/lib/apt/lists/* "$1"/var/cache/apt/*' \
            bookworm "$WORK/base.tar" http://deb.debian.org/debian
        podman import --change 'ENV=PATH=/usr/local/sbin:/usr/local/bin:/usr/sbin:/usr/bin:/sbin:/bin' \
            --change 'CMD=["python3"]' "$WORK/base.tar" "docker.io/library/$BASE" >/dev/null
        rm -f "$WORK/base.tar"
        base_s=$(since "$t0")
    fi
    build_args+=(--pull=never --format docker)
    for ca in /etc/ssl/certs/ca-certificates.crt /etc/pki/tls/certs/ca-bundle.crt; do
        if [[ -f "$ca" ]]; then build_args+=(-v "$ca:/etc/ssl/certs/ca-certificates.crt:ro"); break; fi
    done
    wheel="${TORCH_WHEEL:-}"
    if [[ -z "$wheel" ]]; then
        for dir in ${PIP_FIND_LINKS:-} $("$PYTHON" -m pip config get global.find-links 2>/dev/null || true); do
            wheel="$(ls "${dir#file://}"/torch-*+cpu-cp311-*.whl 2>/dev/null | sort -V | tail -1 || true)"
            [[ -n "$wheel" ]] && break
        done
    fi
    if [[ -n "$wheel" ]]; then
        build_args+=(-v "$(dirname "$wheel"):/wheels:ro" --build-arg "TORCH_SPEC=/wheels/$(basename "$wheel")"
                     --build-arg "TORCH_INDEX_URL=https://pypi.org/simple")
    fi
fi

say "building $IMAGE with $ENGINE"
t0=$(now)
"$ENGINE" build "${build_args[@]}" -t "$IMAGE" -f "$ROOT/Dockerfile" "$ROOT" >&2
build_s=$(since "$t0")
image_bytes=$("$ENGINE" image inspect --format '{{.Size}}' "$IMAGE")
[[ "$("$ENGINE" image inspect --format '{{json .Config.Healthcheck}}' "$IMAGE")" == *healthcheck* ]] \
    || { say "the image has no HEALTHCHECK (podman needs --format docker)"; exit 1; }

say "starting $NAME: host port $PORT -> $CPORT, $CHECKPOINT mounted"
t0=$(now)
"$ENGINE" run -d --name "$NAME" -p "127.0.0.1:$PORT:$CPORT" -v "$CHECKPOINT:/models/checkpoint:ro" \
    "$IMAGE" --port "$CPORT" --max-batch 4 >/dev/null
healthy() {
    if [[ "$ENGINE" == podman ]]; then podman healthcheck run "$NAME" >/dev/null 2>&1
    else [[ "$(docker inspect --format '{{.State.Health.Status}}' "$NAME")" == healthy ]]
    fi
}
until healthy; do
    if [[ "$("$ENGINE" inspect --format '{{.State.Running}}' "$NAME")" != true ]]; then
        "$ENGINE" logs "$NAME" >&2; say "the container stopped before it was healthy"; exit 1
    fi
    if [[ "$(since "$t0" | cut -d. -f1)" -gt 300 ]]; then
        "$ENGINE" logs "$NAME" >&2; say "not healthy after 300 s"; exit 1
    fi
    sleep 1
done
serving_s=$(since "$t0")
say "healthy after ${serving_s} s; stepping an episode from the host"

steps=$(PYTHONPATH="$ROOT/client${PYTHONPATH:+:$PYTHONPATH}" "$PYTHON" - "127.0.0.1:$PORT" <<'PY'
import sys

import numpy as np
from slotvla_client import PolicyClient

with PolicyClient(sys.argv[1], timeout_s=30) as client:
    info = client.model_info()
    size = info.image_size
    images = {cam: np.zeros((size, size, 3), np.uint8) for cam in info.cameras}
    with client.start_episode("put the bowl on the plate", seed=0) as episode:
        for _ in range(5):
            result = episode.act(images, np.zeros(info.proprio_dim, np.float32))
            assert result.values.shape == (info.action_dim,), result.values.shape
    print(episode.end())
PY
)
[[ "$steps" == 5 ]] || { say "the episode took $steps steps, expected 5"; exit 1; }

say "SIGTERM"
"$ENGINE" kill --signal TERM "$NAME" >/dev/null
exit_code=$("$ENGINE" wait "$NAME" | tail -1)
"$ENGINE" logs "$NAME" 2>&1 | tail -3 >&2
[[ "$exit_code" == 0 ]] || { say "the server exited $exit_code after SIGTERM, expected 0"; exit 1; }
"$ENGINE" logs "$NAME" 2>&1 | grep -q "stopped after draining" || { say "no drain in the log"; exit 1; }
printf '{"engine": "%s", "base_s": %.1f, "build_s": %.1f, "image_bytes": %d, "serving_s": %.1f, "episode_steps": %d, "exit_code": %d}\n' \
    "$ENGINE" "$base_s" "$build_s" "$image_bytes" "$serving_s" "$steps" "$exit_code"
