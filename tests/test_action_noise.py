"""Noise injected into the expert's executed actions (slotvla.data.action_noise) and how a demo file keeps it."""

import json

import numpy as np
import pytest

from slotvla.data import demo_file
from slotvla.data.action_noise import ActionNoise, NoisyExecution
from slotvla.data.recording import RecordedEpisode

OPEN_MOVE = np.array([0.5, -0.2, 0.0, 0.0, 0.0, 0.1, -1.0])


def _run(noise: ActionNoise, clean: np.ndarray, steps: int, seed: int = 0) -> np.ndarray:
    run = NoisyExecution(noise, np.random.default_rng(seed))
    return np.stack([run(clean) for _ in range(steps)])  # (steps, 7)


def test_no_noise_executes_the_clean_action():
    out = _run(ActionNoise(), OPEN_MOVE, 50)
    assert np.array_equal(out, np.tile(OPEN_MOVE, (50, 1)))


def test_motion_noise_has_the_asked_scale_correlation_and_range():
    noise = ActionNoise(sigma=0.3, rho=0.9)
    out = _run(noise, np.r_[np.zeros(6), -1.0], 20000)
    err = out[:, :6]
    assert np.allclose(err[:, :3].std(0), 0.3, rtol=0.15)  # position at sigma
    assert np.allclose(err[:, 3:].std(0), 0.15, rtol=0.15)  # rotation at half of it
    lag1 = np.corrcoef(err[1:, 0], err[:-1, 0])[0, 1]
    assert abs(lag1 - 0.9) < 0.05  # drifts rather than averaging out step to step
    saturated = _run(noise, np.r_[np.ones(6), -1.0], 2000)
    assert saturated[:, :6].max() <= 1.0 and saturated[:, :6].min() < 1.0  # clipped to the action range
    assert np.all(out[:, 6] == -1.0)  # motion noise leaves the gripper alone


def test_gripper_noise_only_shuts_an_open_gripper_for_a_few_steps():
    noise = ActionNoise(gripper_rate=0.05, gripper_max_steps=8)
    out = _run(noise, OPEN_MOVE, 5000)
    shut = out[:, 6] > 0
    assert 0.05 < shut.mean() < 0.4
    # lengths of the runs of wrong closes
    edges = np.flatnonzero(np.diff(np.r_[0, shut.astype(int), 0]))
    lengths = edges[1::2] - edges[::2]
    assert lengths.min() >= 3 and lengths.max() <= 8 * 2  # a new one may start right after one ends
    assert np.array_equal(out[:, :6], np.tile(OPEN_MOVE[:6], (5000, 1)))
    closing = _run(noise, np.r_[OPEN_MOVE[:6], 1.0], 2000)
    assert np.all(closing[:, 6] == 1.0)  # never opens a closed gripper: that would drop what it holds


def test_the_same_seed_gives_the_same_noise():
    noise = ActionNoise(sigma=0.4, gripper_rate=0.02)
    assert np.array_equal(_run(noise, OPEN_MOVE, 100, seed=7), _run(noise, OPEN_MOVE, 100, seed=7))
    assert not np.array_equal(_run(noise, OPEN_MOVE, 100, seed=7), _run(noise, OPEN_MOVE, 100, seed=8))


@pytest.mark.parametrize(
    "kwargs, field",
    [({"sigma": 1.5}, "sigma"), ({"rho": 1.0}, "rho"), ({"gripper_rate": -0.1}, "gripper noise rate"),
     ({"gripper_max_steps": 2}, "max steps")],
)
def test_bad_noise_settings_name_the_field(kwargs, field):
    with pytest.raises(ValueError, match=field):
        ActionNoise(**kwargs)


class _Task:
    name, instruction, suite, task_id = "pick_up_the_thing", "pick up the thing", "libero_object", 0
    problem_folder, bddl_file = "libero_object", "pick_up_the_thing.bddl"


def _episode(executed: np.ndarray | None) -> RecordedEpisode:
    T = 4
    obs = {k: np.zeros((T, d)) for k, d in (("gripper_states", 2), ("ee_pos", 3), ("ee_ori", 3))}
    return RecordedEpisode(1000, True, np.zeros((T, 9)), np.tile(OPEN_MOVE, (T, 1)), obs, np.zeros(T),
                           np.zeros(T, dtype=np.uint8), executed_actions=executed)


def test_a_noisy_demo_keeps_clean_labels_and_what_ran(tmp_path):
    import h5py

    noise = ActionNoise(sigma=0.4).as_dict()
    path = demo_file.demo_path(tmp_path, "libero_object", _Task.name)
    demo_file.init_file(path, _Task, {}, noise)
    ran = np.tile(OPEN_MOVE, (4, 1)) + 0.1
    demo_file.append_episode(path, _episode(ran))
    with h5py.File(path, "r") as f:
        g = f["data/demo_0"]
        assert np.array_equal(g["actions"][:], np.tile(OPEN_MOVE, (4, 1)))
        assert np.array_equal(g["executed_actions"][:], ran)
        assert json.loads(f["data"].attrs["action_noise"]) == noise


def test_a_file_never_mixes_noisy_and_clean_demos(tmp_path):
    path = demo_file.demo_path(tmp_path, "libero_object", _Task.name)
    demo_file.init_file(path, _Task, {})
    demo_file.append_episode(path, _episode(None))
    with pytest.raises(ValueError, match=r"action_noise none.*another --out"):
        demo_file.init_file(path, _Task, {}, ActionNoise(sigma=0.4).as_dict())
    demo_file.init_file(path, _Task, {})  # the same (no) noise resumes
    assert len(demo_file.tries(path)) == 1


@pytest.mark.sim
def test_a_noisy_recording_records_clean_labels_and_the_states_the_noise_reached():
    from slotvla.data.recording import record_episode
    from slotvla.libero.env import make_env, parse_task_list, sampled_initial_state
    from slotvla.libero.expert import ScriptedExpert
    from slotvla.libero.process_setup import prepare_libero_process

    prepare_libero_process()
    task = parse_task_list("libero_object", "4")[0]
    env = make_env(task, cameras=(), hard_reset=False)
    noise = ActionNoise(sigma=0.4, gripper_rate=0.05)
    try:
        init = sampled_initial_state(env, 1000)
        ep = record_episode(env, ScriptedExpert.for_task(task, env), task, init, 1000, max_steps=60, reset=False,
                            noise=noise)
        # what ran, replayed from the same start, goes through the recorded states
        env.env.sim.set_state_from_flattened(ep.states[0])
        env.env.sim.forward()
        for t in range(1, 20):
            env.step(ep.executed_actions[t - 1].tolist())
        reached = np.asarray(env.env.sim.get_state().flatten())
    finally:
        env.close()
    assert ep.executed_actions.shape == ep.actions.shape == (ep.steps, 7)
    assert np.abs(ep.executed_actions[:, :6] - ep.actions[:, :6]).max() > 0.05  # the motion ran noisy
    assert np.all(np.abs(ep.actions[:, :6]) <= 1.0)
    assert np.allclose(reached, ep.states[19], atol=1e-3)
