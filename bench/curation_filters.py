"""Curation filters against the synthetic corpus's failure labels: precision and recall of BGTS (static-object
narrations) and of the travel-distance filter (registration failures), the share of clean clips dropped, the
distribution of travel distance on clean clips (what delta_TD's default is chosen from), and the BGTS ablation.

    python bench/curation_filters.py [--corpus DIR | --clips 12 --seed 3] [--camera-motion colored-icp]

A registration failure is an action labelled `abrupt_camera_motion` or `textureless_view` (the injected causes);
we also report the filters against measured failures (final position error > 5 cm), which is what the filter is
meant to catch whatever the cause. Exits non-zero when the run breaks: a unit fails without a corrupted video in it.
"""
from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq

from egolake.lake import Lake
from tasks.curate.episodes import CurationParams, curate
from tasks.extract.config_io import extract_config
from tasks.ingest.stage import plan_dataset
from tasks.ingest.unit import IngestConfig

from corpus_units import extract_units  # noqa: I001 - bench/, the script's folder

DATASETS = ("ego4d", "egoexo4d", "hdepic", "nymeria")
REGISTRATION = {"abrupt_camera_motion", "textureless_view"}


def build_corpus(out: Path, clips: int, seed: int, fisheye: int, pinhole: tuple[int, int]) -> None:
    from tasks.synth import FailureRates, generate_all

    rates = FailureRates(static_object_narration=0.2, abrupt_camera_motion=0.15, textureless_view=0.1,
                         malformed_annotation=0.0, corrupt_video=0.0)
    generate_all(out, clips=clips, seed=seed, rates=rates, fisheye_size=fisheye, pinhole_size=pinhole,
                 trajectory_hz=200.0)


def ingest(lake: Lake, corpus: Path, config: IngestConfig) -> tuple[float, list[str]]:
    """Seconds, and the unit failures no corrupted video explains."""
    t0 = time.perf_counter()
    broken = []
    for dataset in DATASETS:
        plan = plan_dataset(lake, dataset, corpus / dataset, 2, "bench")
        broken += extract_units(lake, corpus, dataset, plan.units, plan.clips, plan.videos, config)
    return time.perf_counter() - t0, broken


def labels(corpus: Path) -> dict[str, set[str]]:
    out = {}
    for dataset in DATASETS:
        for row in pq.read_table(corpus / "ground_truth" / dataset / "actions.parquet",
                                 columns=["clip_id", "failures", "positions"]).to_pylist():
            out[row["clip_id"]] = set(row["failures"] or [])
    return out


def final_error(corpus: Path, trajectories, clips) -> dict[str, float]:
    """Position error at the last frame (metres), GT re-expressed in the extraction's own start frame."""
    from tasks.synth.truth import VideoTruth

    clip_rows = {c["clip_id"]: c for c in clips.to_pylist()}
    truths: dict[tuple, VideoTruth] = {}
    errors = {}
    for row in trajectories.to_pylist():
        clip = clip_rows.get(row["clip_id"])
        if row["status"] != "ok" or clip is None:
            continue
        key = (row["dataset"], clip["video_id"])
        if key not in truths:
            gt = corpus / "ground_truth" / row["dataset"]
            frames = pq.read_table(gt / "frames.parquet").to_pylist()
            poses = pq.read_table(gt / "object_poses.parquet").to_pylist()
            truths[key] = VideoTruth.from_tables([f for f in frames if f["video_id"] == key[1]],
                                                 [p for p in poses if p["video_id"] == key[1]])
        indices = np.rint(np.asarray(row["timestamps"]) * clip["fps"]).astype(int)
        truth = truths[key].reexpress(clip["object"], indices)
        if truth.positions is None:
            continue
        est = np.asarray(row["positions"])
        errors[row["clip_id"]] = float(np.linalg.norm(est[-1] - truth.positions[-1]))
    return errors


def pr(flagged: set, positives: set, universe: set) -> str:
    tp = len(flagged & positives)
    precision = tp / len(flagged) if flagged else float("nan")
    recall = tp / len(positives) if positives else float("nan")
    return f"precision {precision:5.2f} ({tp}/{len(flagged)})  recall {recall:5.2f} ({tp}/{len(positives)})  of {len(universe)}"


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--corpus", type=Path)
    ap.add_argument("--clips", type=int, default=12, help="actions per dataset when generating")
    ap.add_argument("--seed", type=int, default=3)
    ap.add_argument("--fisheye-size", type=int, default=320)
    ap.add_argument("--pinhole-size", default="320x240")
    ap.add_argument("--camera-motion", default="auto")
    ap.add_argument("--segmenter", default="oracle")
    ap.add_argument("--lake", type=Path, help="reuse a lake this bench already extracted (re-curates only)")
    args = ap.parse_args()
    work = Path(tempfile.mkdtemp(prefix="egolake-curation-"))
    corpus = args.corpus
    if corpus is None:
        corpus = work / "corpus"
        t0 = time.perf_counter()
        build_corpus(corpus, args.clips, args.seed, args.fisheye_size, tuple(map(int, args.pinhole_size.split("x"))))
        print(f"corpus: {time.perf_counter() - t0:.0f} s")
    lake = Lake(args.lake or work / "lake")
    if args.lake is None:
        config = IngestConfig(extract=extract_config({"camera_motion": args.camera_motion,
                                                      "segmenter": args.segmenter}))
        seconds, broken = ingest(lake, corpus, config)
        print(f"extraction: {seconds:.0f} s")
        if broken:
            print("broken: " + "; ".join(broken), file=sys.stderr)
            return 1

    trajectories, clips = lake.read_table("trajectories"), lake.read_table("clips")
    params = CurationParams()
    episodes = curate(trajectories, clips, params).to_pylist()
    truth = labels(corpus)
    errors = final_error(corpus, trajectories, clips)
    extracted = [e for e in episodes if e["reject_reason"] not in ("extraction_failed", "too_short")]
    if not extracted:
        print(f"none of {len(episodes)} episodes was extracted: no trajectory to measure the filters on",
              file=sys.stderr)
        return 1
    ids = {e["clip_id"] for e in extracted}
    static = {c for c in ids if "static_object_narration" in truth.get(c, ())}
    registration = {c for c in ids if truth.get(c, set()) & REGISTRATION}
    measured_bad = {c for c in ids if errors.get(c, 0.0) > 0.05}
    clean = {c for c in ids if not truth.get(c)}
    by_bgts = {e["clip_id"] for e in extracted if e["bgts"] > params.delta_bgts}
    by_td = {e["clip_id"] for e in extracted if e["travel_distance"] > params.delta_td}

    print(f"\nepisodes: {len(episodes)} candidates, {len(extracted)} extracted "
          f"({sum(e['reject_reason'] == 'extraction_failed' for e in episodes)} extraction failures)")
    print(f"labels among extracted: {len(static)} static-object, {len(registration)} registration-failure causes, "
          f"{len(clean)} clean; {len(measured_bad)} with final position error > 5 cm")
    print(f"BGTS > {params.delta_bgts}:  {pr(by_bgts, static, ids)}  (positives: static-object narrations)")
    print(f"TD > {params.delta_td} m:  {pr(by_td, registration, ids)}  (positives: abrupt camera / textureless)")
    print(f"TD > {params.delta_td} m:  {pr(by_td, measured_bad, ids)}  (positives: error > 5 cm)")
    print(f"TD > {params.delta_td} m:  {pr(by_td, registration & measured_bad, ids)}  "
          f"(positives: injected cause that did break the trajectory, error > 5 cm)")
    dropped_clean = (by_bgts | by_td) & clean
    print(f"clean clips dropped by the two filters: {len(dropped_clean)}/{len(clean)} "
          f"({100 * len(dropped_clean) / max(1, len(clean)):.1f} %)")
    td_clean = np.array([e["travel_distance"] for e in extracted if e["clip_id"] in clean])
    if len(td_clean):
        q = np.quantile(td_clean, [0.5, 0.9, 0.95, 0.99, 1.0])
        print("travel distance of clean clips (m): median {:.3f}  p90 {:.3f}  p95 {:.3f}  p99 {:.3f}  max {:.3f}".format(*q))
    print("\nBGTS ablation (episodes kept, travel-distance filter on):")
    for threshold in (0.5, 0.7, 1.0):
        kept = [e for e in extracted if e["bgts"] <= threshold and e["travel_distance"] <= params.delta_td]
        kept_static = sum(e["clip_id"] in static for e in kept)
        print(f"  delta_BGTS {threshold:.1f}: {len(kept):4d} kept, of which {kept_static} static-object")
    return 0


if __name__ == "__main__":
    sys.exit(main())
