"""The mixture comparison in miniature, timed: `egolake compare` for scratch, ego, bridge and ego+bridge on the
four evaluation tasks, with the ego mixture taken from a synthetic corpus of the four datasets (the scene assets of
the evaluation: the same foods and containers, the same verbs).

The corpus (synth + ingest into the bench's lake) and the sim-pretrained VLM every mixture's expert sees frozen
(`egolake vlm-pretrain`, the stand-in for the paper's PaliGemma) are built once under --cache and reused while their
settings are the same; their build times are printed but not counted. The comparison then runs through the real CLI; its steps are
cached by their inputs (a second run with one more mixture trains only that one). Printed: the corpus (kept episodes
per dataset, build time), the wall time of the comparison and of each pre-train, post-train and evaluate run it
started (from the lake's `runs`), the budget check, and Table II.

Usage: python bench/compare_mixtures.py --cache DIR [--clips 90] [--mixtures scratch,ego,bridge,ego+bridge]
       [--budget-min 75] [--vlm DIR] [any `egolake compare` option, e.g. --posttrain-steps 3000]
Exits non-zero when a step fails, the corpus keeps fewer than --min-episodes episodes, or the comparison runs over
--budget-min."""
from __future__ import annotations

import argparse
import json
import os
import sys
import time
from datetime import datetime, timezone
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from egolake.cli import main  # noqa: E402
from egolake.lake import Lake  # noqa: E402

DATASETS = ("ego4d", "egoexo4d", "hdepic", "nymeria")
# The settings the comparison runs unless overridden after the bench's options (later options win): the small
# preset on the bench's sim-pretrained VLM, frozen, as calibrated (docs/experiments.md: at these settings scratch
# scored 0.125 +- 0.030 on the comparison's 100 evaluation layouts and the four mixtures took 56.5 min, session 22),
# rollouts in two processes (1.25 times the rollouts per minute of one on 2 cores, bench/eval_env.py)
SETTINGS = ["--preset", "small", "--pretrain-steps", "1000", "--posttrain-steps", "6000", "--demos-per-task", "25",
            "--rollouts", "25", "--batch", "32", "--lr", "1e-3", "--lr-schedule", "cosine", "--warmup-steps", "100",
            "--workers", "2"]
# the best VLM of the calibration so far: one view of each of 6,000 layouts of the four-task suite (session 18), a
# hybrid tower trained first alone to see and locate the objects, then with the grounding (session 21)
VLM_SETTINGS = ["--suite", "aloha", "--episodes-per-task", "1500", "--views-per-episode", "1", "--stem", "conv",
                "--locate", "--tower-steps", "2000", "--steps", "1000"]


def build_corpus(cache: Path, clips: int, seed: int) -> tuple[Lake, float]:
    """The bench's lake, ingested from its synthetic corpus; (lake, build seconds, 0 when reused)."""
    key = f"corpus-{clips}x-seed{seed}"
    lake_dir, corpus, done = cache / key / "lake", cache / key / "corpus", cache / key / "built.json"
    if done.is_file():
        return Lake(lake_dir), 0.0
    start = time.perf_counter()
    # the demo's sizes: objects must cover enough pixels to track (docs/extraction.md)
    if main(["synth", "--dataset", "all", "--out", str(corpus), "--clips", str(clips), "--seed", str(seed),
             "--fisheye-size", "448", "--pinhole-size", "448x336", "--trajectory-hz", "200"]):
        raise SystemExit("synth failed")
    # failed shards (the corpus corrupts some videos on purpose) are reported by ingest and do not stop the bench
    main(["ingest", "--lake", str(lake_dir), "--shards", "8",
          *[a for d in DATASETS for a in ("--source", f"{d}={corpus / d}")]])
    seconds = time.perf_counter() - start
    done.write_text(json.dumps({"seconds": seconds}))
    return Lake(lake_dir), seconds


def build_vlm(cache: Path, preset: str, seed: int) -> tuple[Path, float]:
    """The VLM folder under the cache; (folder, build seconds, 0 when reused)."""
    folder = cache / f"vlm-{preset}-seed{seed}-{'-'.join(a.lstrip('-') for a in VLM_SETTINGS)}"
    if folder.is_dir():
        return folder, 0.0
    start = time.perf_counter()
    if main(["vlm-pretrain", "--preset", preset, "--out", str(folder), "--seed", str(seed), *VLM_SETTINGS]):
        raise SystemExit("vlm-pretrain failed")
    return folder, time.perf_counter() - start


def kept_episodes(lake: Lake) -> dict[str, int]:
    counts: dict[str, int] = {}
    for row in lake.read_table("episodes").select(["dataset", "kept"]).to_pylist():
        counts[row["dataset"]] = counts.get(row["dataset"], 0) + int(row["kept"])
    return counts


def runs_since(lake: Lake, since: datetime) -> list[dict]:
    return sorted((r for r in lake.runs().to_pylist() if r["started_at"] and r["started_at"] >= since
                   and r["flow"] in ("merge", "pretrain", "posttrain", "evaluate")), key=lambda r: r["started_at"])


def main_bench() -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--cache", required=True, type=Path, help="folder for the corpus, its lake and the comparison")
    p.add_argument("--clips", type=int, default=90, help="synthetic actions per dataset (default %(default)s)")
    p.add_argument("--corpus-seed", type=int, default=0)
    p.add_argument("--min-episodes", type=int, default=200, help="kept episodes the corpus must reach")
    p.add_argument("--mixtures", default="scratch,ego,bridge,ego+bridge")
    p.add_argument("--budget-min", type=float, default=75.0)
    p.add_argument("--vlm", type=Path, help="a VLM folder of `egolake vlm-pretrain` to use instead of the bench's own")
    args, compare_options = p.parse_known_args()
    os.environ.setdefault("MUJOCO_GL", "egl")

    lake, build_s = build_corpus(args.cache, args.clips, args.corpus_seed)
    kept = kept_episodes(lake)
    print(f"corpus: {sum(kept.values())} kept episodes ({', '.join(f'{d} {n}' for d, n in sorted(kept.items()))}); "
          + (f"built in {build_s / 60:.1f} min" if build_s else "reused from the cache"))
    if sum(kept.values()) < args.min_episodes:
        print(f"the corpus keeps fewer than {args.min_episodes} episodes: raise --clips", file=sys.stderr)
        return 1

    vlm, vlm_s = (args.vlm, 0.0) if args.vlm else build_vlm(args.cache, "small", args.corpus_seed)
    print(f"VLM: {vlm} " + (f"built in {vlm_s / 60:.1f} min" if vlm_s else "reused from the cache"))

    since = datetime.now(timezone.utc)
    start = time.perf_counter()
    rc = main(["compare", "--lake", lake.url, "--mixtures", args.mixtures, "--out", str(args.cache / "compare"),
               "--vlm", str(vlm), *SETTINGS, *compare_options])
    wall_min = (time.perf_counter() - start) / 60
    print("\nruns started by this comparison:")
    for r in runs_since(lake, since):
        seconds = (r["finished_at"] - r["started_at"]).total_seconds() if r["finished_at"] else float("nan")
        print(f"  {r['flow']:9s} {r['status']:9s} {seconds / 60:6.1f} min  {r['run_id']}")
    print(f"compare wall time: {wall_min:.1f} min (budget {args.budget_min:g} min: "
          f"{'within' if wall_min <= args.budget_min else 'OVER'})")
    if rc:
        return rc
    return 0 if wall_min <= args.budget_min else 1


if __name__ == "__main__":
    sys.exit(main_bench())
