"""Adapters read the real layouts: candidate clip ids join the ground truth, variants of the real files are
accepted, bad records become rejects naming file/record/field, Aria calibration and SLAM poses are right."""
import json
import shutil

import numpy as np
import pandas as pd
import pytest

from conftest import ground_truth
from tasks.adapters import DATASETS, list_candidates
from tasks.ingest.poses import camera_poses


@pytest.mark.parametrize("dataset", DATASETS)
def test_candidates_join_the_ground_truth(small_corpus, dataset):
    found = list_candidates(dataset, small_corpus / dataset)
    actions = ground_truth(small_corpus, dataset, "actions")
    assert [r for r in found.rejects if r.reason != "second_narration_pass"] == []
    expected = set(actions.clip_id)
    if dataset == "ego4d":  # two narration passes describe each action; the adapter keeps the first pass only
        assert len(found.clips) == len(expected) // 2
    else:
        assert len(found.clips) == len(expected)
    assert {c["clip_id"] for c in found.clips} <= expected
    by_id = actions.set_index("clip_id")
    for clip in found.clips:
        truth = by_id.loc[clip["clip_id"]]
        assert clip["object"] == truth.narrated_object
        assert clip["t_start"] <= truth.t_start + 1e-6 and clip["t_end"] >= truth.t_end - 1e-6, "window covers the action"
        assert clip["verb"] and clip["instruction"].startswith(clip["verb"])


@pytest.mark.parametrize("dataset", ["egoexo4d", "hdepic", "nymeria"])
def test_aria_calibration_is_rotated_to_the_mp4(small_corpus, dataset):
    found = list_candidates(dataset, small_corpus / dataset)
    videos = ground_truth(small_corpus, dataset, "videos").set_index("video_id")
    for video in found.videos.values():
        assert video.camera.model == "fisheye624"
        assert np.allclose(video.camera.params, videos.loc[video.video_id].params, atol=1e-9)


@pytest.mark.parametrize("dataset", ["egoexo4d", "hdepic", "nymeria"])
def test_slam_poses_match_the_ground_truth_camera(small_corpus, dataset):
    found = list_candidates(dataset, small_corpus / dataset)
    frames = ground_truth(small_corpus, dataset, "frames")
    for video in found.videos.values():
        truth = frames[frames.video_id == video.video_id].sort_values("frame_index")
        idx = truth.frame_index.to_numpy()[::7]
        poses = camera_poses(video, idx)
        gt_pos = np.stack(truth.camera_position.to_numpy()[::7])
        assert np.abs(poses[:, :3, 3] - gt_pos).max() < 2e-3
        x, y, z, w = np.stack(truth.camera_quaternion.to_numpy()[::7]).T
        gt_z_axis = np.stack([2 * (x * z + y * w), 2 * (y * z - x * w), 1 - 2 * (x * x + y * y)], axis=1)
        assert np.degrees(np.arccos(np.clip((poses[:, :3, 2] * gt_z_axis).sum(1), -1, 1))).max() < 0.5


def test_nymeria_reads_per_sequence_fps(small_corpus):
    found = list_candidates("nymeria", small_corpus / "nymeria")
    assert {v.fps for v in found.videos.values()} == {15.0}
    assert all(c["fps"] == 15.0 for c in found.clips)


def test_ego4d_accepts_narrations_json_and_rejects_bad_rows(small_corpus, tmp_path):
    root = tmp_path / "ego4d"
    shutil.copytree(small_corpus / "ego4d", root)
    path = root / "v2" / "annotations" / "narration.json"
    doc = json.loads(path.read_text())
    video_uid = next(iter(doc))
    entries = doc[video_uid]["narration_pass_1"]["narrations"]
    entries[0]["timestamp_sec"] = "n/a"
    entries[1]["narration_text"] = "#O man walks to the door"
    path.unlink()
    (path.parent / "narrations.json").write_text(json.dumps(doc))
    found = list_candidates("ego4d", root)
    reasons = {(r.reason, r.field) for r in found.rejects}
    assert ("malformed_annotation", "timestamp_sec") in reasons and ("not_camera_wearer", "narration_text") in reasons
    bad = next(r for r in found.rejects if r.reason == "malformed_annotation")
    assert bad.file.endswith("narrations.json") and bad.record == f"{video_uid}.narration_pass_1.narrations[0]"
    assert "expected a number, got 'n/a'" in bad.message


def test_ego4d_second_pass_is_one_reject_per_video(small_corpus):
    doc = json.loads((small_corpus / "ego4d" / "v2" / "annotations" / "narration.json").read_text())
    found = list_candidates("ego4d", small_corpus / "ego4d")
    second = [r for r in found.rejects if r.reason == "second_narration_pass"]
    assert sorted(r.video_id for r in second) == sorted(found.videos)
    for r in second:
        n = len(doc[r.video_id]["narration_pass_2"]["narrations"])
        assert (r.record, r.field) == (f"{r.video_id}.narration_pass_2", "narrations")
        assert r.message.startswith(f"{n} narrations of another annotator") and "narration_pass_1 (used)" in r.message
    # no clip comes from the second pass
    assert not [c for c in found.clips if "narration_pass_2" in str(c)]


def test_egoexo4d_flag_variants_and_other_aria_camera(small_corpus, tmp_path):
    root = tmp_path / "egoexo4d"
    shutil.copytree(small_corpus / "egoexo4d", root)
    takes_path = root / "takes.json"
    takes = json.loads(takes_path.read_text())
    take = takes[0]
    (cam, streams), = take["frame_aligned_videos"].items()
    take["frame_aligned_videos"] = {"aria04": streams, "cam01": {"0": {"relative_path": "x.mp4"}}}
    takes_path.write_text(json.dumps(takes))
    for split in ("train", "val"):
        path = root / "annotations" / f"atomic_descriptions_{split}.json"
        doc = json.loads(path.read_text())
        for anns in doc["annotations"].values():
            descs = anns[0]["descriptions"]
            descs[0]["unsure"] = "1"
            descs[-1]["ego_visible"] = 0
        path.write_text(json.dumps(doc))
    found = list_candidates("egoexo4d", root)
    assert found.videos[take["take_uid"]].extras["aria_camera"] == "aria04"
    reasons = sorted(r.reason for r in found.rejects)
    assert reasons.count("unsure") == len(takes) and reasons.count("not_ego_visible") == len(takes)


def test_hdepic_structured_labels_and_bad_rows(small_corpus, tmp_path):
    root = tmp_path / "hdepic"
    shutil.copytree(small_corpus / "hdepic", root)
    path = root / "narrations-and-action-segments" / "HD_EPIC_Narrations.pkl"
    frame = pd.read_pickle(path)
    assert len(frame.columns) == 16
    frame.loc[0, "start_timestamp"] = float("nan")
    frame.at[1, "main_actions"] = [("take", "widget")]
    frame.to_pickle(path)
    found = list_candidates("hdepic", root)
    (reject,) = found.rejects
    assert (reject.reason, reject.record, reject.field) == ("malformed_annotation", frame.unique_narration_id[0],
                                                            "start_timestamp")
    assert any(c["verb"] == "take" and c["object"] == "widget" for c in found.clips)


def test_missing_root_is_a_clear_error(tmp_path):
    from egolake.errors import InputError

    with pytest.raises(InputError, match="is --source the HD-EPIC root"):
        list_candidates("hdepic", tmp_path)
    with pytest.raises(InputError, match="ego4d.json: file not found: is --source pointing at the dataset root"):
        list_candidates("ego4d", tmp_path)
