"""Nymeria: sequence folders `<date>_s<n>_<first>_<last>_act<k>_<id>/` with `metadata.json`
(`sensor.rgb_camera_fps`: 30, or 15 for some sequences), `narration/{atomic_action,motion_narration,
activity_summarization}.csv` (times in seconds on the head device clock), the head RGB as a vrs_to_mp4 export
`recording_head/data/data.mp4` + `data_mp4_to_vrs_time_ns.csv`, and `recording_head/mps/slam/` MPS outputs."""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pandas as pd

from tasks.synth.cameras import FisheyeCamera
from tasks.synth.layouts.common import (
    AnnotationRecord, RenderedVideo, write_closed_loop_trajectory, write_online_calibration, write_time_csv,
)
from tasks.synth.vocabulary import phrase

NAME = "nymeria"
CAMERA = "fisheye624"
ANNOTATION_KEY = "0-based data row of narration/atomic_action.csv"
TEXT_COLUMN = "Describe my atomic actions"
FIRST = ("james", "maria", "wei", "amara", "lucas", "sofia", "omar", "yuki")
LAST = ("johnson", "garcia", "chen", "okafor", "silva", "rossi", "haddad", "tanaka")


def fps(rng, options) -> float:
    return 15.0 if rng.random() < options.get("nymeria_15fps_fraction", 0.3) else 30.0


def make_camera(rng, options, fovy_deg) -> FisheyeCamera:
    return FisheyeCamera(options.get("fisheye_size", 320))


def name_video(rng, index):
    letters = "abcdefghijklmnopqrstuvwxyz0123456789"
    tag = "".join(letters[int(i)] for i in rng.integers(0, len(letters), 6))
    name = (f"202306{int(rng.integers(1, 29)):02d}_s{int(rng.integers(0, 4))}_{FIRST[int(rng.integers(len(FIRST)))]}_"
            f"{LAST[int(rng.integers(len(LAST)))]}_act{index}_{tag}")
    base = Path(name) / "recording_head" / "data"
    return name, base / "data.mp4", base / "data_depth", base / "data_masks", {}


def write_video_sidecars(root: Path, video: RenderedVideo, rng, options) -> None:
    seq = root / video.video_id
    write_time_csv(seq / "recording_head" / "data" / "data_mp4_to_vrs_time_ns.csv", video)
    slam = seq / "recording_head" / "mps" / "slam"
    write_closed_loop_trajectory(slam / "closed_loop_trajectory.csv", video, options.get("trajectory_hz", 1000.0), rng)
    write_online_calibration(slam / "online_calibration.jsonl", video)
    (seq / "metadata.json").write_text(json.dumps({
        "sequence_name": video.video_id, "script": "kitchen_rearrangement", "location": "kitchen",
        "sensor": {"rgb_camera_fps": video.plan.fps, "rgb_camera_resolution": [video.camera.width, video.camera.height]},
        "head_device_start_time_ns": int(video.device_offset_ns),
    }, indent=1))


def write_annotations(root: Path, videos: list[RenderedVideo], rng, rates) -> list[AnnotationRecord]:
    records: list[AnnotationRecord] = []
    for video in videos:
        offset = video.device_offset_ns / 1e9
        rows = []
        for action in video.plan.actions:
            text = phrase(action.verb, action.narrated_obj, action.tail, "nymeria", action.hand)
            row = {"start_time": f"{offset + action.t_start - 0.2:.6f}", "end_time": f"{offset + action.t_end + 0.2:.6f}", TEXT_COLUMN: text}
            malformed = None
            if rng.random() < rates.malformed_annotation:
                field = ("end_time", TEXT_COLUMN)[int(rng.integers(2))]
                row[field] = ""
                malformed = f"{field} empty"
            records.append(AnnotationRecord(video.video_id, str(len(rows)), action.index, text, action.t_narration, malformed))
            rows.append(row)
        folder = root / video.video_id / "narration"
        folder.mkdir(parents=True, exist_ok=True)
        pd.DataFrame(rows, columns=["start_time", "end_time", TEXT_COLUMN]).to_csv(folder / "atomic_action.csv", index=False)
        start, end = f"{offset:.6f}", f"{offset + video.plan.duration:.6f}"
        pd.DataFrame([{"start_time": start, "end_time": end, "Describe my motion": "I stand at the kitchen table and move my arms."}]).to_csv(
            folder / "motion_narration.csv", index=False)
        pd.DataFrame([{"start_time": start, "end_time": end, "Summarize my activity": "I rearrange objects on the kitchen table."}]).to_csv(
            folder / "activity_summarization.csv", index=False)
    return records
