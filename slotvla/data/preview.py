"""Draw one LIBERO+ frame with its masks, boxes, ids and names, to check the labels by eye (numpy + PIL)."""

from __future__ import annotations

import numpy as np

# Distinct colours for up to 20 objects (tab20), as RGB 0-255.
_PALETTE = np.array(
    [[31, 119, 180], [255, 127, 14], [44, 160, 44], [214, 39, 40], [148, 103, 189], [140, 86, 75],
     [227, 119, 194], [127, 127, 127], [188, 189, 34], [23, 190, 207], [174, 199, 232], [255, 187, 120],
     [152, 223, 138], [255, 152, 150], [197, 176, 213], [196, 156, 148], [247, 182, 210], [199, 199, 199],
     [219, 219, 141], [158, 218, 229]], dtype=np.uint8,
)


def render_preview(rgb, instance, boxes, valid, names, relevant, scale: int = 4, title: str = ""):
    """A PIL image: the frame, then the same frame with masks tinted, boxes drawn and `id name` labels.

    rgb (H, W, 3) uint8 upright; instance (H, W) ids (0 background); boxes (G, 4) cx, cy, w, h in [0, 1];
    valid (G,) bool; names, relevant: per object. Relevant objects get a thick box and a `*`.
    """
    from PIL import Image, ImageDraw

    h, w = instance.shape
    colours = _PALETTE[np.arange(len(names)) % len(_PALETTE)]
    tinted = rgb.astype(np.float32).copy()
    for g in range(len(names)):
        m = instance == g + 1
        tinted[m] = 0.45 * tinted[m] + 0.55 * colours[g]
    left = Image.fromarray(rgb).resize((w * scale, h * scale), Image.NEAREST)
    right = Image.fromarray(tinted.astype(np.uint8)).resize((w * scale, h * scale), Image.NEAREST)
    canvas = Image.new("RGB", (2 * w * scale, h * scale + 18), (255, 255, 255))
    canvas.paste(left, (0, 18))
    canvas.paste(right, (w * scale, 18))
    draw = ImageDraw.Draw(canvas)
    draw.text((4, 3), title, fill=(0, 0, 0))
    for g, name in enumerate(names):
        if not valid[g]:
            continue
        cx, cy, bw, bh = boxes[g]
        x0, y0 = w * scale * (1 + cx - bw / 2), 18 + h * scale * (cy - bh / 2)
        x1, y1 = w * scale * (1 + cx + bw / 2), 18 + h * scale * (cy + bh / 2)
        colour = tuple(int(c) for c in colours[g])
        draw.rectangle([x0, y0, x1 - 1, y1 - 1], outline=colour, width=3 if relevant[g] else 1)
        label = f"{g + 1} {name}{'*' if relevant[g] else ''}"
        tx, ty = x0 + 1, max(18, y0 - 12)
        left_, top_, right_, bottom_ = draw.textbbox((tx, ty), label)
        draw.rectangle([left_ - 1, top_ - 1, right_ + 1, bottom_ + 1], fill=colour)  # legible on any background
        draw.text((tx, ty), label, fill=(255, 255, 255) if sum(colour) < 450 else (0, 0, 0))
    return canvas
