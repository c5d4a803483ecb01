"""HD-EPIC: `Videos/PXX/<video_id>.mp4` + `<video_id>_mp4_to_vrs_time_ns.csv`, the 16-column
`narrations-and-action-segments/HD_EPIC_Narrations.pkl`, the verb/noun class CSVs, and MPS SLAM outputs under
`SLAM-and-Gaze/PXX/SLAM/multi/<n>/slam/` mapped from the recording by `vrs_to_multi_slam.json`."""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pandas as pd

from tasks.scene.assets import OBJECTS
from tasks.synth.cameras import FisheyeCamera
from tasks.synth.layouts.common import (
    AnnotationRecord, RenderedVideo, write_closed_loop_trajectory, write_online_calibration, write_time_csv,
)
from tasks.synth.vocabulary import VERBS, phrase

NAME = "hdepic"
CAMERA = "fisheye624"
ANNOTATION_KEY = "unique_narration_id of HD_EPIC_Narrations.pkl"
NARRATION_COLUMNS = [
    "unique_narration_id", "participant_id", "video_id", "narration", "start_timestamp", "end_timestamp", "nouns",
    "verbs", "pairs", "main_actions", "verb_classes", "noun_classes", "pair_classes", "main_action_classes", "hands",
    "narration_timestamp",
]
VERB_KEYS = sorted({v.lemma for v in VERBS})
NOUN_KEYS = sorted(OBJECTS) + ["table"]


def fps(rng, options) -> float:
    return 30.0


def make_camera(rng, options, fovy_deg) -> FisheyeCamera:
    return FisheyeCamera(options.get("fisheye_size", 320))


def name_video(rng, index):
    participant = f"P{int(rng.integers(1, 10)):02d}"
    day = int(rng.integers(1, 28))
    video_id = f"{participant}-202402{day:02d}-{int(rng.integers(8, 20)):02d}{int(rng.integers(0, 60)):02d}{int(rng.integers(0, 60)):02d}"
    base = Path("Videos") / participant
    return video_id, base / f"{video_id}.mp4", base / f"{video_id}_depth", base / f"{video_id}_masks", {
        "participant": participant, "slam_multi": str(index),
    }


def write_video_sidecars(root: Path, video: RenderedVideo, rng, options) -> None:
    write_time_csv(root / video.video_path.parent / f"{video.video_id}_mp4_to_vrs_time_ns.csv", video)
    slam = root / "SLAM-and-Gaze" / video.extra["participant"] / "SLAM" / "multi" / video.extra["slam_multi"] / "slam"
    write_closed_loop_trajectory(slam / "closed_loop_trajectory.csv", video, options.get("trajectory_hz", 1000.0), rng)
    write_online_calibration(slam / "online_calibration.jsonl", video)


def _noun_of_tail(tail: str) -> list[str]:
    return [n for n in NOUN_KEYS if f" {n}" in tail]


def write_annotations(root: Path, videos: list[RenderedVideo], rng, rates) -> list[AnnotationRecord]:
    records: list[AnnotationRecord] = []
    rows = []
    mapping: dict[str, dict[str, str]] = {}
    for video in videos:
        mapping.setdefault(video.extra["participant"], {})[f"{video.video_id}_anonymized.vrs"] = video.extra["slam_multi"]
        for i, action in enumerate(video.plan.actions):
            text = phrase(action.verb, action.narrated_obj, action.tail, "hdepic", action.hand)
            nouns = [action.narrated_obj] + [n for n in _noun_of_tail(action.tail) if n != action.narrated_obj]
            verbs = [action.verb.lemma]
            row = {
                "unique_narration_id": f"{video.video_id}-{i + 1}", "participant_id": video.extra["participant"],
                "video_id": video.video_id, "narration": text,
                # HD-EPIC segments are the annotated start and end of the action on the video clock
                "start_timestamp": round(action.t_start - 0.1, 3), "end_timestamp": round(action.t_end + 0.1, 3),
                "nouns": nouns, "verbs": verbs, "pairs": [(verbs[0], n) for n in nouns],
                "main_actions": [(verbs[0], action.narrated_obj)], "verb_classes": [VERB_KEYS.index(verbs[0])],
                "noun_classes": [NOUN_KEYS.index(n) for n in nouns],
                "pair_classes": [VERB_KEYS.index(verbs[0]) * len(NOUN_KEYS) + NOUN_KEYS.index(n) for n in nouns],
                "main_action_classes": [VERB_KEYS.index(verbs[0]) * len(NOUN_KEYS) + NOUN_KEYS.index(action.narrated_obj)],
                "hands": [f"{action.hand} hand"], "narration_timestamp": round(action.t_narration, 3),
            }
            malformed = None
            if rng.random() < rates.malformed_annotation:
                if rng.random() < 0.5:
                    row["start_timestamp"] = float("nan")
                    malformed = "start_timestamp NaN"
                else:
                    row["narration"] = None
                    malformed = "narration missing"
            rows.append(row)
            records.append(AnnotationRecord(video.video_id, row["unique_narration_id"], action.index, text, action.t_narration, malformed))
    folder = root / "narrations-and-action-segments"
    folder.mkdir(parents=True, exist_ok=True)
    frame = pd.DataFrame(rows, columns=NARRATION_COLUMNS)
    frame.to_pickle(folder / "HD_EPIC_Narrations.pkl", protocol=4)
    # class CSVs: header id,key,instances,category with instances a Python-list string
    pd.DataFrame({"id": range(len(VERB_KEYS)), "key": VERB_KEYS, "instances": [str([k]) for k in VERB_KEYS],
                  "category": "manipulation"}).to_csv(folder / "HD_EPIC_verb_classes.csv", index=False)
    pd.DataFrame({"id": range(len(NOUN_KEYS)), "key": NOUN_KEYS, "instances": [str([k, f"{k}s"]) for k in NOUN_KEYS],
                  "category": ["furniture" if k == "table" else "kitchen item" for k in NOUN_KEYS]}).to_csv(
        folder / "HD_EPIC_noun_classes.csv", index=False)
    for participant, table in mapping.items():
        path = root / "SLAM-and-Gaze" / participant / "SLAM" / "vrs_to_multi_slam.json"
        path.write_text(json.dumps(dict(sorted(table.items())), indent=1))
    return records
