"""What one LIBERO camera frame costs to render on this machine, and why.

    python -m slotvla_bench.render_cost [--suite libero_object] [--task 1] [--size 128] [--frames 30]

Data production (`slotvla annotate`), evaluation and the main job all render 128 px agentview frames
with MuJoCo through Mesa's llvmpipe, a CPU rasteriser whose vertex stage runs on one thread. Prints
one JSON object: the visual mesh faces the camera draws, and the CPU milliseconds per frame of an
RGB + depth render (what a policy's camera costs), of an instance-segmentation render (what
annotation adds), and of an RGB render with the visual meshes hidden (the scene without them), so
the share of the meshes in a frame's cost can be read off. Then the reflective planes and boxes the
camera draws (MuJoCo draws the whole scene once more, mirrored, for each) and the RGB + depth render
with reflections off, with the share of its pixels that then change: what reflections cost, and that
turning them off would change the images. Also the CPU seconds of an episode's reset
(`env.reset()` and `set_init_state`) with LIBERO's hard reset, which rebuilds the model and its render
context from the XML, against `make_env`'s default soft reset, which leaves the same env.
"""

from __future__ import annotations

import argparse
import json
import time


def cpu_ms_per_frame(render, frames: int) -> float:
    """Mean CPU milliseconds of `render()` over `frames` calls after one warm-up call."""
    render()
    start = time.process_time()
    for _ in range(frames):
        render()
    return round((time.process_time() - start) / frames * 1000, 2)


def reset_cpu_s(env, init_states, resets: int) -> float:
    """Mean CPU seconds of `env.reset()` then `set_init_state`, over `resets` resets after a first one."""
    env.reset()
    start = time.process_time()
    for i in range(resets):
        env.reset()
        env.set_init_state(init_states[i % len(init_states)])
    return round((time.process_time() - start) / resets, 3)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--suite", default="libero_object")
    p.add_argument("--task", type=int, default=1, help="table number (alphabetical order, from 1)")
    p.add_argument("--size", type=int, default=128, help="image height and width in pixels")
    p.add_argument("--frames", type=int, default=30, help="timed renders per measurement")
    p.add_argument("--resets", type=int, default=3, help="timed resets per reset measurement")
    args = p.parse_args()
    if min(args.frames, args.size, args.resets) < 1:
        p.error(f"--frames {args.frames}, --size {args.size} and --resets {args.resets} must all be >= 1")

    from slotvla.libero.env import initial_states, make_env, parse_task_list
    from slotvla.libero.process_setup import prepare_libero_process

    prepare_libero_process()
    import mujoco

    task = parse_task_list(args.suite, str(args.task))[0]
    env = make_env(task, cameras=("agentview",), image_size=args.size, depth=True, segmentation="instance")
    try:
        env.reset()
        env.set_init_state(initial_states(task)[0])
        sim = env.env.sim
        model = sim.model._model
        context = sim._render_context_offscreen  # robosuite's offscreen renderer of this sim
        shown = [g for g in range(model.ngeom) if context.vopt.geomgroup[model.geom_group[g]]]
        meshes = [g for g in shown if model.geom_type[g] == mujoco.mjtGeom.mjGEOM_MESH]
        faces = sum(int(model.mesh_facenum[model.geom_dataid[g]]) for g in meshes)
        size = args.size

        def rgb_depth():
            sim.render(size, size, camera_name="agentview", depth=True)

        def segmentation():
            sim.render(size, size, camera_name="agentview", segmentation=True)

        out = {
            "suite": task.suite,
            "task": task.name,
            "image_size": size,
            "geoms_drawn": len(shown),
            "mesh_geoms_drawn": len(meshes),
            "mesh_faces_drawn": faces,
            "rgb_depth_cpu_ms": cpu_ms_per_frame(rgb_depth, args.frames),
            "segmentation_cpu_ms": cpu_ms_per_frame(segmentation, args.frames),
        }
        groups = sorted({int(model.geom_group[g]) for g in meshes})
        saved = [int(context.vopt.geomgroup[g]) for g in groups]
        for g in groups:
            context.vopt.geomgroup[g] = 0
        out["rgb_depth_without_meshes_cpu_ms"] = cpu_ms_per_frame(rgb_depth, args.frames)
        for g, v in zip(groups, saved, strict=True):
            context.vopt.geomgroup[g] = v

        reflective = (int(mujoco.mjtGeom.mjGEOM_PLANE), int(mujoco.mjtGeom.mjGEOM_BOX))
        out["reflective_geoms_drawn"] = [
            mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_GEOM, g)
            for g in shown
            if int(model.geom_type[g]) in reflective
            and model.geom_matid[g] >= 0
            and model.mat_reflectance[model.geom_matid[g]] > 0
        ]
        with_reflection = sim.render(size, size, camera_name="agentview")  # (H, W, 3) uint8
        flag = mujoco.mjtRndFlag.mjRND_REFLECTION
        was = int(context.scn.flags[flag])
        context.scn.flags[flag] = 0
        try:
            out["rgb_depth_without_reflection_cpu_ms"] = cpu_ms_per_frame(rgb_depth, args.frames)
            without = sim.render(size, size, camera_name="agentview")
        finally:
            context.scn.flags[flag] = was  # as the mesh groups above: put back what the scene had
        out["pixels_changed_without_reflection"] = round(float((with_reflection != without).any(-1).mean()), 4)
    finally:
        env.close()
    for name, hard in (("hard_reset_cpu_s", True), ("soft_reset_cpu_s", False)):
        env = make_env(task, cameras=("agentview",), image_size=args.size, hard_reset=hard)
        try:
            out[name] = reset_cpu_s(env, initial_states(task), args.resets)
        finally:
            env.close()
    print(json.dumps(out))


if __name__ == "__main__":
    main()
