"""Extraction speed on synthetic clips (tests/toy_scene.py): seconds per stage per clip, clips/s and
frames/s per stage and in total, and the ratio of extraction time to decode-only time of the same frames
(encoded once as MP4 and decoded with OpenCV, as an adapter would), plus the accuracy against the known
trajectory so that a faster setting is never read without its cost.
It runs the default, the baseline (the default when issue 19 was filed: 15 px KLT windows, the densest object
grid and, with colored ICP, ICP on every frame) and the default with stage 4's photometric refinement switched on
(tasks/extract/photometric.py) on the same clips in one process, and prints all three, with clips per CPU-minute
(all threads' CPU time) and peak memory; `--profile FILE` writes a cProfile summary of the default's extraction.
Each figure is the fastest of `--repeats` passes (decode-only too): load from other jobs only slows a pass down.
Usage: python bench/extract_speed.py [--clips 3] [--frames 30] [--size 240x320] [--segmenter oracle]
       [--camera-motion colored-icp] [--pixel-stride 1] [--repeats 3] [--profile FILE]
With --segmenter motion it also times the segmenter alone with and without its completion step on the same clips."""
from __future__ import annotations

import argparse
import cProfile
import dataclasses
import pstats
import resource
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


def decode_seconds(frames: np.ndarray, fps: float, folder: Path, repeats: int) -> float:
    """Encode the clip once, then time decoding it back to RGB arrays: the fastest of `repeats` passes."""
    path = folder / "clip.mp4"
    height, width = frames.shape[1:3]
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"mp4v"), fps, (width, height))
    for frame in frames:
        writer.write(cv2.cvtColor(frame, cv2.COLOR_RGB2BGR))
    writer.release()
    passes = []
    for _ in range(repeats):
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
        passes.append(time.perf_counter() - start)
        if decoded != len(frames):
            raise RuntimeError(f"decoded {decoded} of {len(frames)} frames from {path}")
    return min(passes)


def measure(toys, backends, decode_total: float, repeats: int) -> dict:
    """The fastest of `repeats` passes of `one_pass` (a shared machine's load only ever slows a pass down)."""
    return min((one_pass(toys, backends, decode_total) for _ in range(repeats)), key=lambda r: r["total"])


def one_pass(toys, backends, decode_total: float) -> dict:
    """Extract every toy clip with `backends`: per-stage and total wall seconds, CPU seconds (all threads), and
    accuracy against the known trajectory."""
    stage_seconds = {stage: 0.0 for stage in STAGES}
    position_errors, rotation_errors = [], []
    wall, cpu = time.perf_counter(), time.process_time()
    for toy in toys:
        extraction = extract(toy.clip, backends)
        for stage in STAGES:
            stage_seconds[stage] += extraction.timings.get(stage, 0.0)
        position_errors.append(np.median(np.linalg.norm(extraction.positions - toy.start_positions, axis=1)))
        rotation_errors.append(np.median([rotation_angle_deg(e.T @ g)
                                          for e, g in zip(extraction.rotations, toy.start_rotations)]))
    return {"stages": stage_seconds, "total": time.perf_counter() - wall, "cpu": time.process_time() - cpu,
            "decode": decode_total, "position": np.median(position_errors), "rotation": np.median(rotation_errors)}


def report(title: str, result: dict, clips: int, frames_per_clip: int) -> None:
    frames, total = clips * frames_per_clip, result["total"]
    print(f"\n{title}")
    print(f"{'stage':<10} {'s/clip':>8} {'clips/s':>9} {'frames/s':>9} {'share':>7}")
    for stage, seconds in result["stages"].items():
        rate = (lambda n: n / seconds if seconds > 0 else float("inf"))
        print(f"{stage:<10} {seconds / clips:8.3f} {rate(clips):9.2f} {rate(frames):9.1f} {seconds / total:7.1%}")
    print(f"{'total':<10} {total / clips:8.3f} {clips / total:9.2f} {frames / total:9.1f}")
    print(f"clips/min/core {60 * clips / result['cpu']:.1f} (CPU time of all threads: {result['cpu']:.2f} s); "
          f"decode-only {result['decode'] / clips:.3f} s/clip ({frames / result['decode']:.0f} frames/s); "
          f"extraction / decode = {total / result['decode']:.1f}x")
    print(f"accuracy: median position error {1000 * result['position']:.1f} mm, median rotation error "
          f"{result['rotation']:.2f} deg (median over clips of per-clip medians)")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--clips", type=int, default=3)
    ap.add_argument("--frames", type=int, default=30)
    ap.add_argument("--size", default="240x320", help="HEIGHTxWIDTH")
    ap.add_argument("--segmenter", default="oracle")
    ap.add_argument("--camera-motion", default="colored-icp")
    ap.add_argument("--pixel-stride", type=int, default=1, help="colored-icp: lift every n-th pixel")
    ap.add_argument("--repeats", type=int, default=3, help="time the fastest of this many passes (decode too)")
    ap.add_argument("--profile", type=Path, help="write a cProfile summary of the default's extraction here")
    args = ap.parse_args()
    size = tuple(int(n) for n in args.size.split("x"))
    config = ExtractConfig(segmenter=args.segmenter, camera_motion=args.camera_motion)
    config = dataclasses.replace(config, colored_icp=dataclasses.replace(config.colored_icp,
                                                                         pixel_stride=args.pixel_stride))
    # the baseline: the default when issue 19 was filed, 15 px KLT windows, object points as dense as the 800-point
    # cap allows, colored ICP on every frame
    baseline = dataclasses.replace(config, colored_icp=dataclasses.replace(config.colored_icp, icp_below_inliers=0),
                                   klt=dataclasses.replace(config.klt, window_px=15),
                                   pipeline=dataclasses.replace(config.pipeline, object_point_spacing_px=1))
    decode_total = 0.0
    toys = []
    with tempfile.TemporaryDirectory() as folder:
        for index in range(args.clips):
            toy = make_clip(num_frames=args.frames, size=size, seed=index, clip_id=f"bench-{index}")
            toys.append(toy)
            decode_total += decode_seconds(toy.clip.frames, 20.0, Path(folder), args.repeats)
    backends = build_backends(config)
    print(f"extraction bench: {args.clips} clips x {args.frames} frames at {size[1]}x{size[0]}, backends "
          f"{backends.names()}, colored-icp pixel stride {args.pixel_stride}, peak memory so far "
          f"{resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024:.0f} MB")
    extract(toys[0].clip, backends)  # one-time costs (lazy imports, first allocations) stay out of the figures
    new = measure(toys, backends, decode_total, args.repeats)
    report(f"default (object points {config.pipeline.object_point_spacing_px} px apart" + (
        f", colored ICP only where fewer than {config.colored_icp.icp_below_inliers} tracked background points "
        f"support the tracked fit)" if args.camera_motion == "colored-icp" else ")"), new, args.clips, args.frames)
    old = measure(toys, build_backends(baseline), decode_total, args.repeats)
    report("baseline, the same process: 15 px KLT windows, the densest object grid" + (
        ", colored ICP on every frame" if args.camera_motion == "colored-icp" else ""), old, args.clips, args.frames)
    photometric = dataclasses.replace(config, photometric=dataclasses.replace(config.photometric, enabled=True))
    refined = measure(toys, build_backends(photometric), decode_total, args.repeats)
    report("the default with stage 4's photometric refinement (off by default), the same process",
           refined, args.clips, args.frames)
    print(f"\ndefault / baseline: {new['total'] / old['total']:.3f}x the time, tracking "
          f"{new['stages']['track'] / old['stages']['track']:.3f}x, registration "
          f"{new['stages']['register'] / max(old['stages']['register'], 1e-9):.3f}x")
    print(f"with the photometric refinement / default: {refined['total'] / new['total']:.3f}x the time, rotation "
          f"stage {refined['stages']['rotate'] / max(new['stages']['rotate'], 1e-9):.3f}x")
    print(f"peak memory {resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024:.0f} MB")
    if args.profile:  # a pass of its own: the profiler's overhead stays out of the figures above
        profiler = cProfile.Profile()
        profiler.runcall(lambda: [extract(toy.clip, backends) for toy in toys])
        with open(args.profile, "w") as out:
            pstats.Stats(profiler, stream=out).sort_stats("cumulative").print_stats(30)
        print(f"profile of the default's extraction: {args.profile}")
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
