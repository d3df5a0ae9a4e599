"""Where a checkpoint's pick-and-place episodes go wrong: the phases each closed-loop episode reached.

    python -m slotvla_bench.failure_trace --checkpoint checkpoints/main_table/libero_object/clean_only/orc \\
        [--suite libero_object] [--tasks all] [--trials 0,1] [--slot-reset 0]

A success rate says how often, not why. This runs each trial as `slotvla eval` does (trial i from the
suite's fixed initial state i, the settle steps, at most the suite's policy steps, greedy actions), in
one process with the model stepped in-process, and reads the simulator between steps: for the goal's
first `on` / `in` predicate, the object to move and the body owning the target, it reports how near the
hand came to the object, when and where the gripper was first commanded shut (and which object was
nearest then), how high the object was lifted, how high it was carried on its way to the target, where
the gripper was first opened again while holding it, and how far from the target it ended. One JSON
object per episode on stdout, then a summary of the failure kinds:

- `never_grasped`: the object never left its place;
- `shut_early`: ... because the gripper was first commanded shut more than 5 cm above the object;
- `dropped_or_missed`: lifted, but it ended farther than 8 cm from the target (in xy);
- `not_released`: it ended within 8 cm of the target, still held or not inside it.

`--slot-reset N` starts the slots afresh every N steps (0: carried over the whole episode, as served),
to tell a carryover that drifts over hundreds of steps from one that holds.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import sys
from collections import Counter
from dataclasses import replace

import numpy as np

NEAR_XY_M = 0.08  # an object within this of the target (xy) counts as brought there
HIGH_CLOSE_M = 0.05  # a first close this far above the object's top is "in the air"
LIFTED_M = 0.03  # an object this much above its start has been lifted


def _owner(scene, region: str) -> str:
    """The object or fixture a goal's target names or owns (`basket_1_contain_region` -> `basket_1`)."""
    names = sorted(scene.env.obj_body_id, key=len, reverse=True)
    for name in names:
        if region == name or region.startswith(name + "_"):
            return name
    raise ValueError(f"goal target {region!r}: no object or fixture in the scene owns it")


def checkpoint_actor(policy, slot_reset: int = 0):
    """`start(task, env, trial) -> act(obs)` for a SlotVLAPolicy stepped in-process, batch 1."""
    from slotvla.libero.images import upright
    from slotvla.libero.proprio import proprio_from_obs

    cameras = tuple(policy.cfg.cameras)

    def start(task, env, trial: int):
        memory = {"state": policy.new_episode(task.instruction, seed=trial), "t": 0}

        def act(obs) -> np.ndarray:
            images = np.stack([upright(obs[f"{c}_image"]) for c in cameras])[None]  # (1, n_cam, H, W, 3)
            out = policy.step([memory["state"]], images, proprio_from_obs(obs)[None])
            memory["state"], memory["t"] = out.states[0], memory["t"] + 1
            if slot_reset and memory["t"] % slot_reset == 0:
                memory["state"] = replace(memory["state"], slots=None)
            return out.actions[0]

        return act

    return start


def expert_actor():
    """`start(task, env, trial) -> act(obs)` for the scripted expert that made the demos (privileged state)."""
    from slotvla.libero.expert import ScriptedExpert

    def start(task, env, trial: int):
        expert = ScriptedExpert.for_task(task, env)
        expert.reset()
        return expert.act

    return start


def trace_episode(env, start_actor, task, init_state, trial: int) -> dict:
    """Run one trial closed loop with the actor `start_actor` gives; return what it reached (module docstring)."""
    from slotvla.libero.protocol import DUMMY_ACTION, MAX_POLICY_STEPS, SETTLE_STEPS
    from slotvla.libero.scene import Scene

    goal = next(p for p in env.env.parsed_problem["goal_state"] if p[0].lower() in ("on", "in"))
    obj = goal[1]
    np.random.seed(trial)  # a reset draws fixture poses from numpy's global generator (as the evaluator)
    env.reset()
    obs = env.set_init_state(init_state)
    for _ in range(SETTLE_STEPS):
        obs, _, _, _ = env.step(np.asarray(DUMMY_ACTION, dtype=np.float64))
    scene = Scene(env)
    target = _owner(scene, goal[2])
    others = [n for n in scene.env.obj_body_id if n not in (obj, target)]
    start, top0 = scene.body_pos(obj), scene.box(obj).hi[2]
    act = start_actor(task, env, trial)
    first_close = first_open_held = None
    hand_xy_min, lift_max, carry_z = np.inf, 0.0, []
    done, steps = False, 0
    for t in range(MAX_POLICY_STEPS[task.suite]):
        action = np.asarray(act(obs), dtype=np.float64)
        obs, _, done, _ = env.step(np.asarray(action, dtype=np.float64))
        steps = t + 1
        hand, pos = scene.eef_pos(), scene.body_pos(obj)
        hand_xy_min = min(hand_xy_min, float(np.linalg.norm(hand[:2] - pos[:2])))
        lift = float(pos[2] - start[2])
        lift_max = max(lift_max, lift)
        if lift > LIFTED_M:
            carry_z.append(float(hand[2]))
        if first_close is None and action[6] > 0:
            dists = {n: float(np.linalg.norm(scene.body_pos(n)[:2] - hand[:2])) for n in [obj, *others]}
            nearest = min(dists, key=dists.get)
            first_close = {"step": t, "hand_above_object_top_m": round(float(hand[2] - top0), 3),
                           "hand_to_object_xy_m": round(dists[obj], 3), "nearest": nearest}
        if first_open_held is None and first_close is not None and action[6] < 0 and lift > LIFTED_M:
            first_open_held = {"step": t, "object_to_target_xy_m":
                               round(float(np.linalg.norm(pos[:2] - scene.body_pos(target)[:2])), 3),
                               "hand_z_m": round(float(hand[2]), 3)}
        if done:
            break
    end_xy = float(np.linalg.norm(scene.body_pos(obj)[:2] - scene.body_pos(target)[:2]))
    if done:
        kind = "success"
    elif lift_max <= LIFTED_M:
        high = first_close is not None and first_close["hand_above_object_top_m"] > HIGH_CLOSE_M
        kind = "shut_early" if high else "never_grasped"
    elif end_xy > NEAR_XY_M:
        kind = "dropped_or_missed"
    else:
        kind = "not_released"
    return {
        "task": task.name, "trial": trial, "success": bool(done), "steps": steps, "kind": kind,
        "object": obj, "target": target,
        "hand_to_object_xy_min_m": round(hand_xy_min, 3),
        "first_close": first_close,
        "lift_max_m": round(lift_max, 3),
        "carry_hand_z_median_m": round(float(np.median(carry_z)), 3) if carry_z else None,
        "first_open_while_lifted": first_open_held,
        "object_to_target_xy_end_m": round(end_xy, 3),
    }


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--checkpoint", help="the policy to trace; without it, the scripted expert (for reference)")
    p.add_argument("--suite", default="libero_object")
    p.add_argument("--tasks", default="all", help="'all' or table numbers like 1,3-5 (alphabetical order)")
    p.add_argument("--trials", default="0", help="comma-separated trial indices (initial states)")
    p.add_argument("--slot-reset", type=int, default=0, help="fresh slots every N steps (0: carried throughout)")
    args = p.parse_args()
    try:
        trials = [int(t) for t in args.trials.split(",")]
    except ValueError:
        p.error(f"--trials {args.trials!r}: expected comma-separated integers such as 0,1")
    if min(trials) < 0 or args.slot_reset < 0:
        p.error(f"--trials {args.trials} and --slot-reset {args.slot_reset} must be >= 0")

    from slotvla.libero.env import initial_states, make_env, parse_task_list
    from slotvla.libero.process_setup import prepare_libero_process

    prepare_libero_process()
    import torch

    from slotvla.policy import SlotVLAPolicy

    torch.set_num_threads(1)
    if args.checkpoint:
        policy = SlotVLAPolicy.from_checkpoint(args.checkpoint)
        actor = checkpoint_actor(policy, args.slot_reset)
        cameras, size = tuple(policy.cfg.cameras), policy.cfg.image_size
    else:
        cameras, size, actor = (), 128, expert_actor()
    rows = []
    with contextlib.redirect_stdout(sys.stderr):  # LIBERO prints; stdout is for the JSON lines
        tasks = parse_task_list(args.suite, args.tasks)
    for task in tasks:
        with contextlib.redirect_stdout(sys.stderr):
            env = make_env(task, cameras=cameras, image_size=size)
            inits = initial_states(task)
        try:
            for trial in trials:
                row = trace_episode(env, actor, task, inits[trial], trial)
                rows.append(row)
                print(json.dumps(row), flush=True)
        finally:
            env.close()
    kinds = Counter(r["kind"] for r in rows)
    carry = [r["carry_hand_z_median_m"] for r in rows if r["carry_hand_z_median_m"] is not None]
    print(json.dumps({"checkpoint": args.checkpoint or "scripted expert", "episodes": len(rows),
                      "slot_reset": args.slot_reset,
                      "kinds": dict(sorted(kinds.items())),
                      "carry_hand_z_median_m": round(float(np.median(carry)), 3) if carry else None}))


if __name__ == "__main__":
    main()
