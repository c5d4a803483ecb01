"""Extraction yield over fresh seeds: the share of clean clips (no injected failure) that come out of the real ingest
path with status 'ok', per dataset and per seed, and the error types of the rest. A clean clip whose object shows
no pixel in any frame of its action (hidden in the hand from before it moves until after) is counted apart: no
extractor can see it, and its rejection is the right outcome.

For each seed a synthetic corpus without injected failures is generated once (at the demo's sizes by default,
448 px fisheye and 448x336 pinhole) and cached under --corpora; each configuration of bench/extract_accuracy.py
(`auto`, what `egolake ingest` runs: dataset poses where they ship, colored ICP elsewhere) is then ingested per
dataset into a temporary lake and scored against the ground truth.

    MUJOCO_GL=egl .venv/bin/python bench/extract_yield.py --seeds 11,22,33,44,55 --corpora /tmp/yield
    MUJOCO_GL=egl .venv/bin/python bench/extract_yield.py --seeds 11 --clips 3 --configs auto,klt-15-dense
    MUJOCO_GL=egl .venv/bin/python bench/extract_yield.py --seeds 66 --datasets hdepic --per-clip

Exits non-zero when the run breaks (an adapter or a unit fails).
"""
from __future__ import annotations

import argparse
import sys
import tempfile
import time
from collections import Counter, defaultdict
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from extract_accuracy import CONFIGS, DATASETS, evaluate, run_ingest  # noqa: E402  (bench/, the script's folder)
from tasks.synth.plan import FailureRates  # noqa: E402

NO_FAILURES = FailureRates(static_object_narration=0.0, abrupt_camera_motion=0.0, textureless_view=0.0,
                           malformed_annotation=0.0, corrupt_video=0.0)


def corpus_for(seed: int, args) -> Path:
    """The seed's corpus, generated on first use (a `.done` marker says it is whole)."""
    folder = args.corpora / f"seed-{seed}-{args.clips}x-{args.fisheye_size}-{args.pinhole_size}"
    if not (folder / ".done").exists():
        from tasks.synth import generate

        width, height = (int(x) for x in args.pinhole_size.split("x"))
        started = time.perf_counter()
        for dataset in DATASETS:
            generate(dataset, str(folder), clips=args.clips, seed=seed, rates=NO_FAILURES,
                     fisheye_size=args.fisheye_size, pinhole_size=(width, height), trajectory_hz=200, progress=False)
        (folder / ".done").touch()
        print(f"generated {folder} in {time.perf_counter() - started:.0f} s")
    return folder


def share(count: int, total: int) -> str:
    return f"{count}/{total} ({100 * count / total:.0f}%)" if total else "0/0"


def error_line(name: str, clips: list[tuple[np.ndarray, np.ndarray]]) -> str:
    """Position and rotation errors pooled over the frames of the clips (median / p90)."""
    if not clips:
        return f"{name}: none"
    pos, rot = np.concatenate([c[0] for c in clips]) * 1000, np.concatenate([c[1] for c in clips])
    pos, rot = pos[np.isfinite(pos)], rot[np.isfinite(rot)]
    return (f"{name}: position {np.median(pos):.1f} / {np.percentile(pos, 90):.1f} mm, rotation "
            f"{np.median(rot):.2f} / {np.percentile(rot, 90):.2f} deg (median / p90 over frames)")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seeds", default="11,22,33,44,55")
    ap.add_argument("--configs", default="auto", help="of: " + ", ".join(CONFIGS))
    ap.add_argument("--datasets", default=",".join(DATASETS))
    ap.add_argument("--clips", type=int, default=3, help="actions per dataset and seed")
    ap.add_argument("--fisheye-size", type=int, default=448)
    ap.add_argument("--pinhole-size", default="448x336")
    ap.add_argument("--per-clip", action="store_true", help="one line per clean clip: its object, error or failure")
    ap.add_argument("--corpora", type=Path, default=Path(tempfile.gettempdir()) / "egolake-yield-corpora")
    args = ap.parse_args(argv)
    seeds = [int(s) for s in args.seeds.split(",")]
    datasets = [d for d in args.datasets.split(",") if d]
    corpora = {seed: corpus_for(seed, args) for seed in seeds}
    broken = []
    extracted: dict[str, dict] = {}  # config -> (seed, clip id) -> (position m, rotation deg) per frame
    for config_name in args.configs.split(","):
        # (dataset, seed) -> count, of the clean clips whose object shows in some frame of its action
        ok, clean = defaultdict(int), defaultdict(int)
        hidden, hidden_ok = defaultdict(int), defaultdict(int)  # the others: no extractor can see them
        errors: dict[str, Counter] = defaultdict(Counter)
        extracted[config_name] = {}
        with tempfile.TemporaryDirectory(prefix="extract-yield-") as tmp:
            for seed, corpus in corpora.items():
                for dataset in datasets:
                    try:
                        lake, recorder, _, _, failed_units = run_ingest(
                            corpus, dataset, CONFIGS[config_name], Path(tmp) / f"{seed}-{dataset}", 10**6, 2)
                    except Exception as exc:  # noqa: BLE001 - report, measure the rest, exit non-zero
                        broken.append(f"{config_name} seed {seed} {dataset}: {type(exc).__name__}: {exc}")
                        continue
                    broken += [f"{config_name} seed {seed} {dataset}: {message}" for message in failed_units]
                    result = evaluate(corpus, dataset, lake, recorder)
                    unseen = set(result["never_in_sight"])
                    ok[dataset, seed] = len(set(result["ok"]) - unseen)
                    clean[dataset, seed] = len(set(result["clean"]) - unseen)
                    hidden[dataset, seed], hidden_ok[dataset, seed] = len(unseen), len(unseen & set(result["ok"]))
                    if args.per_clip:
                        print("\n".join(f"{config_name} seed {seed} {dataset}: {line}"
                                         for line in result["clip_lines"]))
                    errors[dataset].update(result["errors"])
                    for clip_id, position, rotation in zip(result["ok"], result["position_m"], result["rotation_deg"]):
                        extracted[config_name][seed, clip_id] = (position, rotation)
        print(f"\n### {config_name}: clean clips in sight extracted, per seed ({', '.join(map(str, seeds))}) and in "
              f"all; the clean clips whose object shows no pixel over its action, apart")
        print("| dataset | " + " | ".join(f"seed {s}" for s in seeds) + " | in sight | failures (all clean) | "
              "never in sight (extracted) | all clean |")
        print("|---|" + "---|" * (len(seeds) + 4))
        for dataset in datasets + ["overall"]:
            keys = [k for k in clean if dataset in ("overall", k[0])]
            total_ok, total = sum(ok[k] for k in keys), sum(clean[k] for k in keys)
            cells = [f"{sum(ok[k] for k in keys if k[1] == s)}/{sum(clean[k] for k in keys if k[1] == s)}"
                     for s in seeds]
            failures = (sum(errors.values(), Counter()) if dataset == "overall" else errors[dataset])
            unseen, unseen_ok = sum(hidden[k] for k in keys), sum(hidden_ok[k] for k in keys)
            print(f"| {dataset} | " + " | ".join(cells) + f" | {share(total_ok, total)} | "
                  + (", ".join(f"{name} {count}" for name, count in failures.most_common()) or "-")
                  + f" | {unseen} ({unseen_ok}) | {share(total_ok + unseen_ok, total + unseen)} |")
        print(error_line("extracted clips", list(extracted[config_name].values())))
    if len(extracted) > 1:  # configs that extract more clips are compared on the clips they all extract as well
        common = set.intersection(*(set(clips) for clips in extracted.values()))
        print(f"\n### the {len(common)} clips every config extracted, and the others each extracted")
        for config_name, clips in extracted.items():
            print(error_line(f"{config_name}: common", [clips[k] for k in sorted(common)]) + "; "
                  + error_line(f"{len(clips) - len(common)} others", [v for k, v in clips.items() if k not in common]))
            for seed, clip_id in sorted(k for k in clips if k not in common):
                print("    " + error_line(f"seed {seed} {clip_id}", [clips[seed, clip_id]]))
    for message in broken:
        print(f"broken: {message}", file=sys.stderr)
    return 1 if broken else 0


if __name__ == "__main__":
    raise SystemExit(main())
