"""Determinism, injected failures, vocabulary size and the CLI of the synthetic corpus generator."""
import json

import av
import numpy as np
import pyarrow.parquet as pq
import pytest

from egolake.cli import main
from tasks.synth import DATASETS, FailureRates, generate, generate_all
from tasks.synth.plan import plan_video

TINY = dict(actions_per_video=1, pinhole_size=(96, 64), fisheye_size=96, trajectory_hz=50.0, progress=False)


def _files(root):
    return {p.relative_to(root): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}


def assert_same_output(a, b):
    """Two SynthSummary's writes: the same files; annotations, sidecars, depth, masks and ground truth byte for
    byte, the videos to within llvmpipe's noise."""
    fa, fb = _files(a.root), _files(b.root)
    assert fa.keys() == fb.keys()
    assert any(k.suffix == ".png" for k in fa)  # depth and masks
    assert all(fa[k] == fb[k] for k in fa if k.suffix != ".mp4")
    # RGB is the same rendering but not always the same bytes: llvmpipe's shaders differ by a few levels at a few
    # pixels from process to process, and H.264 spreads them (37 dB seen between two such encodes; a frame and
    # its neighbour in the video: 16-32 dB)
    videos = [k for k in fa if k.suffix == ".mp4"]
    assert videos
    for video in videos:
        with av.open(str(a.root / video)) as ca, av.open(str(b.root / video)) as cb:
            for x, y in zip(ca.decode(video=0), cb.decode(video=0), strict=True):
                error = np.mean((x.to_ndarray(format="rgb24").astype(float) - y.to_ndarray(format="rgb24")) ** 2)
                assert 10 * np.log10(255.0 ** 2 / max(error, 1e-12)) > 35.0
    assert a.ground_truth.keys() == b.ground_truth.keys()
    for table in a.ground_truth:
        assert pq.read_table(a.ground_truth[table]).equals(pq.read_table(b.ground_truth[table]))


def test_same_seed_same_bytes_and_frames(tmp_path):
    a = generate("ego4d", tmp_path / "a", clips=1, seed=3, **TINY)
    b = generate("ego4d", tmp_path / "b", clips=1, seed=3, **TINY)
    assert_same_output(a, b)
    c = generate("ego4d", tmp_path / "c", clips=1, seed=4, **TINY)
    assert _files(c.root).keys() != _files(a.root).keys()  # another seed names other videos


def test_all_datasets_side_by_side_write_the_same_corpus(tmp_path):
    options = dict(clips=1, seed=3, rates=FailureRates(corrupt_video=0.0), **TINY)  # every video decodes
    serial = generate_all(tmp_path / "serial", workers=1, **options)
    parallel = generate_all(tmp_path / "parallel", workers=2, **options)
    assert list(serial) == list(parallel) == list(DATASETS)
    for dataset in DATASETS:
        assert parallel[dataset].root == tmp_path / "parallel" / dataset
        assert_same_output(serial[dataset], parallel[dataset])


def test_injected_failures_are_real_and_labelled(tmp_path):
    rates = FailureRates(static_object_narration=1.0, abrupt_camera_motion=1.0, textureless_view=1.0,
                         malformed_annotation=1.0, corrupt_video=1.0)
    s = generate("nymeria", tmp_path, clips=2, seed=5, rates=rates, nymeria_15fps_fraction=1.0, **TINY)
    failures = pq.read_table(s.ground_truth["failures"]).to_pandas()
    actions = pq.read_table(s.ground_truth["actions"]).to_pandas()
    videos = pq.read_table(s.ground_truth["videos"]).to_pandas()
    assert set(failures.kind) == {"static_object_narration", "abrupt_camera_motion", "textureless_view",
                                  "malformed_annotation", "corrupt_video"}
    assert (actions.narrated_object != actions.object).all()  # narration names a static object
    for a in actions.itertuples():
        assert {"static_object_narration", "corrupt_video", "malformed_annotation"} <= set(a.failures)
        assert a.clip_id in set(failures.clip_id)
    import pandas as pd

    for v in videos.itertuples():
        atomic = pd.read_csv(s.root / v.video_id / "narration" / "atomic_action.csv", keep_default_na=False)
        assert ((atomic["end_time"] == "") | (atomic["Describe my atomic actions"] == "")).all()
        with pytest.raises(av.error.FFmpegError):  # truncated or garbled: decoding fails somewhere
            with av.open(str(s.root / v.video_uri)) as c:
                for _ in c.decode(video=0):
                    pass
    # abrupt camera motion: the head turns by more than 20 degrees within a fifth of a second during the action
    frames = pq.read_table(s.ground_truth["frames"]).to_pandas()
    for a in actions.itertuples():
        q = np.stack(frames[(frames.video_id == a.video_id) & frames.frame_index.between(a.start_frame, a.end_frame)].camera_quaternion)
        step = 3  # 0.2 s at 15 fps
        angles = 2 * np.degrees(np.arccos(np.clip(np.abs(np.sum(q[step:] * q[:-step], axis=1)), 0, 1)))
        assert angles.max() > 20


def test_vocabulary_of_a_few_hundred_actions():
    rates = FailureRates(0, 0, 0, 0, 0)
    verbs, objects = set(), set()
    for i in range(100):
        plan = plan_video(np.random.default_rng([11, i]), i, actions=3, fps=30, fovy_range=(55, 75), rates=rates)
        verbs |= {a.verb.lemma for a in plan.actions}
        objects |= {a.obj for a in plan.actions}
    assert len(verbs) >= 20 and len(objects) >= 30


def test_cli_writes_a_corpus(tmp_path, capsys):
    code = main(["synth", "--dataset", "hdepic", "--out", str(tmp_path), "--clips", "1", "--fisheye-size", "64",
                 "--trajectory-hz", "20", "--rate-corrupt-video", "0"])
    assert code == 0
    assert "hdepic: 1 videos, 1 actions" in capsys.readouterr().out
    assert (tmp_path / "hdepic" / "narrations-and-action-segments" / "HD_EPIC_Narrations.pkl").exists()
    assert main(["synth", "--dataset", "hdepic", "--out", str(tmp_path), "--rate-textureless-view", "2"]) == 2
