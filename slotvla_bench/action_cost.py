"""What a policy's own actions cost the simulator, against the zero action `slotvla eval-bench` compares with.

    python -m slotvla_bench.action_cost [--checkpoint checkpoints/slotvla-orc-tiny] [--suite libero_object]
                                        [--task 1] [--trials 8] [--steps 60]

`slotvla eval-bench` divides the served rate by the zero action's, which holds the arm still. A policy
moves it: the controller works, the arm and what it touches add contacts. So part of the served run's
deficit is not serving at all. This runs, in one process and with no server, each trial from one
initial state and numpy seed: first closed loop with the checkpoint's greedy actions (the model stepped
in-process between env steps) to record them, then, timed, the zero action and an open-loop replay of
the recorded actions, with a camera and without one (physics only), so that the difference splits into
physics and rendering. Only `env.step` is timed (CPU seconds of this process, the render thread
included), as medians over the trials. The replays run without the model in between; the closed
loop's own step time is reported beside them, and what it adds over the replay is the model's
disturbance (caches it evicts). Zero and
replay swap order every other trial, so that the machine's drift hits both. Every replay must end in
the closed loop's final state (`replay_state_max_abs_diff`). Prints one JSON object.
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np


def _episode_cpu_ms(env, init_state, seed: int, actions) -> tuple[float, list[np.ndarray], np.ndarray]:
    """Mean CPU ms per `env.step` over the policy steps of one episode, the actions taken, and the
    simulator state at the end (flattened).

    Each entry of `actions` is an action, or `act(obs) -> action`, called outside the timed window. The
    protocol's settle steps come first and are not timed.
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
    return cpu / max(1, len(taken)) * 1e3, taken, np.asarray(env.sim.get_state().flatten())


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--checkpoint", default="checkpoints/slotvla-orc-tiny")
    p.add_argument("--suite", default="libero_object")
    p.add_argument("--task", type=int, default=1, help="table number (alphabetical order, from 1)")
    p.add_argument("--trials", type=int, default=8, help="initial states 0..N-1, each run both ways")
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
    rows, drift = [], 0.0
    try:
        for trial in range(args.trials):
            state = [policy.new_episode(task.instruction, seed=trial)]

            def act(obs, state=state):
                images = np.stack([upright(obs[f"{c}_image"]) for c in cameras])[None]  # (1, n_cam, H, W, 3)
                out = policy.step(state, images, proprio_from_obs(obs)[None])
                state[0] = out.states[0]
                return out.actions[0]

            closed_ms, taken, closed_end = _episode_cpu_ms(rendering, inits[trial], trial, [act] * args.steps)
            timed = {}
            for kind in ("zero", "replay") if trial % 2 == 0 else ("replay", "zero"):
                plan = zero if kind == "zero" else taken
                for name, env in (("camera", rendering), ("physics", physics)):
                    timed[kind, name] = _episode_cpu_ms(env, inits[trial], trial, plan)
            for name in ("camera", "physics"):
                drift = max(drift, float(np.abs(timed["replay", name][2] - closed_end).max()))
            rows.append((timed["zero", "camera"][0], timed["replay", "camera"][0], closed_ms,
                         timed["zero", "physics"][0], timed["replay", "physics"][0]))
    finally:
        rendering.close()
        physics.close()
    # Medians over trials: this VM has stretches in which every step runs slower, and one such stretch
    # in one trial's zero run would otherwise move the means (a zero run took 134 ms a step, the rest 96-101).
    z, pol, closed, zp, pp = (float(np.median(c)) for c in zip(*rows, strict=True))
    ratio = float(np.median([r[1] / r[0] for r in rows]))
    print(
        json.dumps(
            {
                "checkpoint": args.checkpoint,
                "suite": task.suite,
                "task": task.name,
                "trials": args.trials,
                "steps": args.steps,
                "cameras": list(cameras),
                "image_size": policy.cfg.image_size,
                "zero_env_step_cpu_ms": round(z, 2),
                "policy_env_step_cpu_ms": round(pol, 2),  # the recorded actions replayed, no model between
                "policy_over_zero": round(ratio, 3),  # the median of the trials' ratios
                "closed_loop_env_step_cpu_ms": round(closed, 2),  # the same steps with the model between
                "zero_physics_step_cpu_ms": round(zp, 2),
                "policy_physics_step_cpu_ms": round(pp, 2),
                # what eval-bench's served/zero ratio could reach if serving cost nothing at all
                "served_ratio_ceiling": round(1 / ratio, 3),
                "replay_state_max_abs_diff": drift,
                "each_trial_ms": [[round(x, 2) for x in r] for r in rows],
                "each_trial_columns": ["zero", "policy", "closed_loop", "zero_physics", "policy_physics"],
            }
        )
    )

if __name__ == "__main__":
    main()
