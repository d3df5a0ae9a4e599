"""What a policy's own actions cost the simulator, against the zero action `slotvla eval-bench` compares with.

    python -m slotvla_bench.action_cost [--checkpoint checkpoints/slotvla-orc-tiny] [--suite libero_object]
                                        [--task 1] [--trials 4] [--steps 60]

`slotvla eval-bench` divides the served rate by the zero action's, which holds the arm still. A policy
moves it: the controller works, the arm and what it touches add contacts. So part of the served run's
deficit is not serving at all. This runs, in one process and with no server, each trial twice from the
same initial state and numpy seed: once with the zero action, once with the checkpoint's greedy actions
(stepped in-process, outside the timed window), and times only `env.step` (CPU seconds of this process,
the render thread included). The policy's actions are then replayed on a physics-only env from the same
state, with the zero action alike, to split the difference between physics and rendering. The two
kinds alternate per trial so that the machine's drift hits both. Prints one JSON object.
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np


def _episode_cpu_ms(env, init_state, seed: int, actions) -> tuple[float, list[np.ndarray]]:
    """Mean CPU ms per `env.step` over the policy steps of one episode, and the actions taken.

    `actions(obs) -> action` is called outside the timed window; the protocol's settle steps come first
    and are not timed.
    """
    from slotvla.libero.protocol import DUMMY_ACTION, SETTLE_STEPS

    np.random.seed(seed)  # a reset draws fixture poses from numpy's global generator
    env.reset()
    obs = env.set_init_state(init_state)
    for _ in range(SETTLE_STEPS):
        obs, _, _, _ = env.step(np.asarray(DUMMY_ACTION, dtype=np.float64))
    cpu, taken = 0.0, []
    for action in actions:
        a = np.asarray(action(obs) if callable(action) else action, dtype=np.float64)
        taken.append(a)
        start = time.process_time()
        obs, _, _, _ = env.step(a)
        cpu += time.process_time() - start
    return cpu / max(1, len(taken)) * 1e3, taken


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--checkpoint", default="checkpoints/slotvla-orc-tiny")
    p.add_argument("--suite", default="libero_object")
    p.add_argument("--task", type=int, default=1, help="table number (alphabetical order, from 1)")
    p.add_argument("--trials", type=int, default=4, help="initial states 0..N-1, each run both ways")
    p.add_argument("--steps", type=int, default=60, help="timed policy steps per episode")
    args = p.parse_args()
    if min(args.trials, args.steps) < 1:
        p.error(f"--trials {args.trials} and --steps {args.steps} must both be >= 1")

    from slotvla.libero.env import initial_states, make_env, parse_task_list
    from slotvla.libero.process_setup import prepare_libero_process

    prepare_libero_process()
    import torch
    from slotvla_eval.policies import proprio_from_obs, upright

    from slotvla.libero.protocol import DUMMY_ACTION
    from slotvla.policy import SlotVLAPolicy

    torch.set_num_threads(1)  # the model runs between timed steps; keep it off the render thread's core
    policy = SlotVLAPolicy.from_checkpoint(args.checkpoint)
    cameras = tuple(policy.cfg.cameras)
    task = parse_task_list(args.suite, str(args.task))[0]
    inits = initial_states(task)
    rendering = make_env(task, cameras=cameras, image_size=policy.cfg.image_size)
    physics = make_env(task, cameras=(), image_size=policy.cfg.image_size)
    zero = [np.asarray(DUMMY_ACTION, dtype=np.float64)] * args.steps
    rows = []
    try:
        for trial in range(args.trials):
            state = [policy.new_episode(task.instruction, seed=trial)]

            def act(obs, state=state):
                images = np.stack([upright(obs[f"{c}_image"]) for c in cameras])[None]  # (1, n_cam, H, W, 3)
                out = policy.step(state, images, proprio_from_obs(obs)[None])
                state[0] = out.states[0]
                return out.actions[0]

            zero_ms, _ = _episode_cpu_ms(rendering, inits[trial], trial, zero)
            policy_ms, taken = _episode_cpu_ms(rendering, inits[trial], trial, [act] * args.steps)
            zero_physics_ms, _ = _episode_cpu_ms(physics, inits[trial], trial, zero)
            policy_physics_ms, _ = _episode_cpu_ms(physics, inits[trial], trial, taken)
            rows.append((zero_ms, policy_ms, zero_physics_ms, policy_physics_ms))
    finally:
        rendering.close()
        physics.close()
    z, pol, zp, pp = (float(np.mean(c)) for c in zip(*rows, strict=True))
    print(json.dumps({
        "checkpoint": args.checkpoint, "suite": task.suite, "task": task.name, "trials": args.trials,
        "steps": args.steps, "cameras": list(cameras), "image_size": policy.cfg.image_size,
        "zero_env_step_cpu_ms": round(z, 2),
        "policy_env_step_cpu_ms": round(pol, 2),
        "policy_over_zero": round(pol / z, 3),
        "zero_physics_step_cpu_ms": round(zp, 2),
        "policy_physics_step_cpu_ms": round(pp, 2),
        # what eval-bench's served/zero ratio could reach if serving cost nothing at all
        "served_ratio_ceiling": round(z / pol, 3),
        "each_trial_ms": [[round(x, 2) for x in r] for r in rows],
    }))


if __name__ == "__main__":
    main()
