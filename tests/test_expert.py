"""The scripted expert: goal parsing (no simulator) and a real libero_object episode (physics only)."""

from __future__ import annotations

import numpy as np
import pytest

from slotvla.libero.goals import OpenDrawer, PickPlace, TurnOn, UnsupportedTask, plan_from_goal


def test_plan_from_goal_reads_libero_predicates():
    plan = plan_from_goal([["In", "alphabet_soup_1", "basket_1_contain_region"], ["on", "bowl_1", "plate_1"]])
    assert plan == [PickPlace("alphabet_soup_1", "basket_1_contain_region", "in"), PickPlace("bowl_1", "plate_1", "on")]
    drawer = "wooden_cabinet_1_middle_region"
    assert plan_from_goal([["open", drawer]]) == [OpenDrawer(drawer)]
    assert plan_from_goal([["turnon", "flat_stove_1"]]) == [TurnOn("flat_stove_1")]
    with pytest.raises(UnsupportedTask, match="predicate"):
        plan_from_goal([["stack", "a", "b", "c"]])


@pytest.mark.sim
def test_expert_solves_a_libero_object_task_from_its_first_initial_state():
    from slotvla.data.rollout import run_episode
    from slotvla.libero.env import initial_states, make_env, suite_tasks
    from slotvla.libero.expert import ScriptedExpert

    # butter: the flattest object of the suite, grasped a centimetre above the floor
    task = next(t for t in suite_tasks("libero_object") if "butter" in t.name)
    env = make_env(task, cameras=())
    try:
        expert = ScriptedExpert.for_task(task, env)
        assert expert.cameras == ()
        episode = run_episode(env, expert, task, initial_states(task)[0], 0)
    finally:
        env.close()
    assert episode.success, f"expert failed after {episode.steps} steps"
    assert episode.actions.shape[1] == 7
    assert np.all(np.abs(episode.actions) <= 1.0)  # OSC_POSE inputs are clipped to [-1, 1]
    assert set(np.unique(episode.actions[:, 6])) <= {-1.0, 1.0}


@pytest.mark.sim
def test_expert_refuses_tasks_it_cannot_script():
    from slotvla.libero.env import make_env, suite_tasks
    from slotvla.libero.expert import ScriptedExpert

    for name in ("turn_on_the_stove", "push_the_plate_to_the_front_of_the_stove"):
        task = next(t for t in suite_tasks("libero_goal") if t.name == name)
        env = make_env(task, cameras=())
        try:
            env.reset()
            with pytest.raises(UnsupportedTask, match=name):
                ScriptedExpert.for_task(task, env)
        finally:
            env.close()
