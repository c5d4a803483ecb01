"""egolake compare at the tiny preset: scratch, ego and bridge (the Bridge-format set generated on demand)
pre-trained (not scratch), post-trained on one demo and evaluated with one rollout, with lineage from each
eval_results row to its mixture and training runs, and the report; then the same comparison with an ego mixture
re-curated at another delta_BGTS merges, trains and evaluates only that one and leaves the lake's episodes as they
were, and one more with an ego fraction only that one."""
from __future__ import annotations

import json

import numpy as np
import pytest

from egolake.cli import main
from egolake.errors import EgolakeError
from egolake.lake import Lake
from export_helpers import clip_row, write_video
from schemas import from_rows
from tasks.compare.stage import MixturePlan, ego_sources, plan_mixtures
from tasks.curate.episodes import CurationParams
from tasks.curate.stage import curate_shard

FRAMES, STRIDE = 8, 2


def trajectory(clip: dict, cosine: float) -> dict:
    """A 10 cm carry whose object track and background track make the angle of `cosine`: BGTS = cosine."""
    t = np.arange(FRAMES)
    background = np.stack([cosine * t, np.sqrt(1 - cosine**2) * t], axis=1) * 3 + 20
    return {
        "clip_id": clip["clip_id"], "dataset": clip["dataset"], "status": "ok", "error": None,
        "timestamps": (clip["t_start"] + t * STRIDE / 30).tolist(),
        "positions": np.stack([0.1 * t / FRAMES, 0 * t, 0.5 + 0 * t], axis=1).tolist(),
        "quaternions": [[0.0, 0.0, 0.0, 1.0]] * FRAMES,
        "object_track_2d": np.stack([100 + 5.0 * t, 50 + 0 * t], axis=1).tolist(),
        "background_track_2d": background.tolist(), "diagnostics": None, "extractor_version": "test",
        "backends": None,
    }


@pytest.fixture(scope="module")
def inputs(tmp_path_factory):
    """A lake of three extracted clips with BGTS 0.0, 0.6 and 0.9, curated at delta_BGTS 0.7 (two kept)."""
    root = tmp_path_factory.mktemp("compare")
    lake = Lake(root / "lake")
    video = write_video(root / "videos" / "v1.mp4")
    clips = [clip_row(video, f"a{k}", 0.1 * k, 0.1 * k + 0.6) for k in range(3)]
    with lake.attempt(stage="extract", dataset="ego4d", shard=0, run_id="t") as att:
        att.write("clips", from_rows("clips", clips))
        att.write("trajectories", from_rows("trajectories", [trajectory(c, b) for c, b in zip(clips, (0, 0.6, 0.9))]))
    curate_shard(lake, "ego4d", 0, CurationParams(), "t")
    return lake


def _compare(lake, out, *extra):
    return main(["compare", "--lake", lake.url, "--mixtures", "scratch,ego,bridge", "--preset", "tiny",
                 "--pretrain-steps", "3", "--posttrain-steps", "3", "--demos-per-task", "1", "--rollouts", "1",
                 "--tasks", "carrot-pot", "--batch", "4", "--workers", "0", "--bridge-per-task", "1",
                 "--out", str(out), *extra])


def test_compare_trains_evaluates_reports_and_reuses(prefect_api, inputs, tmp_path):
    lake, out = inputs, tmp_path / "out"
    assert _compare(lake, out) == 0

    rows = lake.read_table("eval_results").to_pylist()
    assert sorted(r["mixture"] for r in rows) == ["bridge", "ego", "scratch"]
    assert {r["task"] for r in rows} == {"carrot-pot"}
    checkpoints = {c["checkpoint_id"]: c for c in lake.read_table("checkpoints").to_pylist()}
    runs = {r["run_id"]: r for r in lake.read_table("train_runs").to_pylist()}
    assert sorted(r["flow"] for r in runs.values()) == ["posttrain"] * 3 + ["pretrain"] * 2
    for row in rows:  # lineage: the row's checkpoint -> its posttrain run -> the pretrain checkpoint -> the mixture
        post = checkpoints[row["checkpoint"]]
        assert post["flow"] == "posttrain" and runs[post["run_id"]]["steps_done"] == 3
        if row["mixture"] == "scratch":
            assert post["init_checkpoint"] is None
            continue
        pre = checkpoints[post["init_checkpoint"]]
        assert pre["flow"] == "pretrain"
        assert json.loads(runs[pre["run_id"]]["data_manifest"])["mixture"] == row["mixture"]
    assert sorted({m["mixture"] for m in lake.read_table("mixtures").to_pylist()}) == ["bridge", "ego"]
    from tasks.evaluate.rollout import rollout_seed
    assert {r["seed"] for r in rows}.isdisjoint({rollout_seed(0, "carrot-pot", k) for k in range(10)})  # not a demo's

    report = (out / "report.md").read_text()
    assert "## Table II" in report and "Table III" not in report
    for mixture in ("scratch", "ego", "bridge"):
        assert f"| {mixture} | " in report
    assert (out / "fig4_success.png").stat().st_size > 10_000

    # one more mixture: only it is merged, trained and evaluated; the lake keeps its own curation
    episodes = lake.read_table("episodes").to_pylist()
    assert _compare(lake, out, "--bgts", "0.5") == 0
    runs = lake.read_table("train_runs").to_pylist()
    assert len(runs) == 7 and sorted(r["flow"] for r in runs).count("pretrain") == 3
    rows = lake.read_table("eval_results").to_pylist()
    assert sorted(r["mixture"] for r in rows) == ["bridge", "ego", "ego-bgts0.5", "scratch"]
    assert lake.read_table("episodes").to_pylist() == episodes
    report = (out / "report.md").read_text()
    assert "| 0.5 | ego-bgts0.5 | 1 | " in report and "| 0.7 | ego | 2 | " in report  # Table III
    assert report.count("| reused ") == 2 + 3 + 3  # the second run: scratch has no pretrain step
    assert _compare(lake, out, "--bgts", "0.5", "--ego-fractions", "0.5") == 0
    assert len(lake.read_table("train_runs")) == 9
    rows = lake.read_table("eval_results").to_pylist()
    assert sorted(r["mixture"] for r in rows) == ["bridge", "ego", "ego-bgts0.5", "ego-frac0.5", "scratch"]
    fraction = next(m for m in lake.read_table("mixtures").to_pylist() if m["mixture"] == "ego-frac0.5")
    assert fraction["episodes"] == 1 and fraction["ego_fraction"] == 0.5
    assert [r["flow"] for r in lake.runs().to_pylist()].count("merge") == 4  # ego, bridge, ego-bgts0.5, ego-frac0.5


def test_ego_on_a_lake_without_episodes_fails_with_one_message(prefect_api, tmp_path, capsys):
    assert main(["compare", "--lake", str(tmp_path / "lake"), "--mixtures", "scratch,ego", "--out",
                 str(tmp_path / "out")]) == 2
    assert "mixture(s) ego need the lake's kept episodes" in capsys.readouterr().err


def test_mixture_plans():
    plans = plan_mixtures(["scratch", "ego+bridge", "mine"], bgts=[0.5], ego_fractions=[0.1])
    assert plans == [MixturePlan("scratch"), MixturePlan("ego+bridge", ego_weight=0.5, bridge_weight=0.5),
                     MixturePlan("mine", recorded=True), MixturePlan("ego-bgts0.5", ego_weight=1.0, delta_bgts=0.5),
                     MixturePlan("ego-frac0.1", ego_weight=1.0, ego_fraction=0.1)]
    assert [p.ego_key for p in plans if p.needs_ego] == ["ego", "ego-bgts0.5", "ego"]
    for bad in ({"names": ["ego", "ego"]}, {"names": ["ego"], "ego_fractions": [0]}, {"names": ["a b"]},
                {"names": ["ego"], "bgts": [1.5]}):
        with pytest.raises(EgolakeError):
            plan_mixtures(**bad)
    exports = [{"root": "/x/e_15fps", "fps": 15, "frames": 30}, {"root": "/x/e_10fps", "fps": 10, "frames": 10}]
    assert ego_sources(exports, 0.5) == ["ego_15fps=/x/e_15fps:0.375", "ego_10fps=/x/e_10fps:0.125"]


def test_report_keeps_suites_apart_and_gives_the_grasp_rate(tmp_path):
    """Two mixtures evaluated on one task of each suite: each suite has its own average (never pooled), Table III
    and the figure use the paper suite's, and the grasp table gives SIMPLER's partial success."""
    from tasks.compare.report import write_report
    from tasks.compare.stage import Settings
    from tasks.evaluate.report import results_table
    from tasks.evaluate.rollout import RolloutResult

    def rows(mixture, aloha_scores, simpler_grasps):
        results = [RolloutResult("carrot-pot", "i", k, k, score, score > 0, score == 1, False, False, 120)
                   for k, score in enumerate(aloha_scores)]
        results += [RolloutResult("simpler-stack-cube", "i", k, k, float(k == 0 and grasped), grasped,
                                  k == 0 and grasped, False, False, 120) for k, grasped in enumerate(simpler_grasps)]
        return results_table("run", "checkpoint:x", results, "ck", mixture).to_pylist()

    results = [{"mixture": "scratch", "rows": rows("scratch", [0, 0.5], [False, False]), "ego_only": False,
                "recurated": False, "pretrain": None, "posttrain": None, "evaluation": None},
               {"mixture": "ego", "rows": rows("ego", [1, 0.5], [True, True]), "ego_only": True, "recurated": False,
                "pretrain": None, "posttrain": None, "evaluation": None}]
    settings = Settings(preset="tiny", pretrain_steps=1, posttrain_steps=1, demos_per_task=1, rollouts=2, seed=0,
                        tasks=("carrot-pot", "simpler-stack-cube"), train_vision=True, shift=4)
    table_ii, path = write_report(str(tmp_path), "run", settings, results)
    assert table_ii.splitlines()[0] == ("| mixture | carrot-pot | **Average (aloha)** | simpler-stack-cube | "
                                        "**Average (simpler)** |")
    assert table_ii.splitlines()[2] == "| scratch | 25.0 ± 25.0 | 25.0 ± 25.0 | 0.0 ± 0.0 | 0.0 ± 0.0 |"
    assert table_ii.splitlines()[3] == "| ego | 75.0 ± 25.0 | 75.0 ± 25.0 | 50.0 ± 50.0 | 50.0 ± 50.0 |"
    report = open(path).read()
    grasp = report.split("## Grasp rate")[1].split("##")[0]
    assert "| ego | 100.0 | 100.0 | 100.0 | 100.0 |" in grasp and "| scratch | 50.0 | 50.0 | 0.0 | 0.0 |" in grasp
    assert "vision tower trained, images shifted by up to 4 px" in report
    assert f"on layouts none of the demos has (evaluation seed {settings.evaluation_seed})" in report
    assert (tmp_path / "fig4_success.png").stat().st_size > 10_000


def test_mixtures_are_evaluated_on_layouts_none_of_their_demos_has():
    from tasks.compare.stage import Settings
    from tasks.evaluate.rollout import rollout_seed

    for seed in (0, 7):
        settings = Settings(preset="tiny", pretrain_steps=1, posttrain_steps=1, demos_per_task=25, rollouts=25,
                            seed=seed, tasks=("carrot-pot", "onion-bowl"))
        assert settings.evaluation_seed != seed
        for task in settings.tasks:
            demos = {rollout_seed(seed, task, k) for k in range(100)}  # every attempt the demo recorder may make
            evaluated = {rollout_seed(settings.evaluation_seed, task, k) for k in range(settings.rollouts)}
            assert not demos & evaluated and len(evaluated) == settings.rollouts
