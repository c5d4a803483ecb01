"""Generate a synthetic corpus for one dataset layout (or all four): plan, render, write layout, inject, label."""
from __future__ import annotations

import math
import multiprocessing
import os
import shutil
import time
from collections import Counter
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from tasks.synth import groundtruth
from tasks.synth.frames import render_video
from tasks.synth.layouts import common, ego4d, egoexo4d, hdepic, nymeria
from tasks.synth.plan import HEAD_SWAY_M, FailureRates, plan_video

LAYOUTS = {m.NAME: m for m in (ego4d, egoexo4d, hdepic, nymeria)}
DATASETS = tuple(LAYOUTS)


@dataclass
class SynthSummary:
    dataset: str
    root: Path  # the dataset layout
    ground_truth: dict[str, Path]  # table name -> parquet file
    videos: int
    actions: int
    annotations: int
    frames: int
    seconds: float
    failures: dict[str, int] = field(default_factory=dict)


def _rng(seed: int, *path: int) -> np.random.Generator:
    # one independent stream per (dataset, video, purpose): adding videos never changes the earlier ones
    return np.random.default_rng([seed, *path])


def _corrupt(path: Path, kind: str, rng: np.random.Generator) -> None:
    data = bytearray(path.read_bytes())
    if kind == "truncated":  # an interrupted download: the MP4 index (moov, written last) is gone
        path.write_bytes(bytes(data[: int(len(data) * rng.uniform(0.3, 0.7))]))
        return
    start = int(len(data) * rng.uniform(0.3, 0.5))
    span = max(1, int(len(data) * 0.15))
    data[start:start + span] = rng.bytes(span)
    path.write_bytes(bytes(data))


def generate(
    dataset: str,
    out_dir: str | Path,
    clips: int = 6,
    seed: int = 0,
    *,
    actions_per_video: int = 3,
    rates: FailureRates | None = None,
    pinhole_size: tuple[int, int] = (320, 240),
    fisheye_size: int = 320,
    trajectory_hz: float = 1000.0,
    nymeria_15fps_fraction: float = 0.3,
    action_spacing: float = 1.0,
    progress: bool = True,
) -> SynthSummary:
    """Write `clips` actions of `dataset` in its real layout under `out_dir/<dataset>/`, with ground truth under
    `out_dir/ground_truth/<dataset>/`. Videos hold `actions_per_video` actions each. Same seed, same bytes.
    `action_spacing` < 1 puts consecutive actions closer together (`plan.plan_video`; 1.0: the default corpus)."""
    if dataset not in LAYOUTS:
        raise ValueError(f"unknown dataset {dataset!r}; choose from {', '.join(DATASETS)}")
    if clips < 1 or actions_per_video < 1:
        raise ValueError("clips and actions_per_video must be >= 1")
    layout = LAYOUTS[dataset]
    rates = rates or FailureRates()
    options = {"pinhole_size": tuple(pinhole_size), "fisheye_size": int(fisheye_size), "trajectory_hz": float(trajectory_hz),
               "nymeria_15fps_fraction": float(nymeria_15fps_fraction)}
    out = Path(out_dir)
    root = out / dataset
    for stale in (root, out / "ground_truth" / dataset):
        if stale.exists():
            shutil.rmtree(stale)
    root.mkdir(parents=True)
    began = time.perf_counter()
    ds = DATASETS.index(dataset)

    videos: list[common.RenderedVideo] = []
    n_videos = math.ceil(clips / actions_per_video)
    for i in range(n_videos):
        n_actions = min(actions_per_video, clips - i * actions_per_video)
        fps = layout.fps(_rng(seed, ds, i, 0), options)
        plan = plan_video(_rng(seed, ds, i, 1), i, actions=n_actions, fps=fps, fovy_range=(55.0, 75.0), rates=rates,
                          head_sway_m=getattr(layout, "HEAD_SWAY_M", HEAD_SWAY_M),  # a layout may widen the sway
                          action_spacing=action_spacing)
        naming = _rng(seed, ds, i, 2)
        video_id, video_path, depth_dir, mask_dir, extra = layout.name_video(naming, i)
        camera = layout.make_camera(naming, options, plan.fovy_deg)
        offset = int(naming.integers(10**10, 10**12)) if layout.CAMERA == "fisheye624" else None
        videos.append(common.RenderedVideo(video_id, plan, camera, video_path, depth_dir, mask_dir, None, offset, extra))

    total = sum(int(np.floor(v.plan.duration * v.plan.fps)) for v in videos)
    bar = None
    if progress:
        from tqdm import tqdm

        # a line of its own per dataset: generate_all may render them side by side
        bar = tqdm(total=total, desc=f"synth {dataset}", unit="frame", position=ds)
    try:
        for i, v in enumerate(videos):
            v.truth = render_video(v.plan, v.camera, root / v.video_path, root / v.depth_dir, root / v.mask_dir,
                                   progress=(lambda: bar.update(1)) if bar else None)
            layout.write_video_sidecars(root, v, _rng(seed, ds, i, 3), options)
            if v.plan.corrupt:
                _corrupt(root / v.video_path, v.plan.corrupt, _rng(seed, ds, i, 4))
    finally:
        if bar:
            bar.close()
    records = layout.write_annotations(root, videos, _rng(seed, ds, 10**6), rates)
    paths = groundtruth.write(out, dataset, videos, records)

    failures = Counter(k for v in videos for a in v.plan.actions for k in a.failures)
    failures.update({"corrupt_video": sum(1 for v in videos if v.plan.corrupt), "malformed_annotation": sum(1 for r in records if r.malformed)})
    return SynthSummary(
        dataset=dataset, root=root, ground_truth=paths, videos=len(videos), actions=sum(len(v.plan.actions) for v in videos),
        annotations=len(records), frames=sum(v.num_frames for v in videos), seconds=time.perf_counter() - began,
        failures={k: n for k, n in sorted(failures.items()) if n},
    )


def generate_all(out_dir: str | Path, clips: int = 6, seed: int = 0, workers: int | None = None,
                 **options) -> dict[str, SynthSummary]:
    """`generate` for each of the four datasets into the same `out_dir` (`--dataset all`), in up to `workers`
    processes (default: one per core). A dataset draws from its own seed streams and writes only under its own
    folders, so the corpus does not depend on the workers."""
    workers = min(len(DATASETS), workers or len(os.sched_getaffinity(0)))
    if workers <= 1:
        return {name: generate(name, out_dir, clips, seed, **options) for name in DATASETS}
    # spawned, not forked: MuJoCo's rendering contexts do not survive a fork
    with ProcessPoolExecutor(workers, mp_context=multiprocessing.get_context("spawn")) as pool:
        futures = {name: pool.submit(generate, name, out_dir, clips, seed, **options) for name in DATASETS}
        return {name: future.result() for name, future in futures.items()}
