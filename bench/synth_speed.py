"""Synthetic corpus speed on this machine: frames rendered per second and actions generated per minute.

Usage: MUJOCO_GL=egl python bench/synth_speed.py [--clips N] [--out DIR]
Renders each dataset at the default resolutions (Ego4D 320x240 pinhole, Aria 320x320 fisheye from a wider
pinhole) including depth, masks, MP4 encoding, side files and ground truth.
"""
from __future__ import annotations

import argparse
import tempfile

from tasks.synth import DATASETS, generate


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--clips", type=int, default=3, help="actions per dataset (default 3, one video)")
    parser.add_argument("--out", default=None, help="output folder (default: a temporary folder)")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        out = args.out or tmp
        total_frames = total_actions = total_seconds = 0.0
        print(f"{'dataset':10s} {'frames':>7s} {'actions':>7s} {'seconds':>8s} {'frames/s':>9s} {'actions/min':>12s}")
        for name in DATASETS:
            s = generate(name, out, clips=args.clips, seed=0, progress=False)
            total_frames += s.frames
            total_actions += s.actions
            total_seconds += s.seconds
            print(f"{name:10s} {s.frames:7d} {s.actions:7d} {s.seconds:8.1f} {s.frames / s.seconds:9.1f} {60 * s.actions / s.seconds:12.1f}")
        print(f"{'all':10s} {int(total_frames):7d} {int(total_actions):7d} {total_seconds:8.1f} "
              f"{total_frames / total_seconds:9.1f} {60 * total_actions / total_seconds:12.1f}")


if __name__ == "__main__":
    main()
