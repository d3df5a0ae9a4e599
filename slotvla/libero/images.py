"""The one place where LIBERO's camera images are turned upright.

MuJoCo renders through OpenGL, whose rows start at the bottom, and LIBERO's cameras are also mirrored
left-right relative to a person looking at the scene; turning the image 180 degrees (both axes) gives
the upright view. Training data, the evaluator and anything that sends images to the server call
`upright` exactly once per frame, so the model always sees the same convention.
"""

from __future__ import annotations

import numpy as np


def upright(image: np.ndarray) -> np.ndarray:
    """Rotate a rendered (H, W, ...) frame by 180 degrees; returns a contiguous copy."""
    if image.ndim < 2:
        raise ValueError(f"expected an image of shape (H, W[, C]), got shape {image.shape}")
    return np.ascontiguousarray(image[::-1, ::-1])
