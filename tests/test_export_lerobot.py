"""`egolake export`: the round trip through lerobot's own reader, a DataLoader, the no-op rerun, the rebuild."""
from __future__ import annotations

import json

import numpy as np
import pytest

from egolake.cli import main
from export_helpers import VIDEO_FPS, background_level, clip_row, commit, episode_row, small_lake, write_video

REPO_ID = "egolake/egolake"


@pytest.fixture(scope="module")
def exported(tmp_path_factory):
    root = tmp_path_factory.mktemp("export")
    lake, clips, episodes = small_lake(root)
    assert main(["export", "--lake", lake.url, "--out", str(root / "out")]) == 0
    return lake, episodes, root / "out" / "egolake"


def _load(path):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    return LeRobotDataset(REPO_ID, root=path, video_backend="pyav")


def _files(path):
    return {p: p.stat().st_mtime_ns for p in sorted(path.rglob("*"))}


def test_round_trip_matches_the_lake(exported):
    _, episodes, path = exported
    kept = [e for e in episodes if e["kept"]]
    info = json.loads((path / "meta" / "info.json").read_text())
    assert info["codebase_version"] == "v3.0" and info["fps"] == 15 and info["total_episodes"] == len(kept)
    assert info["features"]["observation.images.cam_high"]["shape"] == [224, 224, 3]
    assert info["features"]["action"]["names"][:3] == ["dx", "dy", "dz"]
    stats = json.loads((path / "meta" / "stats.json").read_text())
    for key in ("observation.state", "action", "observation.images.cam_high"):
        assert {"mean", "std", "min", "max", "q01", "q99", "count"} <= set(stats[key])
    all_states = np.concatenate([np.asarray(e["state"]) for e in kept])
    np.testing.assert_allclose(stats["observation.state"]["mean"], all_states.mean(axis=0), atol=1e-6)

    dataset = _load(path)
    assert dataset.num_episodes == len(kept) and dataset.fps == 15
    # episodes are written in (video, start time) order: the helper's kept episodes are already in that order
    start = 0
    for index, episode in enumerate(kept):
        n = episode["num_frames"]
        frames = [dataset[start + t] for t in range(n)]
        assert all(int(f["episode_index"]) == index for f in frames)
        assert all(f["task"] == episode["instruction"] for f in frames)
        np.testing.assert_array_equal(np.stack([f["observation.state"].numpy() for f in frames]),
                                      np.asarray(episode["state"], dtype=np.float32))
        np.testing.assert_array_equal(np.stack([f["action"].numpy() for f in frames]),
                                      np.asarray(episode["action"], dtype=np.float32))
        # the frame shown is the video frame at the trajectory's timestamp: its background grey encodes the index
        for t in (0, n - 1):
            image = frames[t]["observation.images.cam_high"].numpy()  # (3, 224, 224) in [0, 1]
            expected = background_level(round(episode["timestamps"][t] * VIDEO_FPS))
            assert abs(image[:, -20:, -20:].mean() * 255 - expected) < 2.5
        start += n
    assert start == dataset.num_frames


def test_iterates_in_a_dataloader(exported):
    import torch

    dataset = _load(exported[2])
    loader = torch.utils.data.DataLoader(dataset, batch_size=4, shuffle=True, num_workers=0)
    seen = 0
    for batch in loader:
        assert batch["observation.images.cam_high"].shape[1:] == (3, 224, 224)
        assert batch["observation.state"].dtype == torch.float32 and batch["action"].shape[1:] == (9,)
        seen += len(batch["index"])
    assert seen == dataset.num_frames


def test_rerun_of_an_unchanged_lake_is_a_no_op(exported, capsys):
    lake, _, path = exported
    before = _files(path)
    assert main(["export", "--lake", lake.url, "--out", str(path.parent)]) == 0
    assert "up to date" in capsys.readouterr().out
    assert _files(path) == before


def test_a_changed_lake_is_rebuilt_and_swapped_in(tmp_path):
    lake, clips, episodes = small_lake(tmp_path)
    out = tmp_path / "out"
    assert main(["export", "--lake", lake.url, "--out", str(out), "--name", "ego"]) == 0
    video = write_video(tmp_path / "videos" / "v3.mp4", frames=20)
    extra = clip_row(video, "e", 0.0, 0.5, instruction="turn the pot")
    commit(lake, clips + [extra], episodes + [episode_row(extra, 7)], run_id="t2")
    assert main(["export", "--lake", lake.url, "--out", str(out), "--name", "ego"]) == 0
    assert sorted(p.name for p in out.iterdir()) == ["ego"]  # no temporary or old folder left beside it
    dataset = _load(out / "ego")
    assert dataset.num_episodes == 4 and dataset.num_frames == 8 + 10 + 6 + 7
    assert "turn the pot" in set(dataset.meta.tasks.index)


def test_refuses_to_replace_a_folder_it_did_not_write(tmp_path, capsys):
    lake, _, _ = small_lake(tmp_path)
    (tmp_path / "out" / "egolake").mkdir(parents=True)
    (tmp_path / "out" / "egolake" / "notes.txt").write_text("mine")
    assert main(["export", "--lake", lake.url, "--out", str(tmp_path / "out")]) == 2
    assert "not an egolake export" in capsys.readouterr().err
    assert (tmp_path / "out" / "egolake" / "notes.txt").read_text() == "mine"


def test_a_non_integer_trajectory_rate_names_the_episode(tmp_path, capsys):
    from egolake.lake import Lake

    lake = Lake(tmp_path / "lake")
    clip = clip_row(write_video(tmp_path / "v.mp4", frames=20), "a", 0.0, 0.5)
    episode = {**episode_row(clip, 5), "fps": 12.5}
    commit(lake, [clip], [episode])
    assert main(["export", "--lake", lake.url, "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err
    assert episode["episode_id"] in err and "'fps'" in err and "12.500" in err
