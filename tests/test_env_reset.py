"""`make_env`'s soft reset leaves an env exactly as LIBERO's hard reset does, episode after episode."""

from __future__ import annotations

import numpy as np
import pytest

pytestmark = pytest.mark.sim


def _episode(env, init_state: np.ndarray, seed: int, actions: np.ndarray) -> dict[str, np.ndarray]:
    """Reset, load `init_state` and step `actions`: the states, images and fixture poses it went through.

    A reset draws the fixtures' poses from numpy's global generator (they are no part of the state), so it
    is seeded first, as the evaluator seeds it for each trial.
    """
    np.random.seed(seed)
    env.reset()
    obs = env.set_init_state(init_state)
    states, images = [], [obs["agentview_image"].copy()]
    for action in actions:
        obs, _, _, _ = env.step(action.tolist())
        states.append(env.env.sim.get_state().flatten().copy())
        images.append(obs["agentview_image"].copy())
    return {"states": np.stack(states), "images": np.stack(images),
            "body_pos": env.env.sim.model.body_pos.copy(), "body_quat": env.env.sim.model.body_quat.copy()}


# libero_goal's drawer task has fixtures (a cabinet with a drawer joint, a stove) that a reset places.
@pytest.mark.parametrize("suite, task_name", [
    ("libero_object", "pick_up_the_alphabet_soup_and_place_it_in_the_basket"),
    ("libero_goal", "open_the_top_drawer_and_put_the_bowl_inside"),
])
def test_soft_reset_gives_the_hard_resets_states_and_images(suite, task_name):
    from slotvla.libero.env import initial_states, make_env, suite_tasks

    task = next(t for t in suite_tasks(suite) if t.name == task_name)
    rng = np.random.default_rng(0)
    actions = rng.uniform(-1, 1, (12, 7))
    actions[:, 6] = 1.0  # the gripper closes, so the next episode would start from a closing command
    hard = make_env(task, image_size=64, hard_reset=True)
    soft = make_env(task, image_size=64)
    try:
        assert soft.env.hard_reset is False
        # Two episodes in a row: the second one starts where the first left the soft env.
        for seed, init in enumerate(initial_states(task)[:2]):
            want, got = _episode(hard, init, seed, actions), _episode(soft, init, seed, actions)
            for key in want:
                np.testing.assert_array_equal(got[key], want[key], err_msg=key)
    finally:
        hard.close()
        soft.close()
