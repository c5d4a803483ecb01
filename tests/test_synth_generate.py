"""Determinism, injected failures, vocabulary size and the CLI of the synthetic corpus generator."""
import json

import av
import numpy as np
import pyarrow.parquet as pq
import pytest

from egolake.cli import main
from tasks.synth import FailureRates, generate
from tasks.synth.plan import plan_video

TINY = dict(actions_per_video=1, pinhole_size=(96, 64), fisheye_size=96, trajectory_hz=50.0, progress=False)


def _files(root):
    return {p.relative_to(root): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}


def test_same_seed_same_bytes_and_frames(tmp_path):
    a = generate("ego4d", tmp_path / "a", clips=1, seed=3, **TINY)
    b = generate("ego4d", tmp_path / "b", clips=1, seed=3, **TINY)
    fa, fb = _files(a.root), _files(b.root)
    assert fa.keys() == fb.keys()
    annotations = [k for k in fa if k.suffix == ".json"]
    assert annotations and all(fa[k] == fb[k] for k in annotations)
    pngs = [k for k in fa if k.suffix == ".png"]
    assert pngs and all(fa[k] == fb[k] for k in pngs)  # depth and masks
    # RGB is the same rendering but not always the same bytes: llvmpipe's shaders differ by a few levels at a few
    # pixels from process to process, and H.264 spreads them (37 dB seen between two such encodes; a frame and
    # its neighbour in the video: 16-32 dB)
    (video,) = [k for k in fa if k.suffix == ".mp4"]
    with av.open(str(a.root / video)) as ca, av.open(str(b.root / video)) as cb:
        for x, y in zip(ca.decode(video=0), cb.decode(video=0), strict=True):
            error = np.mean((x.to_ndarray(format="rgb24").astype(float) - y.to_ndarray(format="rgb24")) ** 2)
            assert 10 * np.log10(255.0 ** 2 / max(error, 1e-12)) > 35.0
    for table in a.ground_truth:
        assert pq.read_table(a.ground_truth[table]).equals(pq.read_table(b.ground_truth[table]))
    c = generate("ego4d", tmp_path / "c", clips=1, seed=4, **TINY)
    assert _files(c.root).keys() != fa.keys()  # another seed names other videos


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
