"""Episode videos: named by task, trial and outcome; kept-slot boxes drawn on the upright frame."""

from __future__ import annotations

import numpy as np
from slotvla_eval.jobs import plan_jobs
from slotvla_eval.video import EpisodeVideo, draw_boxes, video_name

from slotvla.libero.env import TaskSpec


def test_box_lands_where_cx_cy_w_h_say():
    frame = np.zeros((100, 100, 3), np.uint8)
    out = draw_boxes(frame, np.array([[0.5, 0.25, 0.2, 0.1]]))
    ys, xs = np.nonzero(out.any(axis=2))
    assert (xs.min(), xs.max(), ys.min(), ys.max()) == (40, 60, 20, 30)
    assert not frame.any()  # the input is left as it was


def test_video_file_has_every_frame(tmp_path):
    import imageio.v2 as imageio

    task = TaskSpec("libero_goal", 0, "open the drawer", "open the drawer", "x.bddl", "libero_goal")
    job = plan_jobs([task], [3], trials=8, base_seed=0)[7]
    video = EpisodeVideo(str(tmp_path), "agentview")
    for i in range(5):
        # rendered frames are upside down; the video shows them upright
        video.add({"agentview_image": np.full((64, 64, 3), 40 * i, np.uint8)})
        video.mark(np.array([[0.5, 0.5, 0.5, 0.5]]) if i == 2 else None)
    name = video.write(job, success=True)
    assert name == video_name(3, "open the drawer", 7, True) == "task03_open_the_drawer_trial07_success.mp4"
    frames = [f for f in imageio.get_reader(str(tmp_path / name))]  # not list(): its len() is inf
    assert len(frames) == 5 and frames[0].shape == (64, 64, 3)
    assert not list(tmp_path.glob(".*"))  # no temporary file left behind
