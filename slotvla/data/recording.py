"""One scripted episode in a LIBERO env, recorded as LIBERO's demonstrations record it (numpy only)."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from slotvla.data.action_noise import ActionNoise, NoisyExecution
from slotvla.libero.protocol import DUMMY_ACTION, MAX_POLICY_STEPS, SETTLE_STEPS


@dataclass
class RecordedEpisode:
    """What one scripted episode leaves behind; states[t] is the simulator state before actions[t]."""

    init_index: int
    success: bool
    states: np.ndarray  # (T, state_dim) float64, env.sim.get_state().flatten()
    actions: np.ndarray  # (T, 7) float64
    obs: dict[str, np.ndarray] = field(default_factory=dict)  # LIBERO's low-dim obs keys, (T, d) each
    rewards: np.ndarray | None = None  # (T,)
    dones: np.ndarray | None = None  # (T,)
    fixtures: dict[str, list[float]] | None = None  # env.fixture_poses: no state holds where they stood
    # (T, 7) what ran where `actions` (the expert's clean labels) had noise added; None without noise
    executed_actions: np.ndarray | None = None

    @property
    def steps(self) -> int:
        return len(self.actions)


def record_episode(
    env,
    expert,
    task,
    init_state: np.ndarray,
    init_index: int,
    max_steps: int | None = None,
    reset: bool = True,
    noise: ActionNoise | None = None,
) -> RecordedEpisode:
    """Load `init_state`, let objects settle, then step `expert` until success or the suite's step limit.

    The settle steps are not recorded: the demo starts where a policy would start (DESIGN.md protocol).
    `reset`: call `env.reset()` first, as LIBERO does before loading a fixed state; False for a state just
    drawn by `sampled_initial_state`, whose reset left the fixtures where that state has them.
    `noise`: run the expert's actions with this noise added (`slotvla.data.action_noise`), drawn from a
    generator seeded by `init_index`, and record the clean ones.
    """
    from slotvla.libero.env import fixture_poses

    max_steps = MAX_POLICY_STEPS[task.suite] if max_steps is None else max_steps
    if reset:
        env.reset()  # `make_env`'s reset also clears the grippers' last command, as a fresh env has it
    obs = env.set_init_state(init_state)
    fixtures = fixture_poses(env)
    for _ in range(SETTLE_STEPS):
        obs, _, _, _ = env.step(list(DUMMY_ACTION))
    expert.reset(obs)
    noisy = NoisyExecution(noise, np.random.default_rng(init_index)) if noise is not None and noise.active else None
    states, actions, executed, rewards, dones = [], [], [], [], []
    low_dim: dict[str, list[np.ndarray]] = {k: [] for k in _OBS_KEYS}
    done = False
    for _ in range(max_steps):
        states.append(np.asarray(env.env.sim.get_state().flatten(), dtype=np.float64))
        for key, fn in _OBS_KEYS.items():
            low_dim[key].append(fn(obs))
        action = np.asarray(expert.act(obs), dtype=np.float64)
        run = action if noisy is None else noisy(action)
        obs, reward, done, _ = env.step(run.tolist())
        actions.append(action)
        executed.append(run)
        rewards.append(float(reward))
        dones.append(bool(done))
        if done:
            break
    return RecordedEpisode(
        init_index=init_index,
        success=bool(done),
        states=np.stack(states),
        actions=np.stack(actions),
        obs={k: np.stack(v) for k, v in low_dim.items()},
        rewards=np.asarray(rewards),
        dones=np.asarray(dones, dtype=np.uint8),
        fixtures=fixtures,
        executed_actions=None if noisy is None else np.stack(executed),
    )


def _ee_ori(obs) -> np.ndarray:
    from slotvla.libero.proprio import quat_to_axis_angle

    return quat_to_axis_angle(obs["robot0_eef_quat"])


# LIBERO's demo files carry these under obs/ (images are left out: `slotvla annotate` renders them).
_OBS_KEYS = {
    "ee_pos": lambda o: np.asarray(o["robot0_eef_pos"], dtype=np.float64),
    "ee_ori": _ee_ori,
    "ee_states": lambda o: np.r_[o["robot0_eef_pos"], _ee_ori(o)],
    "gripper_states": lambda o: np.asarray(o["robot0_gripper_qpos"], dtype=np.float64),
    "joint_states": lambda o: np.asarray(o["robot0_joint_pos"], dtype=np.float64),
}
