"""The trainer on tiny configurations over small LeRobot datasets: sample order, chunks against LeRobot's own
delta_timestamps, checkpoint round trip, exact resume, data-parallel equivalence, and the lake records."""
from __future__ import annotations

import numpy as np
import pytest
import torch

from policy_helpers import make_dataset
from tasks.policy import checkpoint as ckpt_io
from tasks.policy.config import preset
from tasks.policy.data import (MixtureDataset, Source, action_chunk, load_source, normalize, parse_source,
                               random_shift, to_model_images)
from tasks.policy.tokenizer import make_tokenizer
from tasks.policy.train import TrainConfig, learning_rate, train


@pytest.fixture(scope="module")
def datasets(tmp_path_factory):
    root = tmp_path_factory.mktemp("lerobot")
    robot = make_dataset(root / "robot", episodes=4, frames=12, cameras=2, state_dim=7, action_dim=7)
    ego = make_dataset(root / "ego", episodes=3, frames=9, cameras=1, state_dim=9, action_dim=9, seed=1)
    return robot, ego


def tiny_config(datasets, out, **overrides) -> TrainConfig:
    robot, ego = datasets
    settings = dict(data=[str(robot), f"{ego}:0.5"], out=str(out), preset="tiny", steps=6, batch=4, lr=1e-3,
                    workers=0, chunk=6, save_every=3)
    return TrainConfig(**{**settings, **overrides})


def test_parse_source_weights(tmp_path):
    assert parse_source("/data/bridge:2.5") == Source("/data/bridge", 2.5)
    assert parse_source("/data/bridge") == Source("/data/bridge", 1.0)
    odd = tmp_path / "name:with:colons"
    odd.mkdir()
    assert parse_source(str(odd)) == Source(str(odd), 1.0)  # an existing folder wins over a weight suffix


def test_chunks_and_frames_match_lerobot(datasets):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    robot, _ = datasets
    cfg = preset("tiny", chunk=6)
    source = load_source(Source(str(robot)), cfg, make_tokenizer("bytes", cfg.max_tokens))
    reference = LeRobotDataset("test/robot", root=robot, video_backend="pyav",
                               delta_timestamps={"action": [k / 10 for k in range(cfg.chunk)]})
    assert len(source) == reference.num_frames == 48
    for i in (0, 7, 11, 12, 47):  # episode starts, a chunk that runs past its episode's end, the last frame
        item = reference[i]
        actions, is_pad = action_chunk(source.action, i, int(source.episode_end[i]), cfg.chunk)
        np.testing.assert_allclose(actions, normalize(item["action"].numpy(), source.stats["action"]), atol=1e-6)
        assert is_pad.tolist() == item["action_is_pad"].tolist()
        level = float(source.images[i, 0].mean())
        assert abs(level - 255 * float(item["observation.images.cam0"].mean())) < 2.0
    assert source.images[:, 1].any() and source.task_mask.sum(axis=1).min() > 5


def test_mixture_sampling_is_seeded_and_weighted(datasets):
    robot, ego = datasets
    cfg = preset("tiny", chunk=6)
    tokenizer = make_tokenizer("bytes", cfg.max_tokens)
    sources = [load_source(Source(str(robot), 2.0), cfg, tokenizer), load_source(Source(str(ego), 1.0), cfg, tokenizer)]
    data = MixtureDataset(sources, cfg, seed=5)
    picks = np.array([data[n]["source"] for n in range(1500)])
    assert abs((picks == 0).mean() - 2 / 3) < 0.04
    first, again = data[17], MixtureDataset(sources, cfg, seed=5)[17]
    assert all(np.array_equal(first[k], again[k]) for k in first)
    ego_item = data[int(np.flatnonzero(picks == 1)[0])]
    assert ego_item["image_mask"].tolist() == [True, False]  # one camera: the second slot is masked
    assert ego_item["action_dim_mask"].sum() == 9 and not ego_item["action"][:, 9:].any()
    assert not ego_item["state"][9:].any()


def test_random_shift_translates_each_camera_within_bound():
    images = np.random.default_rng(0).integers(0, 256, size=(2, 16, 16, 3), dtype=np.uint8)
    shifted = random_shift(images, 3, np.random.default_rng(4))
    assert shifted.shape == images.shape and shifted.dtype == np.uint8
    offsets = []
    for c in range(2):  # find the offset that reproduces the interior: it exists and is within +-3 px
        found = [(dy, dx) for dy in range(-3, 4) for dx in range(-3, 4)
                 if np.array_equal(shifted[c, 3:13, 3:13], images[c, 3 + dy : 13 + dy, 3 + dx : 13 + dx])]
        assert len(found) == 1
        offsets.append(found[0])
    assert offsets != [(0, 0), (0, 0)]
    assert np.array_equal(shifted, random_shift(images, 3, np.random.default_rng(4)))  # seeded


def test_shift_changes_only_the_images(datasets):
    robot, _ = datasets
    cfg = preset("tiny", chunk=6)
    sources = [load_source(Source(str(robot)), cfg, make_tokenizer("bytes", cfg.max_tokens))]
    sources[0].images[:] = np.random.default_rng(1).integers(0, 256, size=sources[0].images.shape)  # not flat
    plain, shifted = MixtureDataset(sources, cfg, seed=5)[3], MixtureDataset(sources, cfg, seed=5, shift=2)[3]
    assert all(np.array_equal(plain[k], shifted[k]) for k in plain if k != "images")
    rng, _, frame = MixtureDataset(sources, cfg, seed=5).draw(3)
    rng.standard_normal((cfg.chunk, cfg.action_dim)), rng.beta(1.5, 1.0)  # the noise and time come first
    expected = to_model_images(random_shift(sources[0].images[frame], 2, rng))
    assert np.array_equal(shifted["images"], expected) and not np.array_equal(plain["images"], expected)


def test_prefix_run_once_per_frame_trains_as_the_prefix_run_per_batch(datasets, tmp_path, monkeypatch):
    once = train(tiny_config(datasets, tmp_path / "once", save_every=0))
    per_batch = train(tiny_config(datasets, tmp_path / "per_batch", save_every=0, prefix_once=False))
    assert once.prefix_s is not None and per_batch.prefix_s is None
    np.testing.assert_allclose(once.losses, per_batch.losses, rtol=1e-5)
    assert once.losses[-1] < once.losses[0] - 0.05  # it trains: the comparison is not between two flat curves
    # not once per frame where the prefix differs per sample: shifted images, or a vision tower that trains
    assert train(tiny_config(datasets, tmp_path / "shift", steps=1, save_every=0, shift=2)).prefix_s is None
    assert train(tiny_config(datasets, tmp_path / "vision", steps=1, save_every=0, train_vision=True)).prefix_s is None
    # nor where the tables would not fit the memory budget
    monkeypatch.setattr("tasks.policy.train.PREFIX_TABLE_BUDGET", 1000)
    assert train(tiny_config(datasets, tmp_path / "budget", steps=1, save_every=0)).prefix_s is None


def test_checkpoint_round_trip(datasets, tmp_path):
    result = train(tiny_config(datasets, tmp_path / "run", steps=3, save_every=0))
    saved = result.checkpoints[-1]
    assert saved.path.name == "step-000003" and saved.trainer_state["step"] == 3
    model, loaded = ckpt_io.load_model(saved.path)
    assert loaded.id == saved.id and loaded.config == saved.config
    original, _ = ckpt_io.load_model(saved.path)
    assert all(torch.equal(a, b) for a, b in zip(model.state_dict().values(), original.state_dict().values()))
    assert set(loaded.norm_stats) == {"robot", "ego"}
    assert [s["weight"] for s in loaded.manifest["sources"]] == [1.0, 0.5]


def test_learning_rate_schedules():
    constant = TrainConfig(data=[], out="", steps=100, lr=1e-3, warmup_steps=10)
    assert [learning_rate(constant, s) for s in (0, 4, 9, 50, 99)] == pytest.approx([1e-4, 5e-4, 1e-3, 1e-3, 1e-3])
    cosine = TrainConfig(data=[], out="", steps=110, lr=1e-3, lr_schedule="cosine", warmup_steps=10)
    assert [learning_rate(cosine, s) for s in (0, 9, 10, 60, 110)] == pytest.approx([1e-4, 1e-3, 1e-3, 5e-4, 0.0])
    with pytest.raises(Exception, match="unknown --lr-schedule"):
        learning_rate(TrainConfig(data=[], out="", lr_schedule="linear"), 0)


def test_resume_reproduces_the_uninterrupted_run(datasets, tmp_path):
    straight = train(tiny_config(datasets, tmp_path / "straight"))

    class Killed(Exception):
        pass

    def kill_after_step_4(record):
        if record["step"] == 4:
            raise Killed

    with pytest.raises(Killed):
        train(tiny_config(datasets, tmp_path / "resumed"), on_step=kill_after_step_4)
    assert ckpt_io.latest(tmp_path / "resumed").name == "step-000003"
    resumed = train(tiny_config(datasets, tmp_path / "resumed", resume=True))
    assert resumed.start_step == 3
    assert resumed.losses == straight.losses[3:]  # exactly, on the CPU
    with pytest.raises(Exception, match="other settings"):
        train(tiny_config(datasets, tmp_path / "resumed", resume=True, lr=2e-3))


def test_two_gloo_processes_equal_one_process(datasets, tmp_path):
    """torchrun with 2 CPU ranks (each half of the batch) against one process with the whole batch."""
    from egolake.lake import Lake
    from tasks.policy.stage import run_training

    lake = Lake(tmp_path / "lake")
    one = run_training(lake, "pretrain", tiny_config(datasets, tmp_path / "one", save_every=0))
    two = run_training(lake, "pretrain", tiny_config(datasets, tmp_path / "two", save_every=0), nproc=2)
    losses = {name: [r["loss"] for r in ckpt_io.read(r["checkpoint"]).trainer_state["history"]]
              for name, r in (("one", one), ("two", two))}
    np.testing.assert_allclose(losses["two"], losses["one"], rtol=1e-5)
    assert ckpt_io.read(two["checkpoint"]).trainer_state["world_size"] == 2
    runs = {r["run_id"]: r for r in lake.runs().to_pylist()}
    assert runs[two["run_id"]]["status"] == "succeeded"
    rows = lake.read_table("train_runs").to_pylist()
    assert sorted(r["world_size"] for r in rows) == [1, 2]


def test_training_is_recorded_in_the_lake(datasets, tmp_path):
    from egolake import catalog
    from egolake.lake import Lake
    from tasks.policy.stage import run_training

    lake = Lake(tmp_path / "lake")
    first = run_training(lake, "pretrain", tiny_config(datasets, tmp_path / "pre"))
    post = run_training(lake, "posttrain", tiny_config(datasets, tmp_path / "post", init=first["checkpoint"],
                                                       data=[str(datasets[0])], steps=3))
    with catalog.connect(lake) as con:
        checkpoints = con.execute("SELECT flow, step, checkpoint_id, init_checkpoint, data_fingerprint FROM checkpoints "
                                  "ORDER BY flow DESC, step").fetchall()
        metrics = con.execute("SELECT run_id, count(*), max(step) FROM train_metrics GROUP BY 1 ORDER BY 3 DESC").fetchall()
    assert [(c[0], c[1]) for c in checkpoints] == [("pretrain", 3), ("pretrain", 6), ("posttrain", 3)]
    assert checkpoints[1][2] == first["checkpoint_id"] and checkpoints[2][3] == first["checkpoint_id"]
    assert checkpoints[2][4] != checkpoints[0][4]  # post-training data has its own fingerprint
    assert [(m[1], m[2]) for m in metrics] == [(6, 6), (3, 3)]  # each checkpoint's commit superseded the last
    assert (tmp_path / "pre" / "loss.png").stat().st_size > 10_000


def test_a_run_reports_its_own_last_checkpoint_in_a_reused_folder(datasets, tmp_path):
    from egolake.lake import Lake
    from tasks.policy.stage import run_training

    lake = Lake(tmp_path / "lake")
    longer = run_training(lake, "pretrain", tiny_config(datasets, tmp_path / "run"))
    shorter = run_training(lake, "pretrain", tiny_config(datasets, tmp_path / "run", steps=3, save_every=0, seed=1))
    assert (longer["steps"], shorter["steps"]) == (6, 3)
    assert shorter["checkpoint"].endswith("step-000003") and shorter["checkpoint_id"] != longer["checkpoint_id"]
