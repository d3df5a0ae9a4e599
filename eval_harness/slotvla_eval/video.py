"""One MP4 per episode from the upright camera frames, with the kept slots' boxes when the server explains."""

from __future__ import annotations

import os
import re
from pathlib import Path

import numpy as np

from slotvla.libero.images import upright

# One colour per kept slot (RGB), cycling.
_COLOURS = np.array([[255, 64, 64], [64, 200, 64], [64, 128, 255], [255, 200, 0], [255, 0, 255],
                     [0, 220, 220]], dtype=np.uint8)


def draw_boxes(frame: np.ndarray, boxes: np.ndarray) -> np.ndarray:
    """Copy of an (H, W, 3) uint8 frame with (K, 4) cx, cy, w, h boxes in [0, 1] drawn 1 px wide."""
    out = frame.copy()
    h, w = out.shape[:2]
    for k, (cx, cy, bw, bh) in enumerate(np.asarray(boxes, dtype=np.float64)):
        x0 = int(np.clip((cx - bw / 2) * w, 0, w - 1))
        x1 = int(np.clip((cx + bw / 2) * w, 0, w - 1))
        y0 = int(np.clip((cy - bh / 2) * h, 0, h - 1))
        y1 = int(np.clip((cy + bh / 2) * h, 0, h - 1))
        c = _COLOURS[k % len(_COLOURS)]
        out[y0, x0 : x1 + 1] = c
        out[y1, x0 : x1 + 1] = c
        out[y0 : y1 + 1, x0] = c
        out[y0 : y1 + 1, x1] = c
    return out


def video_name(task_num: int, task_name: str, trial: int, success: bool) -> str:
    """`task03_<name>_trial07_success.mp4`: task, trial and outcome in the file name."""
    safe = re.sub(r"[^A-Za-z0-9_-]+", "_", task_name)[:80]
    return f"task{task_num:02d}_{safe}_trial{trial:02d}_{'success' if success else 'failure'}.mp4"


class EpisodeVideo:
    """Collects one episode's frames; boxes given by `mark` go on the frame the action was computed from."""

    def __init__(self, folder: str, camera: str, fps: int = 20):
        self.folder, self.camera, self.fps = Path(folder), camera, fps
        self.frames: list[np.ndarray] = []  # each (H, W, 3) uint8, upright

    def restart(self) -> None:
        """A restarted episode's video shows only the attempt that counted."""
        self.frames = []

    def add(self, obs: dict[str, np.ndarray]) -> None:
        self.frames.append(upright(obs[f"{self.camera}_image"]))

    def mark(self, boxes: np.ndarray | None) -> None:
        if boxes is not None and len(boxes) and self.frames:
            self.frames[-1] = draw_boxes(self.frames[-1], boxes)

    def write(self, job, success: bool) -> str:
        """Write the MP4 atomically (temp file, then rename); returns its file name."""
        import imageio.v2 as imageio

        self.folder.mkdir(parents=True, exist_ok=True)
        name = video_name(job.task_num, job.task.name, job.trial, success)
        tmp = self.folder / f".{name}.tmp.mp4"
        with imageio.get_writer(str(tmp), fps=self.fps, codec="libx264", quality=7, macro_block_size=1) as w:
            for frame in self.frames:
                w.append_data(frame)
        os.replace(tmp, self.folder / name)
        self.frames = []
        return name
