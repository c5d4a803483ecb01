"""COLMAP's intrinsics of an Ego4D-layout video: in egolake's pixel convention, near the truth, the same every run."""
from types import SimpleNamespace

import pyarrow.parquet as pq
import pytest

from tasks.camera import colmap
from tasks.synth import FailureRates, generate


def one_video(root):
    """The one video of a seed-3 Ego4D corpus of two actions at 192x144: (path, ground-truth row)."""
    generate("ego4d", root, clips=2, seed=3, rates=FailureRates(malformed_annotation=0.0, corrupt_video=0.0),
             actions_per_video=2, pinhole_size=(192, 144), trajectory_hz=50.0, progress=False)
    (truth,) = pq.read_table(root / "ground_truth" / "ego4d" / "videos.parquet").to_pylist()
    return root / "ego4d" / truth["video_uri"], truth


@pytest.fixture(scope="module")
def video(tmp_path_factory):
    return one_video(tmp_path_factory.mktemp("colmap"))


def test_principal_point_is_in_egolake_pixel_centres_and_focal_length_near_the_truth(video):
    path, truth = video
    intrinsics, info = colmap.estimate_from_frames(colmap.sample_frames(path))
    assert info["params"][1:3] == [96.0, 72.0]  # COLMAP's centred principal point: w / 2, h / 2
    assert (intrinsics.cx, intrinsics.cy) == (truth["cx"], truth["cy"]) == (95.5, 71.5)
    assert intrinsics.fx == pytest.approx(truth["fx"], rel=0.03)


def test_the_same_frames_give_the_same_estimate_and_the_cache_returns_it(video, monkeypatch, tmp_path):
    path, truth = video
    frames = colmap.sample_frames(path)
    first, second = colmap.estimate_from_frames(frames), colmap.estimate_from_frames(frames)
    assert first == second  # matching and its RANSAC on one thread with a seed (COLMAP's threads vary f otherwise)

    monkeypatch.setenv("EGOLAKE_CACHE", str(tmp_path / "cache"))
    source = SimpleNamespace(dataset="ego4d", video_id=truth["video_id"], fingerprint="f0", path=path)
    estimated = colmap.estimate_video_intrinsics(source)
    assert len(list((tmp_path / "cache" / "colmap").iterdir())) == 1
    monkeypatch.setattr(colmap, "estimate_from_frames", None)  # a second call must read the cache
    assert colmap.estimate_video_intrinsics(source) == estimated == first[0]


@pytest.fixture(scope="module")
def dead_end_video(tmp_path_factory):
    """The fixture's video with the small head sway of the Aria sets (0.5-2 cm): COLMAP's first initial pair on it
    is a dead end (2 of 24 frames registered, focal 178 px for 117.5), so `multiple_models` off dropped it."""
    from tasks.synth import plan
    from tasks.synth.layouts import ego4d

    with pytest.MonkeyPatch.context() as patch:
        patch.setattr(ego4d, "HEAD_SWAY_M", plan.HEAD_SWAY_M)
        return one_video(tmp_path_factory.mktemp("colmap-dead-end"))


def test_a_dead_end_first_model_is_followed_by_another_initial_pair(dead_end_video):
    path, truth = dead_end_video
    intrinsics, info = colmap.estimate_from_frames(colmap.sample_frames(path))
    assert info["models"] >= 2  # the first initial pair registered too few frames; COLMAP tried another
    assert info["registered"] == info["sampled"] == 24  # measured: 24 (the dead end: 2)
    assert intrinsics.fx == pytest.approx(truth["fx"], rel=0.02)  # measured: -0.19 %
