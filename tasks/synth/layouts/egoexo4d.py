"""Ego-Exo4D: `takes.json`, `captures.json`, `takes/<take_name>/frame_aligned_videos/<aria>_214-1.mp4`,
`annotations/atomic_descriptions_{train,val}.json` (the real keys and both value spellings of `ego_visible` and
`unsure`), Aria calibration in `takes/<take>/trajectory/online_calibration.jsonl` and per-frame
`annotations/ego_pose/<split>/camera_pose/<take_uid>.json`, MPS `closed_loop_trajectory.csv`."""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from tasks.synth.cameras import FisheyeCamera
from tasks.synth.layouts.common import (
    AnnotationRecord, RenderedVideo, uid, write_closed_loop_trajectory, write_online_calibration,
)
from tasks.synth.vocabulary import phrase

NAME = "egoexo4d"
CAMERA = "fisheye624"
ANNOTATION_KEY = "<annotation_uid>/<index in descriptions> of atomic_descriptions_<split>.json"
INSTITUTIONS = ("cmu", "georgiatech", "upenn", "iiith", "sfu", "unc", "fair", "minnesota", "indiana", "uniandes", "utokyo", "nus")
TASKS = ("Cooking Tomato & Eggs", "Making Salad", "Making Coffee latte", "Cooking Noodles", "Making Sesame-Ginger Asian Salad")


def fps(rng, options) -> float:
    return 30.0


def make_camera(rng, options, fovy_deg) -> FisheyeCamera:
    return FisheyeCamera(options.get("fisheye_size", 320))


def name_video(rng, index):
    inst = INSTITUTIONS[int(rng.integers(len(INSTITUTIONS)))]
    take_name = f"{inst}_cooking_{int(rng.integers(1, 40)):02d}_{index + 1}"
    # the ego camera is usually aria01, not always: adapters take the camera id starting with "aria"
    aria = "aria01" if rng.random() < 0.8 else f"aria0{int(rng.integers(2, 5))}"
    base = Path("takes") / take_name / "frame_aligned_videos"
    stem = f"{aria}_214-1"
    return uid(rng), base / f"{stem}.mp4", base / f"{stem}_depth", base / f"{stem}_masks", {
        "take_name": take_name, "aria": aria, "task_name": TASKS[int(rng.integers(len(TASKS)))],
        "split": "train" if rng.random() < 0.8 else "val", "capture_uid": uid(rng),
    }


def write_video_sidecars(root: Path, video: RenderedVideo, rng, options) -> None:
    take_dir = root / "takes" / video.extra["take_name"]
    write_closed_loop_trajectory(take_dir / "trajectory" / "closed_loop_trajectory.csv", video, options.get("trajectory_hz", 1000.0), rng)
    write_online_calibration(take_dir / "trajectory" / "online_calibration.jsonl", video)
    _write_camera_pose(root, video)


def _write_camera_pose(root: Path, video: RenderedVideo) -> None:
    """Per-frame ego camera pose: 3x3 intrinsics (focal length and centre of the MP4's fisheye) and 3x4
    world-to-camera extrinsics of the MP4 (upright) camera, keyed by frame index, as the ego_pose files do."""
    cam = video.camera
    cx, cy = cam.principal_point
    intr = [[cam.fx, 0.0, cx], [0.0, cam.fx, cy], [0.0, 0.0, 1.0]]
    extr = {}
    for k, (p, r) in enumerate(zip(video.truth.camera_pos, video.truth.camera_rot)):
        extr[str(k)] = np.concatenate([r.T, (-r.T @ p)[:, None]], axis=1).round(9).tolist()
    doc = {
        "metadata": {"take_uid": video.video_id, "take_name": video.extra["take_name"]},
        video.extra["aria"]: {"camera_intrinsics": intr, "distortion_coeffs": [float(v) for v in cam.params[3:]],
                              "camera_extrinsics": extr},
    }
    path = root / "annotations" / "ego_pose" / video.extra["split"] / "camera_pose" / f"{video.video_id}.json"
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(doc))


def _flag(value: bool, rng) -> bool | str:
    """The released files spell booleans both ways."""
    return value if rng.random() < 0.5 else ("1" if value else "0")


def _malform(desc: dict, rng) -> str:
    kind = int(rng.integers(3))
    if kind == 0:
        del desc["timestamp"]
        return "timestamp missing"
    if kind == 1:
        desc["text"] = ""
        return "text empty"
    desc["timestamp"] = None
    return "timestamp null"


def write_annotations(root: Path, videos: list[RenderedVideo], rng, rates) -> list[AnnotationRecord]:
    records: list[AnnotationRecord] = []
    by_split: dict[str, dict] = {"train": {}, "val": {}}
    takes, captures = [], []
    for video in videos:
        ann_uid = uid(rng)
        descriptions = []
        for i, action in enumerate(video.plan.actions):
            text = phrase(action.verb, action.narrated_obj, action.tail, "egoexo4d", action.hand)
            desc = {"text": text, "timestamp": round(action.t_narration, 6), "narration_subject": "C",
                    "ego_visible": _flag(True, rng), "unsure": _flag(False, rng),
                    "best_exo": {"cam_id": f"cam0{int(rng.integers(1, 5))}"}}
            malformed = _malform(desc, rng) if rng.random() < rates.malformed_annotation else None
            descriptions.append(desc)
            records.append(AnnotationRecord(video.video_id, f"{ann_uid}/{i}", action.index, text, action.t_narration, malformed))
        by_split[video.extra["split"]][video.video_id] = [
            {"annotation_uid": ann_uid, "annotator_id": f"annotator_{int(rng.integers(1, 99)):02d}", "rejected": False,
             "descriptions": descriptions}
        ]
        stem = video.video_path.name
        takes.append({
            "take_uid": video.video_id, "take_name": video.extra["take_name"], "root_dir": f"takes/{video.extra['take_name']}",
            "capture_uid": video.extra["capture_uid"], "duration_sec": round(video.num_frames / video.plan.fps, 6),
            "parent_task_name": "Cooking", "task_name": video.extra["task_name"], "is_dropped": False,
            "frame_aligned_videos": {video.extra["aria"]: {"rgb": {"relative_path": f"frame_aligned_videos/{stem}",
                                                                 "cam_id": video.extra["aria"], "is_collage": False}}},
        })
        captures.append({"capture_uid": video.extra["capture_uid"], "capture_name": video.extra["take_name"].rsplit("_", 1)[0],
                         "takes": [video.video_id]})
    (root / "annotations").mkdir(parents=True, exist_ok=True)
    for split, anns in by_split.items():
        (root / "annotations" / f"atomic_descriptions_{split}.json").write_text(json.dumps({"annotations": anns}, indent=1))
    (root / "takes.json").write_text(json.dumps(takes, indent=1))
    (root / "captures.json").write_text(json.dumps(captures, indent=1))
    return records
