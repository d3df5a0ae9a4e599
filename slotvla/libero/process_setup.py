"""Prepare the process for LIBERO before it is imported: renderer, thread count, config folder."""

from __future__ import annotations

import logging
import os
from pathlib import Path


class _NoMacroFileNotice(logging.Filter):
    """Drops robosuite's three-line notice that no private macro file exists.

    A private macro file only overrides robosuite's defaults, and the project relies on the defaults;
    without this every process that imports robosuite prints the notice.
    """

    def filter(self, record: logging.LogRecord) -> bool:
        text = record.getMessage()
        return "private macro file" not in text and "setup_macros.py" not in text


def prepare_libero_process(config_dir: str | os.PathLike | None = None) -> None:
    """Set MUJOCO_GL=egl, one llvmpipe thread and a LIBERO config folder, unless already set.

    Call this first thing inside a worker process, before `import libero` or robosuite: Mesa reads
    LP_NUM_THREADS when the first GL context is made, and LIBERO reads its config path on import.
    """
    os.environ.setdefault("MUJOCO_GL", "egl")
    os.environ.setdefault("PYOPENGL_PLATFORM", os.environ["MUJOCO_GL"])
    # llvmpipe starts one render thread per core; with W workers each must use one.
    os.environ.setdefault("LP_NUM_THREADS", "1")
    folder = Path(config_dir or os.environ.get("LIBERO_CONFIG_PATH") or Path.home() / ".cache/slotvla/libero")
    folder.mkdir(parents=True, exist_ok=True)
    os.environ["LIBERO_CONFIG_PATH"] = str(folder)
    # robosuite logs through this named logger, created on its import: a filter set first stays on it.
    logger = logging.getLogger("robosuite_logs")
    if not any(isinstance(f, _NoMacroFileNotice) for f in logger.filters):
        logger.addFilter(_NoMacroFileNotice())
