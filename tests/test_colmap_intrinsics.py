"""COLMAP's intrinsics of an Ego4D-layout video: in egolake's pixel convention, near the truth, the same every run."""
from types import SimpleNamespace

import numpy as np
import pyarrow.parquet as pq
import pytest

from egolake.errors import InputError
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


def test_a_model_that_leaves_frames_out_is_followed_by_another_and_the_largest_is_kept(video):
    """COLMAP's first initial pair can be a dead end (a model of 2-4 of 24 frames on some renderings of a video with
    the Aria sets' small head sway; with `multiple_models` off the video was dropped). Which pair a rendering makes
    a dead end is not stable across machines, so the frames here are two views that cannot connect: 14 frames of
    the video, and 10 others mirrored (SIFT does not match mirrored features), a model of their own."""
    path, truth = video
    frames = colmap.sample_frames(path)
    scene, mirrored = frames[::2] + frames[1:4:2], [f[:, ::-1].copy() for f in frames[5::2]]
    assert (len(scene), len(mirrored)) == (14, 10)  # 10: COLMAP's min_model_size
    for order in (scene + mirrored, mirrored + scene):
        intrinsics, info = colmap.estimate_from_frames(order)
        assert info["models"] >= 2  # COLMAP started again from another initial pair
        assert len(scene) <= info["registered"] < len(order)  # the scene's model, not the mirrored one (measured: 15)
        assert intrinsics.fx == pytest.approx(truth["fx"], rel=0.02)  # measured: -0.1 %, -1.0 %


def test_a_video_corrupt_past_its_header_is_an_input_error_naming_it_and_nothing_is_cached(video, monkeypatch,
                                                                                          tmp_path):
    path, truth = video
    data = bytearray(path.read_bytes())
    start, span = int(len(data) * 0.4), int(len(data) * 0.15)
    data[start:start + span] = np.random.default_rng(0).bytes(span)  # as the synthetic corpus corrupts a video
    broken = tmp_path / "broken.mp4"
    broken.write_bytes(bytes(data))
    monkeypatch.setenv("EGOLAKE_CACHE", str(tmp_path / "cache"))
    source = SimpleNamespace(dataset="ego4d", video_id=truth["video_id"], fingerprint="f0", path=broken)
    with pytest.raises(InputError, match=rf"{broken}, record {truth['video_id']}: video decoding failed while "
                                         rf"sampling frames for COLMAP"):
        colmap.estimate_video_intrinsics(source)
    assert not (tmp_path / "cache").exists()  # a repaired file is estimated, not served a failure
