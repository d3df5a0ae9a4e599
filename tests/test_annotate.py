"""`slotvla annotate` on a real (short) replay of a scripted libero_goal demo."""

from __future__ import annotations

import json
import re
from pathlib import Path

import h5py
import numpy as np
import pytest

from slotvla.data import demo_file
from slotvla.data.annotate import AnnotateJob, plus_path, recorded_cpu_s, run_job
from slotvla.data.noop import kept_frames
from slotvla.data.recording import RecordedEpisode

pytestmark = pytest.mark.sim

TASK = "put_the_bowl_on_the_plate"
STRIDE = 6  # keep every 6th step of the demo so the replay renders ~20 frames


@pytest.fixture(scope="module")
def replay(tmp_path_factory):
    from slotvla.data.demos import ENV_KWARGS
    from slotvla.data.recording import record_episode
    from slotvla.libero.env import initial_states, make_env, suite_tasks
    from slotvla.libero.expert import ScriptedExpert

    task = next(t for t in suite_tasks("libero_goal") if t.name == TASK)
    env = make_env(task, cameras=())
    try:
        full = record_episode(env, ScriptedExpert.for_task(task, env), task, initial_states(task)[0], 0)
    finally:
        env.close()
    assert full.success
    idx = np.arange(0, full.steps, STRIDE)
    actions = full.actions[idx].copy()
    # Two constructed no-ops: no motion, the gripper of the action before (which is kept).
    for t in (3, 4):
        actions[t, :6] = 0.0
        actions[t, 6] = actions[2, 6]
    short = RecordedEpisode(0, True, full.states[idx], actions, {k: v[idx] for k, v in full.obs.items()},
                    full.rewards[idx], full.dones[idx])
    root = tmp_path_factory.mktemp("replay")
    source = demo_file.demo_path(root / "demos", "libero_goal", task.name)
    demo_file.init_file(source, task, ENV_KWARGS)
    demo_file.append_episode(source, short)
    job = AnnotateJob(str(source), str(root / "plus"), per_task=1)
    result = run_job(job)
    assert result["demos"] == 1
    out = plus_path(root / "plus", "libero_goal", task.name)
    with h5py.File(out, "r") as f:
        g = f["data/demo_0"]
        frames = {k: np.asarray(g[k]) for k in g}
        attrs = dict(f.attrs)
    return {"task": task, "short": short, "frames": frames, "attrs": attrs, "job": job, "out": out}


def test_every_visible_object_has_one_tight_box(replay):
    fr, names = replay["frames"], json.loads(replay["attrs"]["objects"])
    assert len(set(names)) == len(names)  # one entry, so one box, per object
    ids, boxes, valid = fr["instance"], fr["boxes"], fr["box_valid"]
    T, H, W = ids.shape
    assert boxes.shape == (T, len(names), 4) and ids.max() <= len(names)
    for t in range(T):
        for g in range(len(names)):
            ys, xs = np.nonzero(ids[t] == g + 1)
            assert valid[t, g] == (len(xs) > 0)
            if len(xs):
                cx, cy, w, h = boxes[t, g]
                assert np.allclose([xs.min(), xs.max() + 1], [(cx - w / 2) * W, (cx + w / 2) * W], atol=1e-3)
                assert np.allclose([ys.min(), ys.max() + 1], [(cy - h / 2) * H, (cy + h / 2) * H], atol=1e-3)


def test_ids_follow_the_objects_across_frames(replay):
    """Project each object's body centre into the image: the label there is the object's own id, or that
    of something nearer the camera (an occluder), in every frame; never a farther object's."""
    from robosuite.utils.camera_utils import get_camera_transform_matrix, project_points_from_world_to_camera

    from slotvla.libero.env import make_env

    fr, names = replay["frames"], json.loads(replay["attrs"]["objects"])
    env = make_env(replay["task"], cameras=())
    own = occluded = 0
    try:
        env.reset()
        for t, state in enumerate(fr["states"]):
            env.regenerate_obs_from_state(state)
            sim = env.env.sim
            assert np.array_equal(sim.get_state().flatten(), state)  # the replay sets exactly this state
            cam = sim.model.camera_name2id("agentview")
            forward = -np.asarray(sim.data.cam_xmat[cam]).reshape(3, 3)[:, 2]  # MuJoCo cameras look along -z
            M = get_camera_transform_matrix(sim, "agentview", 128, 128)
            for g, name in enumerate(names[:-1]):
                pos = np.asarray(sim.data.body_xpos[env.env.obj_body_id[name]])
                r, c = project_points_from_world_to_camera(pos[None], M, 128, 128)[0]
                c = 127 - c  # upright turns the projection's columns around
                label = fr["instance"][t, r, c]
                if label == g + 1:
                    own += 1
                elif label:  # another object: it must stand in front of this one's centre
                    distance = float(np.dot(pos - sim.data.cam_xpos[cam], forward))
                    assert fr["depth"][t, r, c] < distance, f"frame {t}: {name} labelled {names[label - 1]}"
                    occluded += 1
    finally:
        env.close()
    assert own > 0.7 * (own + occluded) and own > 3 * len(fr["states"])


def test_robot_is_present_and_upright(replay):
    fr, names = replay["frames"], json.loads(replay["attrs"]["objects"])
    robot = names.index("robot")
    assert fr["box_valid"][:, robot].mean() > 0.9
    # Upright: the gripper starts high above the table, so in the upper half of the image.
    assert fr["boxes"][0, robot, 1] < 0.5


def test_relevance_flags_match_the_bddl_file(replay):
    text = Path(replay["task"].bddl_path).read_text()
    block = re.search(r"\(:obj_of_interest(.*?)\)", text, re.S).group(1).split()
    names = json.loads(replay["attrs"]["objects"])
    flagged = {n for n, r in zip(names, json.loads(replay["attrs"]["relevant"]), strict=True) if r}
    assert flagged == {*block, "robot"}


def test_replayed_states_match_the_stored_ones(replay):
    fr, short = replay["frames"], replay["short"]
    assert np.array_equal(fr["states"], short.states[fr["frame_index"]])
    # The proprio read from the replayed simulator is the one recorded while the demo was made, up to
    # robosuite's one-substep lag (its step observes kinematics from before the last 2 ms integration).
    assert np.allclose(fr["proprio"][:, :3], short.obs["ee_pos"][fr["frame_index"]], atol=2e-3)
    assert np.allclose(fr["proprio"][:, 6:], short.obs["gripper_states"][fr["frame_index"]], atol=2e-3)


def test_noops_removed_by_the_rule(replay):
    fr, short = replay["frames"], replay["short"]
    keep = kept_frames(short.actions)
    assert 3 not in keep and 4 not in keep
    assert np.array_equal(fr["frame_index"], keep)
    assert np.allclose(fr["actions"], short.actions[keep].astype(np.float32))


def test_depth_only_inside_masks(replay):
    fr = replay["frames"]
    inside = fr["instance"] > 0
    assert np.all(fr["depth"][~inside] == 0)
    assert np.all(fr["depth"][inside] > 0.1)  # metres from the camera


def test_rerun_resumes(replay):
    assert run_job(replay["job"])["demos"] == 0


def test_each_demo_keeps_what_its_annotation_cost(replay):
    with h5py.File(replay["out"], "r") as f:
        g = f["data/demo_0"]
        cpu_s, frames = float(g.attrs["cpu_s"]), int(g.attrs["frames"])
    assert cpu_s > 0  # at least the renders of its frames
    assert recorded_cpu_s(replay["out"]) == (cpu_s, frames)
