"""slotvla_bench.failure_trace: what a closed-loop pick-and-place episode reached, read from the simulator."""

from __future__ import annotations

import numpy as np
import pytest

from slotvla.libero.protocol import DUMMY_ACTION


@pytest.fixture(scope="module")
def task_env():
    from slotvla.libero.env import initial_states, make_env, parse_task_list
    from slotvla.libero.process_setup import prepare_libero_process

    prepare_libero_process()
    task = parse_task_list("libero_object", "4")[0]  # chocolate pudding into the basket
    env = make_env(task, cameras=(), image_size=128)
    yield task, env, initial_states(task)[0]
    env.close()


def _scripted(actions_of):
    """An actor whose action depends only on the step count."""

    def start(task, env, trial):
        count = {"t": 0}

        def act(obs):
            count["t"] += 1
            return actions_of(count["t"])

        return act

    return start


@pytest.mark.sim
def test_the_expert_succeeds_and_is_traced_through_every_phase(task_env):
    from slotvla_bench.failure_trace import expert_actor, trace_episode

    task, env, init = task_env
    row = trace_episode(env, expert_actor(), task, init, 0)
    assert row["kind"] == "success" and row["success"]
    assert row["object"] == "chocolate_pudding_1" and row["target"] == "basket_1"
    assert row["first_close"]["nearest"] == "chocolate_pudding_1"
    assert row["first_close"]["hand_above_object_top_m"] < 0  # shut around the object, not above it
    assert row["lift_max_m"] > 0.1 and row["carry_hand_z_median_m"] > 0.15
    assert row["first_open_while_lifted"]["object_to_target_xy_m"] < 0.08  # let go over the basket
    assert row["object_to_target_xy_end_m"] < 0.08


@pytest.mark.sim
def test_a_gripper_shut_in_the_air_is_told_from_one_that_never_shut(task_env):
    from slotvla_bench.failure_trace import trace_episode

    task, env, init = task_env
    still = trace_episode(env, _scripted(lambda t: np.asarray(DUMMY_ACTION)), task, init, 0)
    assert still["kind"] == "never_grasped" and still["first_close"] is None
    assert still["lift_max_m"] < 0.03 and still["steps"] == 280
    shut = trace_episode(env, _scripted(lambda t: np.r_[np.zeros(6), 1.0 if t > 5 else -1.0]), task, init, 0)
    assert shut["kind"] == "shut_early"
    assert shut["first_close"]["step"] == 5 and shut["first_close"]["hand_above_object_top_m"] > 0.05
