"""`Observation` messages -> the arrays `SlotVLAPolicy.step` takes, checked field by field.

Every check happens here, per request, before batching: a bad request must fail alone with a message
that names the field, never inside a model step that other episodes share.
"""

from __future__ import annotations

import io
import math
import re
import struct
from dataclasses import dataclass, field

import numpy as np
from slotvla_client._proto import policy_pb2 as pb

from .errors import InvalidArgument, shown

_ENCODING_NAMES = {pb.Image.RAW_RGB8: "RAW_RGB8", pb.Image.PNG: "PNG", pb.Image.JPEG: "JPEG"}
_PIL_FORMAT = {pb.Image.PNG: "PNG", pb.Image.JPEG: "JPEG"}


def _float32(x: float) -> float:
    """`x` rounded to the nearest float32, as a Python float."""
    return struct.unpack("f", struct.pack("f", x))[0]


@dataclass(frozen=True)
class ObservationSpec:
    """What the model expects of one step's observation (from its PolicySpec)."""

    cameras: tuple[str, ...]
    image_size: int
    proprio_dim: int
    proprio_range: tuple[tuple[float, float], ...] = ()  # (low, high) per entry; empty: finite is enough
    # proprio_range rounded to float32, as what it checks is: a proto float is a float32 (float32(pi) is
    # above math.pi); rounded once here, not on every request
    proprio_bounds: tuple[tuple[float, float], ...] = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        bounds = tuple((_float32(low), _float32(high)) for low, high in self.proprio_range)
        object.__setattr__(self, "proprio_bounds", bounds)


_OBJECT_REPR = re.compile(r"<[^<>]* at 0x[0-9a-fA-F]+>")


def _what_failed(fmt: str, data: bytes, exc: Exception) -> str:
    """Why `data` is no `fmt` file, in words a client can act on: its size, first bytes and PIL's reason
    (with the reprs of PIL's own buffers, heap addresses included, taken out)."""
    reason = " ".join(_OBJECT_REPR.sub("", str(exc)).split())[:120]
    return f"is not a decodable {fmt} file ({len(data)} bytes starting {data[:8].hex() or '(none)'}: {reason})"


def _decode_compressed(img: pb.Image, size: int) -> np.ndarray:
    """PNG or JPEG bytes -> (H, W, 3) uint8, checking the header before decoding any pixels."""
    from PIL import Image as PILImage

    name = f"observation.images[{img.camera!r}]"
    fmt = _PIL_FORMAT[img.encoding]
    try:
        pil = PILImage.open(io.BytesIO(img.data), formats=[fmt])
    except Exception as exc:  # PIL raises several types for garbage; all mean "not a valid file"
        raise InvalidArgument(f"{name}.data {_what_failed(fmt, img.data, exc)}") from None
    width, height = pil.size
    if (height, width) != (size, size):  # checked before .load(): no decompression bomb gets decoded
        raise InvalidArgument(f"{name} is {height}x{width}, the model expects {size}x{size} RGB")
    if (img.height and img.height != height) or (img.width and img.width != width):
        raise InvalidArgument(
            f"{name}.height/width say {img.height}x{img.width} but the {fmt} file is {height}x{width}"
        )
    if pil.mode != "RGB":
        bands = len(pil.getbands())
        raise InvalidArgument(f"{name} is {fmt} mode {pil.mode} ({bands} channels), the model expects 3-channel RGB")
    try:
        return np.asarray(pil.convert("RGB"), dtype=np.uint8)
    except Exception as exc:  # truncated or corrupt pixel data after a valid header
        raise InvalidArgument(f"{name}.data {_what_failed(fmt, img.data, exc)}") from None


def _decode_raw(img: pb.Image, size: int) -> np.ndarray:
    """RAW_RGB8 bytes -> (H, W, 3) uint8 view of the message's buffer."""
    name = f"observation.images[{img.camera!r}]"
    if (img.height, img.width) != (size, size):
        raise InvalidArgument(f"{name} is {img.height}x{img.width}, the model expects {size}x{size} RGB")
    pixels = size * size
    data = img.data  # each read of a bytes field copies it out of the message: read it once
    if len(data) != pixels * 3:
        if len(data) % pixels == 0:
            channels = len(data) // pixels
            raise InvalidArgument(f"{name} has {channels} channels, the model expects 3 (RAW_RGB8)")
        raise InvalidArgument(f"{name}.data has {len(data)} bytes, expected {pixels * 3} ({size}x{size}x3 RAW_RGB8)")
    return np.frombuffer(data, dtype=np.uint8).reshape(size, size, 3)


def decode_observation(obs: pb.Observation, spec: ObservationSpec) -> tuple[np.ndarray, np.ndarray]:
    """-> images (n_cameras, H, W, 3) uint8 in spec.cameras order, proprio (proprio_dim,) float32."""
    by_camera: dict[str, pb.Image] = {}
    for img in obs.images:
        if img.camera not in spec.cameras:
            raise InvalidArgument(
                f"observation.images has camera {shown(img.camera)}, the model expects {list(spec.cameras)}"
            )
        if img.camera in by_camera:
            raise InvalidArgument(f"observation.images has camera {shown(img.camera)} twice, expected it once")
        by_camera[img.camera] = img
    missing = [c for c in spec.cameras if c not in by_camera]
    if missing:
        raise InvalidArgument(f"observation.images lacks camera(s) {missing}, the model expects {list(spec.cameras)}")

    frames = []
    for cam in spec.cameras:
        img = by_camera[cam]
        if img.encoding == pb.Image.RAW_RGB8:
            frames.append(_decode_raw(img, spec.image_size))
        elif img.encoding in _PIL_FORMAT:
            frames.append(_decode_compressed(img, spec.image_size))
        else:
            raise InvalidArgument(
                f"observation.images[{cam!r}].encoding is {img.encoding}, expected one of "
                f"{sorted(_ENCODING_NAMES.values())}"
            )
    images = np.stack(frames)  # (n_cameras, H, W, 3) uint8, writable: the one copy of the pixels kept

    # A handful of floats, checked as Python floats: right after a model step each numpy call runs
    # cold (20-35 us in place against 1-3 us in a loop), and a check per entry made a dozen of them.
    values = list(obs.proprio)
    if len(values) != spec.proprio_dim:
        raise InvalidArgument(f"observation.proprio has {len(values)} values, the model expects {spec.proprio_dim}")
    if not all(map(math.isfinite, values)):
        bad = [i for i, v in enumerate(values) if not math.isfinite(v)]
        raise InvalidArgument(f"observation.proprio has non-finite values (NaN or inf) at index {bad}")
    proprio = np.array(values, dtype=np.float32)  # (proprio_dim,)
    for i, (low, high) in enumerate(spec.proprio_bounds):
        if not low <= values[i] <= high:
            low, high = spec.proprio_range[i]
            raise InvalidArgument(
                f"observation.proprio[{i}] is {float(values[i]):.6g}, expected {low:g} to {high:g} "
                f"(the physical range of that entry; see ModelInfo.proprio_meaning for its units)"
            )
    return images, proprio
