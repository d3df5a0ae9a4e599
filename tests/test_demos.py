"""`slotvla demos` on one real task: LIBERO's HDF5 layout, replay metadata, resume."""

from __future__ import annotations

import json

import h5py
import numpy as np
import pytest

from slotvla.data import demo_file
from slotvla.data.demos import DemoJob, run_job, success_table


def test_task_of_an_original_libero_file_comes_from_its_bddl_file_name(tmp_path):
    # Original LIBERO demo files carry only bddl_file_name (with their own path prefix).
    path = tmp_path / "put_the_bowl_on_the_plate_demo.hdf5"
    with h5py.File(path, "w") as f:
        f.create_group("data").attrs["bddl_file_name"] = "libero/bddl_files/libero_goal/put_the_bowl_on_the_plate.bddl"
    with h5py.File(path, "r") as f:
        task = demo_file.task_of_file(f)
    assert (task.suite, task.name) == ("libero_goal", "put_the_bowl_on_the_plate")
    with h5py.File(path, "a") as f:
        f["data"].attrs["bddl_file_name"] = "x/libero_goal/no_such_task.bddl"
    with h5py.File(path, "r") as f, pytest.raises(ValueError, match="no_such_task"):
        demo_file.task_of_file(f)


@pytest.mark.sim
def test_demo_file_layout_and_resume(tmp_path):
    from slotvla.libero.env import suite_tasks

    task = next(t for t in suite_tasks("libero_goal") if t.name == "put_the_bowl_on_the_plate")
    job = DemoJob(str(tmp_path), "libero_goal", task.task_id, per_task=1, max_tries=3)
    first = run_job(job)
    assert first["new_demos"] == 1
    path = demo_file.demo_path(tmp_path, "libero_goal", task.name)
    with h5py.File(path, "r") as f:
        data = f["data"]
        assert json.loads(data.attrs["problem_info"])["language_instruction"] == task.instruction
        assert json.loads(data.attrs["env_args"])["env_kwargs"]["controller"] == "OSC_POSE"
        assert data.attrs["bddl_file_name"] == f"libero_goal/{task.bddl_file}"
        assert demo_file.task_of_file(f) == task
        demo = data["demo_0"]
        T = demo.attrs["num_samples"]
        assert demo["actions"].shape == (T, 7)
        assert demo["states"].shape[0] == T and demo["dones"][-1] == 1
        for key in ("ee_pos", "ee_ori", "gripper_states", "joint_states"):
            assert demo["obs"][key].shape[0] == T
        # the first stored state is the initial state after the settle steps, so it differs from the raw one
        assert demo.attrs["init_index"] == 0
        assert np.isfinite(demo["states"][:]).all()
    assert demo_file.tries(path)[0][0] is True
    cpu_s, costed = demo_file.recorded_cpu_s(path)
    assert costed == first["new_tries"] and cpu_s > 0  # the try's cost stays with the file
    again = run_job(job)  # resumes: nothing left to do
    assert again["new_tries"] == 0
    assert demo_file.recorded_cpu_s(path) == (cpu_s, costed)
    rows = success_table(tmp_path)
    assert rows[0]["task"] == task.name and rows[0]["succeeded"] == rows[0]["tried"] == 1
    sample = tmp_path / "sample" / path.name
    assert demo_file.copy_demos(path, sample, first=5) == 1
    assert demo_file.tries(sample) == demo_file.tries(path)
    with h5py.File(sample, "r") as f, h5py.File(path, "r") as g:
        assert np.array_equal(f["data/demo_0/states"][:], g["data/demo_0/states"][:])


@pytest.mark.sim
def test_sampled_initial_states_are_reproducible_and_never_an_evaluation_state(tmp_path):
    from slotvla.libero.env import initial_states, make_env, sampled_initial_state, suite_tasks

    task = suite_tasks("libero_object")[0]
    env = make_env(task, cameras=(), hard_reset=False)
    try:
        np.random.seed(7)
        expected_next = np.random.random()
        np.random.seed(7)
        a, b, a_again = (sampled_initial_state(env, i) for i in (1000, 1001, 1000))
        assert np.random.random() == expected_next  # the caller's generator is left as it was
        with pytest.raises(ValueError, match="below 1000"):
            sampled_initial_state(env, 3)
    finally:
        env.close()
    assert np.array_equal(a, a_again) and not np.array_equal(a, b)
    fixed = initial_states(task)
    assert a.shape == fixed.shape[1:]
    assert min(np.abs(a - f).max() for f in fixed) > 1e-3

    job = DemoJob(str(tmp_path), "libero_object", task.task_id, per_task=1, max_tries=2, init_states="sampled")
    assert run_job(job)["new_demos"] == 1
    path = demo_file.demo_path(tmp_path, "libero_object", task.name)
    assert sorted(demo_file.tries(path)) == [1000]
    with h5py.File(path, "r") as f:
        assert f["data/demo_0"].attrs["init_index"] == 1000
    assert success_table(tmp_path)[0]["tried"] == 1  # the first states tried, whatever their indices


@pytest.mark.sim
def test_a_sampled_state_with_objects_on_a_fixture_replays_the_same_episode():
    """Bowls in a drawer and on a cabinet are placed from the fixture's pose, which no state holds, and the
    gripper's command outlives a reset: the same index must still give the same state and the same steps,
    with the bowl in the drawer as the BDDL's initial state says."""
    from slotvla.data.recording import record_episode
    from slotvla.libero.env import make_env, parse_task_list, sampled_initial_state
    from slotvla.libero.expert import ScriptedExpert
    from slotvla.libero.protocol import DUMMY_ACTION, SETTLE_STEPS

    task = parse_task_list("libero_spatial", "3")[0]  # the bowl in the top drawer of the cabinet
    env = make_env(task, cameras=(), hard_reset=False)
    try:
        expert = ScriptedExpert.for_task(task, env)
        runs = []
        for i in (1000, 1001, 1000):
            state = sampled_initial_state(env, i)
            runs.append((state, record_episode(env, expert, task, state, i, max_steps=30, reset=False)))
        env.set_init_state(runs[0][0])
        for _ in range(SETTLE_STEPS):
            env.step(list(DUMMY_ACTION))
        assert env.env._eval_predicate(["in", "akita_black_bowl_1", "wooden_cabinet_1_top_region"])
    finally:
        env.close()
    (a, first), (b, other), (a_again, again) = runs
    assert np.array_equal(a, a_again) and not np.array_equal(a, b)
    assert np.array_equal(first.states, again.states)
    assert first.fixtures == again.fixtures != other.fixtures


@pytest.mark.sim
def test_a_demo_replays_step_for_step_with_its_fixtures_put_back():
    from slotvla.data.recording import record_episode
    from slotvla.libero.env import make_env, parse_task_list, place_fixtures, sampled_initial_state
    from slotvla.libero.expert import ScriptedExpert

    task = parse_task_list("libero_spatial", "3")[0]
    env = make_env(task, cameras=(), hard_reset=False)
    try:
        demo = record_episode(env, ScriptedExpert.for_task(task, env), task, sampled_initial_state(env, 1000), 1000,
                              max_steps=40, reset=False)
        sampled_initial_state(env, 1001)  # the fixtures move
        replayed = {}
        for put_back in (False, True):
            if put_back:
                place_fixtures(env, demo.fixtures)
            env.set_init_state(demo.states[30])
            for t in range(30, 39):
                env.step(demo.actions[t].tolist())
            replayed[put_back] = np.array(env.get_sim_state())
    finally:
        env.close()
    assert np.allclose(replayed[True], demo.states[39], atol=1e-6)
    assert not np.allclose(replayed[False], demo.states[39], atol=1e-6)


def test_a_first_state_below_the_sampled_range_is_refused_before_any_work(tmp_path):
    import subprocess
    import sys

    cmd = [sys.executable, "-m", "slotvla.cli", "demos", "--suite", "libero_object", "--init-states", "sampled",
           "--first-state", "500", "--out", str(tmp_path / "demos")]
    out = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
    assert out.returncode == 2
    assert "--first-state 500: sampled initial states start at 1000" in out.stderr
    assert not (tmp_path / "demos").exists()
