"""A post-trained checkpoint through the real commands: `egolake posttrain` on scripted demonstrations, then
`egolake evaluate --policy checkpoint:PATH` in MuJoCo, with the checkpoint's lineage in eval_results."""
from __future__ import annotations

import numpy as np
import pytest

from egolake.cli import main
from egolake.errors import EgolakeError
from egolake.lake import Lake


@pytest.fixture(scope="module")
def demos(tmp_path_factory):
    from tasks.evaluate.demos import record_demos
    from tasks.evaluate.task import TASKS_BY_NAME

    root = tmp_path_factory.mktemp("sim") / "demos"
    record_demos(root, [TASKS_BY_NAME["carrot-pot"]], per_task=2, seed=3)
    return root


def test_posttrained_checkpoint_is_evaluated_with_lineage(demos, tmp_path):
    lake = tmp_path / "lake"
    assert main(["posttrain", "--lake", str(lake), "--data", str(demos), "--preset", "tiny", "--steps", "4",
                 "--batch", "4", "--lr", "1e-3", "--workers", "0", "--out", str(tmp_path / "post")]) == 0
    checkpoint = tmp_path / "post" / "step-000004"
    assert main(["evaluate", "--lake", str(lake), "--policy", f"checkpoint:{checkpoint}", "--tasks", "carrot-pot",
                 "--rollouts", "1", "--report", str(tmp_path / "report")]) == 0
    rows = Lake(lake).read_table("eval_results").to_pylist()
    trained = Lake(lake).read_table("checkpoints").to_pylist()
    assert len(rows) == 1 and len(trained) == 1
    assert rows[0]["policy"] == f"checkpoint:{checkpoint}"
    assert rows[0]["checkpoint"] == trained[0]["checkpoint_id"] and trained[0]["flow"] == "posttrain"
    assert rows[0]["steps"] > 0


def test_checkpoint_policy_acts_in_the_env_space(demos, tmp_path):
    from tasks.evaluate.env import PickPlaceEnv
    from tasks.evaluate.policies import make_policy
    from tasks.evaluate.task import TASKS_BY_NAME
    from tasks.policy.train import TrainConfig, train

    train(TrainConfig(data=[str(demos)], out=str(tmp_path / "run"), preset="tiny", steps=2, batch=2, workers=0))
    policy = make_policy(f"checkpoint:{tmp_path / 'run' / 'step-000002'}", {"n_action_steps": "3"})
    env = PickPlaceEnv(TASKS_BY_NAME["carrot-pot"])
    observation, _ = env.reset(seed=0)
    policy.reset(env, seed=7)
    chunk = policy.act(observation, env.task.instruction)
    policy.reset(env, seed=7)
    assert np.array_equal(policy.act(observation, env.task.instruction), chunk)  # seeded per rollout
    assert chunk.shape == (3, 7) and chunk.dtype == np.float32
    with pytest.raises(EgolakeError, match="no source 'bridge'"):
        make_policy(f"checkpoint:{tmp_path / 'run' / 'step-000002'}", {"source": "bridge"})
    with pytest.raises(EgolakeError, match="not an egolake policy checkpoint"):
        make_policy(f"checkpoint:{tmp_path}")
    env.close()


def test_a_recording_stopped_midway_leaves_no_dataset(tmp_path, monkeypatch):
    from tasks.evaluate import demos as demos_module
    from tasks.evaluate.task import TASKS_BY_NAME

    real, calls = demos_module.expert_episode, []

    def stopped_after_one(env, seed, noise):
        calls.append(seed)
        if len(calls) > 1:
            raise KeyboardInterrupt  # a kill between two episodes
        return real(env, seed, noise)

    monkeypatch.setattr(demos_module, "expert_episode", stopped_after_one)
    root = tmp_path / "demos"
    with pytest.raises(KeyboardInterrupt):
        demos_module.record_demos(root, [TASKS_BY_NAME["carrot-pot"]], per_task=2, seed=3)
    assert len(calls) == 2 and list(tmp_path.iterdir()) == []  # neither the dataset nor its staging folder


def test_a_truncated_meta_table_is_named(demos, tmp_path):
    import shutil

    from egolake.errors import InputError
    from tasks.policy.formats import open_dataset

    copy = shutil.copytree(demos, tmp_path / "demos")
    table = next((copy / "meta" / "episodes").rglob("*.parquet"))
    table.write_bytes(table.read_bytes()[:-100])  # what a writer killed before its footer leaves
    with pytest.raises(InputError, match=f"{table}: not a readable Parquet file.*record or export the dataset again"):
        open_dataset(copy)
