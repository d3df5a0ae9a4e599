"""numpy camera frames -> `Image` messages (RAW_RGB8, PNG or JPEG), and with proprio -> an `Observation`.

RAW costs no CPU and H*W*3 bytes per frame; PNG is lossless and about half that for rendered scenes;
JPEG is smallest but lossy, so the model sees slightly different pixels than in training. PNG and JPEG
need Pillow, which the client does not require: it is imported only when asked for.
"""

from __future__ import annotations

import io
from collections.abc import Mapping

import numpy as np

from ._proto import policy_pb2 as pb

ENCODINGS = {"raw": pb.Image.RAW_RGB8, "png": pb.Image.PNG, "jpeg": pb.Image.JPEG}


def _pil():
    try:
        from PIL import Image as PILImage
    except ImportError as exc:  # the client installs without Pillow
        raise ImportError("PNG and JPEG encoding need Pillow: pip install pillow (or send encoding='raw')") from exc
    return PILImage


def encode_image(camera: str, rgb: np.ndarray, encoding: str = "raw", jpeg_quality: int = 95) -> pb.Image:
    """One upright (H, W, 3) uint8 RGB frame -> an `Image` message in the given encoding."""
    if encoding not in ENCODINGS:
        raise ValueError(f"encoding is {encoding!r}, expected one of {sorted(ENCODINGS)}")
    rgb = np.asarray(rgb)
    if rgb.ndim != 3 or rgb.shape[2] != 3:
        raise ValueError(f"image {camera!r} has shape {rgb.shape}, expected (H, W, 3) RGB")
    if rgb.dtype != np.uint8:
        raise ValueError(f"image {camera!r} has dtype {rgb.dtype}, expected uint8")
    height, width = int(rgb.shape[0]), int(rgb.shape[1])
    if encoding == "raw":
        data = np.ascontiguousarray(rgb).tobytes()
    else:
        buf = io.BytesIO()
        image = _pil().fromarray(np.ascontiguousarray(rgb), mode="RGB")
        if encoding == "png":
            image.save(buf, format="PNG", compress_level=1)  # level 1: most of the size win, little CPU
        else:
            image.save(buf, format="JPEG", quality=int(jpeg_quality))
        data = buf.getvalue()
    return pb.Image(camera=camera, encoding=ENCODINGS[encoding], height=height, width=width, data=data)


def encode_observation(
    images: Mapping[str, np.ndarray], proprio, encoding: str = "raw", jpeg_quality: int = 95
) -> pb.Observation:
    """{camera: (H, W, 3) uint8} and (proprio_dim,) floats -> an `Observation` message."""
    if not isinstance(images, Mapping):
        raise TypeError(f"images is a {type(images).__name__}, expected a dict camera name -> (H, W, 3) array")
    proprio = np.asarray(proprio, dtype=np.float32).reshape(-1)
    return pb.Observation(
        images=[encode_image(cam, rgb, encoding, jpeg_quality) for cam, rgb in images.items()],
        proprio=proprio.tolist(),
    )
