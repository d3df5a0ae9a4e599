"""`slotvla preview`: a PNG of one LIBERO+ frame with masks, boxes, ids and names drawn."""

from __future__ import annotations

import argparse
import sys

HELP = "write a PNG of one LIBERO+ frame with its masks, boxes, instance ids and task-relevant flags"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("file", help="a LIBERO+ file (SUITE/TASK.hdf5 written by `slotvla annotate`)")
    p.add_argument("--demo", default="demo_0", help="episode group inside the file")
    p.add_argument("--frame", type=int, default=-1, help="kept-frame index (default: the middle one)")
    p.add_argument("--scale", type=int, default=4, help="pixel magnification")
    p.add_argument("--out", required=True, help="PNG to write")


def run(args: argparse.Namespace) -> int:
    import json

    import h5py
    import numpy as np

    from slotvla.data.preview import render_preview

    with h5py.File(args.file, "r") as f:
        if args.demo not in f["data"]:
            print(f"--demo {args.demo}: not in {args.file} (has {', '.join(f['data'])})", file=sys.stderr)
            return 2
        g = f["data"][args.demo]
        n = g["rgb"].shape[0]
        t = n // 2 if args.frame < 0 else args.frame
        if not 0 <= t < n:
            print(f"--frame {t}: the episode has frames 0-{n - 1}", file=sys.stderr)
            return 2
        names = json.loads(f.attrs["objects"])
        relevant = json.loads(f.attrs["relevant"])
        image = render_preview(
            np.asarray(g["rgb"][t]), np.asarray(g["instance"][t]), np.asarray(g["boxes"][t]),
            np.asarray(g["box_valid"][t]), names, relevant, args.scale,
            title=f"{f.attrs['suite']}: {f.attrs['instruction']} ({args.demo}, frame {t}; * task-relevant)",
        )
    image.save(args.out)
    print(args.out)
    return 0
