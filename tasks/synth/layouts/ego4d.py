"""Ego4D: `v2/ego4d.json`, `v2/full_scale/<video_uid>.mp4`, `v2/annotations/narration.json` (two narration
passes, `#C C ...` texts, seconds on the full-scale video). No intrinsics are distributed: devices differ, so each
video gets its own field of view."""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from tasks.synth.cameras import PinholeCamera
from tasks.synth.layouts.common import AnnotationRecord, RenderedVideo, uid
from tasks.synth.vocabulary import VERB_BY_LEMMA, phrase, verbs_for

NAME = "ego4d"
CAMERA = "pinhole"
ANNOTATION_KEY = "annotation_uid of the narration (v2/annotations/narration.json)"
# Real Ego4D videos run for minutes while the wearer walks and leans, and COLMAP, which calibrates them, needs that
# baseline between views; a 10 s video with the Aria sets' 0.5-2 cm sway gives it none (COLMAP registered 2-8 of 24
# frames on every video of a fresh seed). Leaning 3-8 cm per sinusoid gives it the baseline (22-24 of 24).
HEAD_SWAY_M = (0.03, 0.08)
DEVICES = ("GoPro Hero 8", "GoPro Hero Black 7", "Vuzix Blade", "Pupil Invisible", "Weeview")


def fps(rng: np.random.Generator, options: dict) -> float:
    return 30.0


def make_camera(rng: np.random.Generator, options: dict, fovy_deg: float) -> PinholeCamera:
    width, height = options.get("pinhole_size", (320, 240))
    return PinholeCamera(width, height, fovy_deg)


def name_video(rng: np.random.Generator, index: int) -> tuple[str, Path, Path, Path, dict]:
    video_uid = uid(rng)
    base = Path("v2/full_scale")
    return video_uid, base / f"{video_uid}.mp4", base / f"{video_uid}_depth", base / f"{video_uid}_masks", {
        "device": DEVICES[int(rng.integers(len(DEVICES)))],
    }


def write_video_sidecars(root: Path, video: RenderedVideo, rng: np.random.Generator, options: dict) -> None:
    """Ego4D ships nothing beside the MP4."""


def _second_pass_text(action, rng) -> str:
    """A second annotator words the same action differently (a synonym of the same motion, another tail)."""
    from tasks.scene.assets import OBJECTS

    synonyms = verbs_for(action.motion, OBJECTS[action.obj].is_container)
    verb = synonyms[int(rng.integers(len(synonyms)))] if synonyms else VERB_BY_LEMMA[action.verb.lemma]
    return phrase(verb, action.narrated_obj, "", "ego4d", action.hand)


def _malform(entry: dict, rng) -> str:
    kind = int(rng.integers(3))
    if kind == 0:
        del entry["narration_text"]
        return "narration_text missing"
    if kind == 1:
        entry["timestamp_sec"] = None
        return "timestamp_sec null"
    entry["timestamp_sec"] = "n/a"
    return "timestamp_sec not a number"


def write_annotations(root: Path, videos: list[RenderedVideo], rng: np.random.Generator, rates) -> list[AnnotationRecord]:
    records: list[AnnotationRecord] = []
    narrations: dict[str, dict] = {}
    meta = []
    for video in videos:
        passes = {}
        for pass_no in (1, 2):
            entries, summaries = [], []
            for action in video.plan.actions:
                t = action.t_narration + (0.0 if pass_no == 1 else float(rng.uniform(-0.3, 0.3)))
                text = (phrase(action.verb, action.narrated_obj, action.tail, "ego4d", action.hand) if pass_no == 1
                        else _second_pass_text(action, rng))
                entry = {"timestamp_sec": round(t, 6), "timestamp_frame": int(round(t * video.plan.fps)),
                         "narration_text": text, "annotation_uid": uid(rng)}
                malformed = _malform(entry, rng) if rng.random() < rates.malformed_annotation else None
                entries.append(entry)
                records.append(AnnotationRecord(video.video_id, entry["annotation_uid"], action.index, text, t, malformed))
            summaries.append({"start_sec": 0.0, "end_sec": round(video.plan.duration, 3), "summary_text": "#summary C rearranges objects on the kitchen table.",
                              "annotation_uid": uid(rng)})
            passes[f"narration_pass_{pass_no}"] = {"narrations": entries, "summaries": summaries}
        narrations[video.video_id] = {**passes, "status": "complete"}
        n = video.num_frames
        meta.append({
            "video_uid": video.video_id, "duration_sec": round(n / video.plan.fps, 6), "scenarios": ["Cooking"],
            "device": video.extra["device"], "split_fho": "train", "is_stereo": False,
            "video_metadata": {"fps": video.plan.fps, "num_frames": n, "display_resolution_width": video.camera.width,
                               "display_resolution_height": video.camera.height, "video_codec": "h264", "mp4_duration_sec": round(n / video.plan.fps, 6)},
        })
    base = root / "v2"
    (base / "annotations").mkdir(parents=True, exist_ok=True)
    (base / "annotations" / "narration.json").write_text(json.dumps(narrations, indent=1))
    (base / "ego4d.json").write_text(json.dumps({"version": "v2", "description": "egolake synthetic Ego4D-layout corpus",
                                                 "videos": meta, "clips": []}, indent=1))
    return records
