"""Replay LIBERO-layout demos with RGB, depth and instance segmentation into LIBERO+ files (numpy + h5py).

One output file per task, written by one worker, one episode at a time (resumable):

    {out}/{suite}/{task_name}.hdf5
      attrs: suite, task_name, instruction, camera, image_size,
             objects (JSON list, objects[g] has instance id g + 1), relevant (JSON list of bools)
      data/demo_N/   attrs: source, source_demo, init_index, frames, complete
        rgb        (T, H, W, 3) uint8      upright
        depth      (T, H, W)    float16    metres, 0 outside every object's mask
        instance   (T, H, W)    uint8      0 background, g + 1 object g (stable over the episode)
        boxes      (T, G, 4)    float32    cx, cy, w, h in [0, 1] of the upright image
        box_valid  (T, G)       bool       object g is visible in frame t
        actions    (T, 7)       float32    env units, no-ops removed (OpenVLA's rule)
        proprio    (T, 8)       float32    slotvla.libero.proprio
        states     (T, S)       float64    the replayed simulator states
        frame_index(T,)         int64      index of the frame in the source demo
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from slotvla.data import demo_file
from slotvla.data.instances import boxes_from_ids, merge_segmentation, object_table
from slotvla.data.noop import kept_frames
from slotvla.data.pool_events import emit

IMAGE_CHUNK = 1  # frames per HDF5 chunk: a window read decompresses only the frames it needs


@dataclass(frozen=True)
class AnnotateJob:
    """One task's share of a `slotvla annotate` run."""

    source: str  # a demo file in LIBERO's layout
    out: str
    per_task: int  # demos annotated at most (the first ones in the file)
    camera: str = "agentview"
    image_size: int = 128


def plus_path(out: str | Path, suite: str, task_name: str) -> Path:
    return Path(out) / suite / f"{task_name}.hdf5"


def run_job(job: AnnotateJob) -> dict:
    """Annotate the first `per_task` demos of one source file; returns counts and seconds."""

    with demo_file.open_h5(job.source) as src:
        task = demo_file.task_of_file(src)
        keys = demo_file.demo_keys(src)[: job.per_task]
    path = plus_path(job.out, task.suite, task.name)
    path.parent.mkdir(parents=True, exist_ok=True)
    done = complete_demos(path)
    todo = [k for k in keys if k not in done]
    result = {"task": task.name, "suite": task.suite, "demos": 0, "frames": 0, "seconds": 0.0}
    if not todo:
        emit(("skip", task.name, len(keys)))
        return result
    from slotvla.libero.env import make_env, place_fixtures

    cpu_mark = time.process_time()  # this worker's CPU seconds: the env's creation counts in the first demo
    env = make_env(task, cameras=(job.camera,), image_size=job.image_size, depth=True, segmentation="instance")
    env.reset()
    inner = env.env
    table = object_table(inner, inner.parsed_problem)
    start = time.perf_counter()
    # The output file is opened per episode, so a training run may read finished episodes meanwhile.
    with demo_file.open_h5(path, "a") as out:
        out.attrs.update(
            suite=task.suite,
            task_name=task.name,
            instruction=task.instruction,
            camera=job.camera,
            image_size=job.image_size,
            objects=json.dumps(list(table.names)),
            relevant=json.dumps(list(table.relevant)),
        )
    for key in todo:
        # Read one demo and let go of the file: `slotvla demos` may still be appending to it.
        with demo_file.open_h5(job.source) as src:
            demo = {k: np.asarray(src["data"][key][k]) for k in ("actions", "states")}
            init_index = int(src["data"][key].attrs.get("init_index", -1))
            fixtures = src["data"][key].attrs.get("fixtures")
        if fixtures is not None:  # where the fixtures stood when it was recorded (LIBERO's own files lack it)
            place_fixtures(env, json.loads(fixtures))
        frames = annotate_demo(env, demo, table.lut, len(table.names), job.camera)
        with demo_file.open_h5(path, "a") as out:
            data = out.require_group("data")
            if key in data:  # an interrupted earlier try
                del data[key]
            write_episode(data.create_group(key), frames)
            g = data[key]
            g.attrs.update(source=str(job.source), source_demo=key, frames=len(frames["actions"]))
            g.attrs["init_index"] = init_index
            cpu_now = time.process_time()
            g.attrs["cpu_s"] = cpu_now - cpu_mark  # what this demo's annotation cost, kept with it across runs
            cpu_mark = cpu_now
            g.attrs["complete"] = True  # set last: a crash before this re-does the demo
        result["demos"] += 1
        result["frames"] += len(frames["actions"])
        emit(("demo", task.name, len(frames["actions"])))
    result["seconds"] = time.perf_counter() - start
    env.close()
    return result


def annotate_demo(env, demo, lut: np.ndarray, n_objects: int, camera: str) -> dict[str, np.ndarray]:
    """Render every kept frame of one demo (`actions`, `states`); returns the arrays `write_episode` stores."""
    from robosuite.utils.camera_utils import get_real_depth_map

    from slotvla.libero.images import upright
    from slotvla.libero.proprio import proprio_from_obs

    actions = np.asarray(demo["actions"])
    states = np.asarray(demo["states"])
    keep = kept_frames(actions)
    out: dict[str, list] = {k: [] for k in ("rgb", "depth", "instance", "boxes", "box_valid", "proprio")}
    for t in keep:
        obs = env.regenerate_obs_from_state(states[t])
        ids = upright(merge_segmentation(obs[f"{camera}_segmentation_instance"], lut))  # (H, W)
        depth = upright(get_real_depth_map(env.env.sim, obs[f"{camera}_depth"])[..., 0])  # (H, W) metres
        boxes, valid = boxes_from_ids(ids, n_objects)
        out["rgb"].append(upright(obs[f"{camera}_image"]))
        out["depth"].append(np.where(ids > 0, depth, 0.0).astype(np.float16))
        out["instance"].append(ids)
        out["boxes"].append(boxes)
        out["box_valid"].append(valid)
        out["proprio"].append(proprio_from_obs(obs))
    arrays = {k: np.stack(v) for k, v in out.items()}
    arrays["actions"] = actions[keep].astype(np.float32)
    arrays["states"] = states[keep]
    arrays["frame_index"] = keep
    return arrays


def write_episode(g, frames: dict[str, np.ndarray]) -> None:
    """Store one episode's arrays in group `g`: images chunked per frame, the rest gzip-compressed."""
    for key, value in frames.items():
        if key in ("rgb", "depth", "instance"):  # images: one frame per chunk, fast gzip
            chunks = (IMAGE_CHUNK, *value.shape[1:])
            g.create_dataset(key, data=value, chunks=chunks, compression="gzip", compression_opts=1)
        else:
            g.create_dataset(key, data=value, compression="gzip", compression_opts=4)


def recorded_cpu_s(path: Path) -> tuple[float, int]:
    """(CPU seconds, frames) of the complete demos of a LIBERO+ file whose cost was recorded, over
    every run that wrote them."""
    cpu, frames = 0.0, 0
    with demo_file.open_h5(path, "r") as f:
        data = f.get("data", {})
        for key in data:
            attrs = data[key].attrs
            if attrs.get("complete", False) and "cpu_s" in attrs:
                cpu += float(attrs["cpu_s"])
                frames += int(attrs["frames"])
    return cpu, frames


def complete_demos(path: Path) -> set[str]:
    """Episode keys of a LIBERO+ file that were written to the end."""
    if not path.exists():
        return set()
    with demo_file.open_h5(path, "r") as f:
        data = f.get("data", {})
        return {k for k in data if data[k].attrs.get("complete", False)}
