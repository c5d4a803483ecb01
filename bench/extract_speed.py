"""Extraction speed on synthetic clips (tests/toy_scene.py): seconds per stage per clip, clips/s and
frames/s per stage and in total, and the ratio of extraction time to decode-only time of the same frames
(encoded once as MP4 and decoded with OpenCV, as an adapter would), plus the accuracy against the known
trajectory so that a faster setting is never read without its cost.
Usage: python bench/extract_speed.py [--clips 3] [--frames 30] [--size 240x320] [--segmenter oracle]
       [--camera-motion colored-icp] [--pixel-stride 1]
With --segmenter motion it also times the segmenter alone with and without its completion step on the same clips."""
from __future__ import annotations

import argparse
import dataclasses
import sys
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))  # tests/toy_scene.py, the tests' clips

from tasks.extract import ExtractConfig, build_backends, extract  # noqa: E402
from tasks.extract.segment import MotionSegmenter  # noqa: E402
from tasks.geometry import rotation_angle_deg  # noqa: E402
from toy_scene import make_clip  # noqa: E402

STAGES = ("depth", "segment", "track", "register", "rotate")


def decode_seconds(frames: np.ndarray, fps: float, folder: Path) -> float:
    """Encode the clip once, then time decoding it back to RGB arrays."""
    path = folder / "clip.mp4"
    height, width = frames.shape[1:3]
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"mp4v"), fps, (width, height))
    for frame in frames:
        writer.write(cv2.cvtColor(frame, cv2.COLOR_RGB2BGR))
    writer.release()
    start = time.perf_counter()
    capture = cv2.VideoCapture(str(path))
    decoded = 0
    while True:
        ok, frame = capture.read()
        if not ok:
            break
        cv2.cvtColor(frame, cv2.COLOR_BGR2RGB)
        decoded += 1
    capture.release()
    if decoded != len(frames):
        raise RuntimeError(f"decoded {decoded} of {len(frames)} frames from {path}")
    return time.perf_counter() - start


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--clips", type=int, default=3)
    ap.add_argument("--frames", type=int, default=30)
    ap.add_argument("--size", default="240x320", help="HEIGHTxWIDTH")
    ap.add_argument("--segmenter", default="oracle")
    ap.add_argument("--camera-motion", default="colored-icp")
    ap.add_argument("--pixel-stride", type=int, default=1, help="colored-icp: lift every n-th pixel")
    args = ap.parse_args()
    size = tuple(int(n) for n in args.size.split("x"))
    config = ExtractConfig(segmenter=args.segmenter, camera_motion=args.camera_motion)
    config = dataclasses.replace(config, colored_icp=dataclasses.replace(config.colored_icp,
                                                                         pixel_stride=args.pixel_stride))
    backends = build_backends(config)

    stage_seconds = {stage: 0.0 for stage in STAGES}
    total_seconds = decode_total = 0.0
    position_errors, rotation_errors, toys = [], [], []
    with tempfile.TemporaryDirectory() as folder:
        for index in range(args.clips):
            toy = make_clip(num_frames=args.frames, size=size, seed=index, clip_id=f"bench-{index}")
            toys.append(toy)
            decode_total += decode_seconds(toy.clip.frames, 20.0, Path(folder))
            start = time.perf_counter()
            extraction = extract(toy.clip, backends)
            total_seconds += time.perf_counter() - start
            for stage in STAGES:
                stage_seconds[stage] += extraction.timings.get(stage, 0.0)
            position_errors.append(np.median(np.linalg.norm(extraction.positions - toy.start_positions, axis=1)))
            rotation_errors.append(np.median([rotation_angle_deg(e.T @ g)
                                              for e, g in zip(extraction.rotations, toy.start_rotations)]))

    frames = args.clips * args.frames
    print(f"extraction bench: {args.clips} clips x {args.frames} frames at {size[1]}x{size[0]}, backends "
          f"{backends.names()}, colored-icp pixel stride {args.pixel_stride}")
    print(f"{'stage':<10} {'s/clip':>8} {'clips/s':>9} {'frames/s':>9} {'share':>7}")
    for stage in STAGES:
        seconds = stage_seconds[stage]
        rate = (lambda n: n / seconds if seconds > 0 else float("inf"))
        print(f"{stage:<10} {seconds / args.clips:8.3f} {rate(args.clips):9.2f} {rate(frames):9.1f} "
              f"{seconds / total_seconds:7.1%}")
    print(f"{'total':<10} {total_seconds / args.clips:8.3f} {args.clips / total_seconds:9.2f} "
          f"{frames / total_seconds:9.1f}")
    print(f"decode-only {decode_total / args.clips:.3f} s/clip ({frames / decode_total:.0f} frames/s); "
          f"extraction / decode = {total_seconds / decode_total:.1f}x")
    print(f"accuracy: median position error {1000 * np.median(position_errors):.1f} mm, "
          f"median rotation error {np.median(rotation_errors):.2f} deg (median over clips of per-clip medians)")
    if args.segmenter == "motion":
        timed = {}
        for complete in (False, True):
            segmenter = MotionSegmenter(dataclasses.replace(config.motion, complete_object=complete))
            start = time.perf_counter()
            for toy in toys:
                segmenter.segment(toy.clip, toy.clip.depth)
            timed[complete] = (time.perf_counter() - start) / len(toys)
        print(f"motion segmenter alone: {timed[False]:.3f} s/clip without completion, {timed[True]:.3f} with "
              f"(x{timed[True] / timed[False]:.2f})")


if __name__ == "__main__":
    main()
