# SlotVLA policy server image: `slotvla serve` on gRPC port 50051, Prometheus metrics on 9090.
#
# CPU (default):  docker build -t slotvla-serve .
# CUDA:           docker build -t slotvla-serve:cuda \
#                   --build-arg BASE_IMAGE=pytorch/pytorch:2.5.1-cuda12.4-cudnn9-runtime .
#                 (a base image that already has a CUDA build of torch and Python >= 3.11; the torch
#                 step below then keeps it) and run with `--gpus all -e SLOTVLA_DEVICE=cuda`.
# Run:            docker run --rm -p 50051:50051 -p 9090:9090 \
#                   -v "$PWD/checkpoints/slotvla-orc-tiny:/models/checkpoint:ro" slotvla-serve
# Settings are flags after the image name or SLOTVLA_* variables (-e SLOTVLA_TOKEN=..., see
# server/slotvla_server/settings.py); the health check follows either (it reads the ready file).
# Built, run and checked end to end by deploy/container/smoke.sh (podman or Docker; docs/deploy.md).
ARG BASE_IMAGE=python:3.11-slim
FROM ${BASE_IMAGE}

# Where CPU torch wheels come from when the base image has no torch (the default index's Linux
# wheels bundle CUDA and are several GB).
ARG TORCH_INDEX_URL=https://download.pytorch.org/whl/cpu
ARG TORCH_SPEC="torch>=2.4,<3"

ENV PYTHONDONTWRITEBYTECODE=1 \
    PYTHONUNBUFFERED=1 \
    PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1 \
    SLOTVLA_HOST=0.0.0.0 \
    SLOTVLA_PORT=50051 \
    SLOTVLA_METRICS_PORT=9090 \
    SLOTVLA_CHECKPOINT=/models/checkpoint \
    SLOTVLA_READY_FILE=/tmp/slotvla-ready.json

WORKDIR /opt/slotvla

# torch first, in its own layer: it is the big one and changes least
RUN python -c "import torch" 2>/dev/null || pip install --index-url "${TORCH_INDEX_URL}" "${TORCH_SPEC}"

# the package (server, client stubs, model library); the evaluator and simulator are not installed
COPY pyproject.toml README.md ./
COPY proto ./proto
COPY slotvla ./slotvla
COPY client ./client
COPY server ./server
COPY eval_harness ./eval_harness
RUN pip install ".[serve]" && python -c "import slotvla_server.app, slotvla.policy"

# never run as root
RUN useradd --create-home --uid 10001 --shell /usr/sbin/nologin slotvla
USER slotvla

EXPOSE 50051 9090
# SERVING only once the checkpoint is loaded and warmed up (the health service says so). The server
# writes SLOTVLA_READY_FILE (its bound port and TLS certificate) then, so `--port N` or `--tls-cert`
# after the image name is followed too; before the file exists the check fails.
HEALTHCHECK --interval=15s --timeout=5s --start-period=120s --retries=3 \
    CMD ["python", "-m", "slotvla_server.healthcheck"]
ENTRYPOINT ["slotvla", "serve"]
