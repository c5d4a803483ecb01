"""`egolake synth`: write a synthetic egocentric RGB-D corpus in a source dataset's real layout, with ground truth."""
from __future__ import annotations

import argparse

from egolake.errors import EgolakeError

DATASET_CHOICES = ("ego4d", "egoexo4d", "hdepic", "nymeria", "all")


def _size(text: str) -> tuple[int, int]:
    try:
        w, h = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected WIDTHxHEIGHT, got {text!r}") from None
    if w < 16 or h < 16 or w % 2 or h % 2:
        raise argparse.ArgumentTypeError("sizes must be even and at least 16 (H.264 with 4:2:0 chroma)")
    return w, h


def register(subparsers) -> None:
    p = subparsers.add_parser("synth", help="generate a synthetic corpus (MuJoCo) in a dataset's real layout",
                              description=__doc__)
    p.add_argument("--dataset", choices=DATASET_CHOICES, required=True)
    p.add_argument("--out", required=True, help="output folder: <out>/<dataset>/ layout, <out>/ground_truth/<dataset>/ tables")
    p.add_argument("--clips", type=int, default=6, help="actions (annotated clips) per dataset (default 6)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--actions-per-video", type=int, default=3)
    p.add_argument("--pinhole-size", type=_size, default=(320, 240), help="Ego4D frame size WxH (default 320x240)")
    p.add_argument("--fisheye-size", type=int, default=320, help="Aria fisheye frame side (default 320)")
    p.add_argument("--trajectory-hz", type=float, default=1000.0, help="MPS closed-loop trajectory rate (default 1000)")
    p.add_argument("--workers", type=int, help="with --dataset all: datasets rendered side by side, one process each "
                                               "(default: one per core, at most 4); the corpus is the same")
    for name, default in (("static-object-narration", 0.08), ("abrupt-camera-motion", 0.06), ("textureless-view", 0.06),
                          ("malformed-annotation", 0.04), ("corrupt-video", 0.05)):
        p.add_argument(f"--rate-{name}", type=float, default=default, help=f"injected failure rate (default {default})")
    p.set_defaults(func=run)


def run(args) -> int:
    from tasks.synth import FailureRates, generate, generate_all

    rates = FailureRates(args.rate_static_object_narration, args.rate_abrupt_camera_motion, args.rate_textureless_view,
                         args.rate_malformed_annotation, args.rate_corrupt_video)
    if any(not 0.0 <= r <= 1.0 for r in vars(rates).values()):
        raise EgolakeError("failure rates must lie in [0, 1]")
    if args.clips < 1 or args.actions_per_video < 1 or args.fisheye_size < 16 or args.fisheye_size % 2:
        raise EgolakeError("--clips and --actions-per-video must be >= 1; --fisheye-size even and >= 16")
    if args.workers is not None and args.workers < 1:
        raise EgolakeError("--workers must be >= 1")
    options = dict(actions_per_video=args.actions_per_video, rates=rates, pinhole_size=args.pinhole_size,
                   fisheye_size=args.fisheye_size, trajectory_hz=args.trajectory_hz)
    if args.dataset == "all":
        summaries = list(generate_all(args.out, args.clips, args.seed, workers=args.workers, **options).values())
    else:
        summaries = [generate(args.dataset, args.out, args.clips, args.seed, **options)]
    for s in summaries:
        failures = ", ".join(f"{k} {n}" for k, n in s.failures.items()) or "none"
        print(f"{s.dataset}: {s.videos} videos, {s.actions} actions, {s.annotations} annotation rows, {s.frames} frames "
              f"in {s.seconds:.1f} s -> {s.root}; ground truth {s.ground_truth['actions'].parent}; failures: {failures}")
    return 0
