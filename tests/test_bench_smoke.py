"""Every bench in bench/ runs at its smallest size, exits 0 and prints its key figures, so that a bench that broke
is found here and not when its figures are next quoted. The sizes are for speed only: the figures they print are
not the ones the docs quote.

Benches left out, each already exits non-zero when its run breaks:
- prefect_overhead.py: a `prefect server start` (about 20 s to healthy) and, per mode, a spawned worker pool that
  imports Prefect and the extraction stack; about 75 s at one video and one worker on 2 cores, more than this whole
  test is allowed. A cheap run would need an in-process server option (prefect_test_harness).
- fault_matrix.py: ten cases, each an ingest through the CLI on a fresh lake (a few minutes); it has no smaller
  size. It would need a `--cases` selection to run one class here.
- ingest_scaleout.py: a `prefect server start`, two Dask clusters of separate scheduler and worker processes and
  three CLI ingests of a synthetic corpus of the four datasets (minutes at its smallest corpus); the path it
  measures is tested in tests/test_flows.py (an existing Dask cluster's rows).
- compare_mixtures.py: synthesises and ingests a corpus of 90 actions per dataset, then pre-trains, post-trains and
  evaluates four mixtures (tens of minutes). It would need its corpus size, `--min-episodes` and training steps
  all turned down at once, e.g. a `--smoke` preset of CALIBRATED.
"""
import os
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

BENCH = Path(__file__).resolve().parents[1] / "bench"
NUMBER = r"-?\d+(?:\.\d+)?"
# script -> (its smallest arguments, the lines its figures are on)
SMOKE = {
    "curation_filters.py": (
        ["--clips", "1", "--fisheye-size", "160", "--pinhole-size", "160x120"],
        [r"^episodes: \d+ candidates, [1-9]\d* extracted", r"^BGTS > 0\.7:  precision", r"^TD > 0\.7 m:  precision",
         r"^  delta_BGTS 0\.7: +\d+ kept"]),
    "eval_env.py": (
        ["--steps", "5", "--rollouts", "4"],
        [rf"^control steps/s, physics only .*: +{NUMBER}$",
         rf"^expert rollouts/min, 2 worker\(s\): +{NUMBER}  \(mean score {NUMBER}\)$",
         rf"^ratio 2 workers / 1: +{NUMBER}$"]),
    "export_speed.py": (
        ["--videos", "1", "--episodes", "2", "--frames", "6", "--size", "160x120"],
        [r"^2 episodes, 12 frames, codec", rf"^export +{NUMBER} s +{NUMBER} episodes/s +{NUMBER} frames/s$",
         rf"^export / decode time: {NUMBER}x$"]),
    # the Aria poses (slam) instead of colored ICP: seconds instead of a minute, and the book of seed 5 tracks at
    # 320 px, so the error columns are numbers
    "extract_accuracy.py": (
        ["--datasets", "nymeria", "--configs", "slam", "--videos", "1", "--clips", "1", "--seed", "5",
         "--fisheye-size", "320"],
        [rf"^\| nymeria +\| +1/1 \(100%\) \| +{NUMBER} / +{NUMBER} \| +{NUMBER} / +{NUMBER} \| +{NUMBER} / +{NUMBER} \|",
         r"^  speed nymeria: 1 clips in"]),
    "extract_yield.py": (
        ["--seeds", "5", "--datasets", "nymeria", "--clips", "1", "--fisheye-size", "160", "--configs", "slam"],
        [r"^\| nymeria \| 1/1 \| 1/1 \(100%\) \| - \| 0 \(0\) \| 1/1 \(100%\) \|$", rf"^extracted clips: position {NUMBER} / {NUMBER} mm"]),
    "extract_speed.py": (
        ["--clips", "1", "--frames", "8", "--size", "120x160"],
        [rf"^total +{NUMBER} +{NUMBER} +{NUMBER}$",
         rf"^accuracy: median position error {NUMBER} mm, median rotation error {NUMBER} deg",
         rf"^with the photometric refinement / default: {NUMBER}x the time, rotation stage {NUMBER}x$"]),
    "lake_write_query.py": (
        ["--rows", "200", "--shards", "2"],
        [rf"^write: 200 episode rows in 2 shards, {NUMBER} s -> [\d,]+ rows/s",
         rf"^duckdb +{NUMBER} ms", rf"^pandas +{NUMBER} ms .* ratio pandas/duckdb"]),
    "mixture_read.py": (
        ["--episodes", "1", "--frames", "6", "--preset", "tiny", "--batch", "2", "--batches", "2"],
        [rf"^mixture DataLoader: +{NUMBER} samples/s", rf"^LeRobotDataset \(pyav, chunk \d+\): +{NUMBER} samples/s",
         rf"^ratio mixture / LeRobotDataset: {NUMBER}x$"]),
    "plan_scale.py": (
        ["--sizes", "1000,2000", "--repeat", "1", "--opens", "2"],
        [rf"^plan_units +{NUMBER} +{NUMBER} +{NUMBER} +{NUMBER}", rf"^catalog refresh +{NUMBER} +{NUMBER} +{NUMBER}",
         rf"^egolake shards +{NUMBER} +{NUMBER} +{NUMBER}", r"^worse than linear: "]),
    "rollout_diagnostics.py": (
        ["--policy", "expert", "--rollouts", "1"],
        [r"^carrot-pot +#0 +score 1\.00 grasped True +closest +\d\.\d cm",
         rf"^all +1\.000 +4/4 +{NUMBER} cm +4/4 +0/4$"]),
    "synth_speed.py": (
        ["--clips", "1", "--datasets", "nymeria", "--fisheye-size", "160", "--trajectory-hz", "100"],
        [rf"^nymeria +\d+ +1 +{NUMBER} +{NUMBER} +{NUMBER}$", rf"^all +\d+ +1 +{NUMBER} +{NUMBER} +{NUMBER}$"]),
    # the preset's random VLM (no --vlm folder), the expert reader: 2 episodes per task, 1 of them held out
    "vlm_grounding_probe.py": (
        ["--preset", "tiny", "--reader", "expert", "--episodes-per-task", "2", "--steps", "5"],
        [r"^\d+ moments of 2 episodes per task .* expert, 5 steps$",
         rf"^food third-person x +{NUMBER} +{NUMBER} +{NUMBER} +{NUMBER} +{NUMBER}$",
         rf"^container wrist y +{NUMBER} +{NUMBER} +{NUMBER} +(?:{NUMBER}|-) +(?:{NUMBER}|-)$"]),
    "tower_localization.py": (
        ["--preset", "tiny", "--layouts-per-task", "2", "--test-episodes-per-task", "1", "--steps", "3",
         "--batch", "4"],
        [r"^8 training views of 2 layouts per task and \d+ test moments \(\d+ at start\) .* tiny tower, 3 steps "
         r"at batch 4$",
         rf"^patch +{NUMBER} +{NUMBER}(?: +{NUMBER}){{6}} +1\.00 +1\.00$",
         rf"^conv +{NUMBER} +{NUMBER}(?: +{NUMBER}){{6}} +{NUMBER} +{NUMBER}$"]),
    "train_speed.py": (
        ["--presets", "tiny", "--batch", "1", "--steps", "1"],
        [rf"^tiny +{NUMBER} / {NUMBER} +{NUMBER} +{NUMBER} +{NUMBER}% +{NUMBER}% +{NUMBER} +{NUMBER}x +{NUMBER} "
         rf"+{NUMBER}x +\d+$"]),
}
EXCLUDED = {"prefect_overhead.py", "fault_matrix.py", "ingest_scaleout.py", "compare_mixtures.py"}
HELPERS = {"corpus_units.py"}  # imported by benches, not one itself


def test_every_bench_is_smoked_or_excluded_with_a_reason():
    assert {p.name for p in BENCH.glob("*.py")} == set(SMOKE) | EXCLUDED | HELPERS


@pytest.mark.parametrize("script", sorted(SMOKE))
def test_bench_runs_small(script, tmp_path):
    arguments, figures = SMOKE[script]
    env = {**os.environ, "MUJOCO_GL": "egl", "HF_HUB_OFFLINE": "1", "TMPDIR": str(tmp_path)}
    done = subprocess.run([sys.executable, str(BENCH / script), *arguments], capture_output=True, text=True,
                          env=env, cwd=BENCH.parent, timeout=300)
    assert done.returncode == 0, f"{script} exited {done.returncode}:\n{done.stderr[-3000:]}"
    missing = [f for f in figures if not re.search(f, done.stdout, re.MULTILINE)]
    assert not missing, f"{script} printed no line matching {missing}:\n{done.stdout[-3000:]}"


def test_the_grounding_probe_tells_information_from_none():
    import importlib.util

    spec = importlib.util.spec_from_file_location("vlm_grounding_probe", BENCH / "vlm_grounding_probe.py")
    probe = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(probe)
    rng = np.random.default_rng(0)
    x = rng.normal(size=(400, 8))
    y = np.stack([x @ rng.normal(size=8), rng.normal(size=400)], axis=1)  # one target linear in x, one unrelated
    visible = np.ones_like(y, dtype=bool)
    visible[::3, 0] = False  # moments where the object is out of view are not scored
    episode = np.tile(np.repeat(np.arange(8), 25), 2)  # two tasks of 8 episodes, 25 moments each
    held_out = probe.splits(episode)["held out"]
    assert set(held_out // 200) == {0, 1} and set(episode[held_out]) == {6, 7}  # the later episodes of each task
    errors = probe.reader_errors(probe.ridge_predictions(x, y, episode, ridge=1e-3), y, visible, episode)
    fit, held_out = errors["fit"]["relative"], errors["held out"]["relative"]
    assert fit[0] < 0.01 and held_out[0] < 0.01
    assert 0.9 < fit[1] <= 1.0 and held_out[1] > 0.95


def test_the_expert_reader_finds_what_the_frozen_prefix_shows():
    """A bright square at a random patch of a dark third-person image: told its position, a new expert reads it
    from the frozen random VLM's prefix in layouts it never saw; a column unrelated to the images it cannot read."""
    import importlib.util

    import torch

    from tasks.policy.config import preset
    from tasks.policy.data import prefix_table_of
    from tasks.policy.model import Pi0
    from tasks.policy.tokenizer import make_tokenizer

    spec = importlib.util.spec_from_file_location("vlm_grounding_probe", BENCH / "vlm_grounding_probe.py")
    probe = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(probe)
    torch.manual_seed(0)
    model = Pi0(preset("tiny")).eval()
    size, patch = model.cfg.vision.image_size, model.cfg.vision.patch_size
    grid, n = size // patch, 240
    rng = np.random.default_rng(0)
    cells = rng.integers(0, grid, size=(n, 2))  # (column, row) of the square
    images = -np.ones((n, 2, 3, size, size), dtype=np.float32)  # [-1, 1]: black
    for i, (col, row) in enumerate(cells):
        images[i, 0, :, row * patch:(row + 1) * patch, col * patch:(col + 1) * patch] = 1.0
    tokens, token_mask = make_tokenizer("bytes", model.cfg.max_tokens).encode("put the square")
    table = prefix_table_of(n, lambda rows: {"images": images[rows], "image_mask": np.ones((len(rows), 2), bool),
                                             "tokens": np.stack([tokens] * len(rows)),
                                             "token_mask": np.stack([token_mask] * len(rows))},
                            model.prefix_cache, "cpu")
    y = np.concatenate([(cells + 0.5) / grid * 2 - 1, rng.normal(size=(n, 1))], axis=1)
    visible = np.ones_like(y, dtype=bool)
    episode = np.repeat(np.arange(12), 20)
    predicted = probe.expert_predictions(model, table, y, visible, episode, steps=1000, lr=3e-3)
    held_out = probe.reader_errors(predicted, y, visible, episode)["held out"]["relative"]
    assert held_out[:2].max() < 0.3, held_out
    assert held_out[2] > 0.9, held_out
