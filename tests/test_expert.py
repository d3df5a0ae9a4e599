"""The scripted expert: goal parsing (no simulator), a libero_object episode and a drawer opening (physics only)."""

from __future__ import annotations

import numpy as np
import pytest

from slotvla.libero.goals import Close, OpenDrawer, PickPlace, TurnOn, UnsupportedTask, plan_from_goal, step_predicate


def test_plan_from_goal_reads_libero_predicates():
    plan = plan_from_goal([["In", "alphabet_soup_1", "basket_1_contain_region"], ["on", "bowl_1", "plate_1"]])
    assert plan == [PickPlace("alphabet_soup_1", "basket_1_contain_region", "in"), PickPlace("bowl_1", "plate_1", "on")]
    drawer = "wooden_cabinet_1_middle_region"
    assert plan_from_goal([["open", drawer]]) == [OpenDrawer(drawer)]
    assert plan_from_goal([["turnon", "flat_stove_1"]]) == [TurnOn("flat_stove_1")]
    with pytest.raises(UnsupportedTask, match="predicate"):
        plan_from_goal([["stack", "a", "b", "c"]])


def test_plan_from_goal_puts_every_close_after_what_goes_inside():
    # libero_10 writes the close first: "(And (Close white_cabinet_1_bottom_region) (In akita_black_bowl_1 ...))"
    drawer = "white_cabinet_1_bottom_region"
    plan = plan_from_goal([["Close", drawer], ["In", "akita_black_bowl_1", drawer]])
    assert plan == [PickPlace("akita_black_bowl_1", drawer, "in"), Close(drawer)]
    plan = plan_from_goal([["In", "white_yellow_mug_1", "microwave_1_heating_region"], ["Close", "microwave_1"]])
    assert plan[-1] == Close("microwave_1")
    # two sub-goals of one kind keep the BDDL's order; a knob keeps its place among them
    stove = "flat_stove_1_cook_region"
    plan = plan_from_goal([["On", "moka_pot_1", stove], ["On", "moka_pot_2", stove], ["Turnon", "flat_stove_1"]])
    assert plan == [PickPlace("moka_pot_1", stove, "on"), PickPlace("moka_pot_2", stove, "on"), TurnOn("flat_stove_1")]


def test_step_predicate_is_the_goal_predicate_it_came_from():
    goal = [["on", "porcelain_mug_1", "plate_1"], ["close", "microwave_1"], ["open", "cabinet_1_top_region"],
            ["turnon", "flat_stove_1"], ["in", "black_book_1", "desk_caddy_1_back_contain_region"]]
    assert sorted(step_predicate(s) for s in plan_from_goal(goal)) == sorted(goal)


@pytest.mark.sim
def test_expert_solves_a_libero_object_task_from_its_first_initial_state():
    from slotvla.data.recording import record_episode
    from slotvla.libero.env import initial_states, make_env, suite_tasks
    from slotvla.libero.expert import ScriptedExpert

    # butter: the flattest object of the suite, grasped a centimetre above the floor
    task = next(t for t in suite_tasks("libero_object") if "butter" in t.name)
    env = make_env(task, cameras=())
    try:
        expert = ScriptedExpert.for_task(task, env)
        assert expert.cameras == ()
        episode = record_episode(env, expert, task, initial_states(task)[0], 0)
    finally:
        env.close()
    assert episode.success, f"expert failed after {episode.steps} steps"
    assert episode.actions.shape[1] == 7
    assert np.all(np.abs(episode.actions) <= 1.0)  # OSC_POSE inputs are clipped to [-1, 1]
    assert set(np.unique(episode.actions[:, 6])) <= {-1.0, 1.0}


@pytest.mark.sim
def test_expert_hooks_the_middle_drawer_open_from_its_first_initial_state():
    from slotvla.data.recording import record_episode
    from slotvla.libero.env import initial_states, make_env, suite_tasks
    from slotvla.libero.expert import ScriptedExpert

    task = next(t for t in suite_tasks("libero_goal") if t.name == "open_the_middle_drawer_of_the_cabinet")
    env = make_env(task, cameras=())
    try:
        expert = ScriptedExpert.for_task(task, env)
        episode = record_episode(env, expert, task, initial_states(task)[0], 0, max_steps=150)
        opened = -env.env.sim.data.qpos[env.env.sim.model.get_joint_qpos_addr("wooden_cabinet_1_middle_level")]
    finally:
        env.close()
    assert episode.success, f"drawer {opened:.3f} m out after {episode.steps} steps (LIBERO's Open needs 0.14)"
    assert opened > 0.14
    assert set(np.unique(episode.actions[:, 6])) == {1.0}  # hooked with closed fingers, never grasped


def _libero_10_task(name: str):
    from slotvla.libero.env import suite_tasks

    return next(t for t in suite_tasks("libero_10") if t.name.endswith(name))


@pytest.mark.sim
def test_expert_lights_the_stove_then_carries_the_moka_pot_by_its_handle():
    # libero_10: two sub-goals, a knob then a place; the pot (8 cm across) is too wide for the fingers
    from slotvla.data.recording import record_episode
    from slotvla.libero.env import make_env, sampled_initial_state
    from slotvla.libero.expert import ScriptedExpert

    task = _libero_10_task("turn_on_the_stove_and_put_the_moka_pot_on_it")
    env = make_env(task, cameras=(), hard_reset=False)
    try:
        expert = ScriptedExpert.for_task(task, env)
        assert expert.plan == [TurnOn("flat_stove_1"), PickPlace("moka_pot_1", "flat_stove_1_cook_region", "on")]
        assert expert._by_handle == {"moka_pot_1"}
        episode = record_episode(env, expert, task, sampled_initial_state(env, 1000), 1000, reset=False)
        holds = [expert.holds(step) for step in expert.plan]
    finally:
        env.close()
    assert episode.success, f"expert failed after {episode.steps} steps; steps holding: {holds}"
    assert holds == [True, True]


@pytest.mark.sim
def test_expert_puts_the_bowl_in_the_open_drawer_and_pushes_it_shut():
    from slotvla.data.recording import record_episode
    from slotvla.libero.env import make_env, sampled_initial_state
    from slotvla.libero.expert import ScriptedExpert

    task = _libero_10_task("put_the_black_bowl_in_the_bottom_drawer_of_the_cabinet_and_close_it")
    env = make_env(task, cameras=(), hard_reset=False)
    try:
        expert = ScriptedExpert.for_task(task, env)
        region = "white_cabinet_1_bottom_region"
        assert expert.plan == [PickPlace("akita_black_bowl_1", region, "in"), Close(region)]
        episode = record_episode(env, expert, task, sampled_initial_state(env, 1003), 1003, reset=False)
        slide = env.env.sim.data.qpos[env.env.sim.model.get_joint_qpos_addr("white_cabinet_1_bottom_level")]
    finally:
        env.close()
    assert episode.success, f"expert failed after {episode.steps} steps, drawer joint at {slide:.3f}"
    assert slide > 0.0  # LIBERO's Close: the slide at or past its closed end


@pytest.mark.sim
def test_expert_lifts_the_bowl_out_of_the_top_drawer_past_the_cabinet_and_the_drawer_wall():
    # libero_spatial: sampled state 1002 stands the bowl's rim 2 mm in front of the cabinet's top panel
    # (lifted straight up, it caught under it and slipped out); from 1003 the lift left it below the open
    # drawer's front wall, which pulled it out of the fingers on the way to the plate
    from slotvla.data.recording import record_episode
    from slotvla.libero.env import make_env, sampled_initial_state, suite_tasks
    from slotvla.libero.expert import ScriptedExpert

    name = "pick_up_the_black_bowl_in_the_top_drawer_of_the_wooden_cabinet_and_place_it_on_the_plate"
    task = next(t for t in suite_tasks("libero_spatial") if t.name == name)
    env = make_env(task, cameras=(), hard_reset=False)
    try:
        expert = ScriptedExpert.for_task(task, env)
        outcomes = {}
        for index in (1002, 1003):
            episode = record_episode(env, expert, task, sampled_initial_state(env, index), index, reset=False)
            outcomes[index] = (episode.success, episode.steps)
    finally:
        env.close()
    assert all(ok for ok, _ in outcomes.values()), f"(success, steps) per sampled state: {outcomes}"


@pytest.mark.sim
def test_expert_puts_the_mug_in_the_microwave_by_its_handle_and_shuts_the_door():
    # libero_10: the hand cannot follow the mug in under the microwave's ceiling, so the mug is held by
    # its handle, set down inside the front edge from in front of the opening, and pushed in
    from slotvla.data.recording import record_episode
    from slotvla.libero.env import make_env, sampled_initial_state
    from slotvla.libero.expert import ScriptedExpert

    task = _libero_10_task("put_the_yellow_and_white_mug_in_the_microwave_and_close_it")
    env = make_env(task, cameras=(), hard_reset=False)
    try:
        expert = ScriptedExpert.for_task(task, env)
        region = "microwave_1_heating_region"
        assert expert.plan == [PickPlace("white_yellow_mug_1", region, "in"), Close("microwave_1")]
        assert expert._by_handle == {"white_yellow_mug_1"} and expert._through_door == {expert.plan[0]}
        episode = record_episode(env, expert, task, sampled_initial_state(env, 1000), 1000, reset=False)
        holds = [expert.holds(step) for step in expert.plan]
    finally:
        env.close()
    assert episode.success, f"expert failed after {episode.steps} steps in phase {expert.phase!r}; holding: {holds}"
