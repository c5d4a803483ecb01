"""Ego4D: `v2/ego4d.json` (videos[] with video_metadata), `v2/full_scale/<video_uid>.mp4`, and
`v2/annotations/narration.json` (or `narrations.json`): per video, narration passes of `#C C ...` texts stamped in
seconds on the full-scale video. No intrinsics are distributed (they are estimated with COLMAP later).

Two annotators narrate the same video (`narration_pass_1`, `narration_pass_2`); we take the first pass that has
narrations so that one action does not become two clips, and record each other pass with narrations as one
`second_narration_pass` reject of the video (the passes' timestamps differ by annotator, so no rule pairs their
entries safely; a pass-2 entry is a duplicate of a pass-1 one, not another action).
"""
from __future__ import annotations

from pathlib import Path

from egolake.errors import InputError
from tasks.adapters.base import (
    Candidates, VideoSource, as_float, check_stream, load_json, probe_video, safe_join, video_fingerprint, window,
)
from tasks.adapters.language import manipulation_reject, parse_narration

DATASET = "ego4d"
META = Path("v2") / "ego4d.json"
PASSES = ("narration_pass_1", "narration_pass_2")


def _narration_file(root: Path) -> Path:
    for name in ("narration.json", "narrations.json"):
        path = root / "v2" / "annotations" / name
        if path.exists():
            return path
    raise InputError(root / "v2" / "annotations" / "narration.json", None, None,
                     "neither narration.json nor narrations.json exists: is --source the Ego4D download root?")


def _videos(root: Path) -> dict[str, dict]:
    meta_path = root / META
    meta = load_json(meta_path, root)
    out = {}
    for i, video in enumerate(meta.get("videos", [])):
        uid = video.get("video_uid")
        if not uid:
            raise InputError(meta_path, f"videos[{i}]", "video_uid", "missing")
        out[uid] = video
    return out


def list_candidates(root: Path) -> Candidates:
    root = Path(root)
    result = Candidates(DATASET)
    meta = _videos(root)
    path = _narration_file(root)
    narrations = load_json(path, root)
    for video_uid, passes in narrations.items():
        entries, pass_name = [], None
        for name in PASSES:
            if (passes.get(name) or {}).get("narrations"):
                entries, pass_name = passes[name]["narrations"], name
                break
        info = meta.get(video_uid)
        if info is None:
            result.reject("video_not_in_metadata", path, video_uid, "video_uid",
                          "narrated video is not listed in v2/ego4d.json", video_uid)
            continue
        vm = info.get("video_metadata") or {}
        try:
            video_path = safe_join(root, "v2", "full_scale", f"{video_uid}.mp4", file=path, record=video_uid,
                                   field="video_uid")
            stream = probe_video(video_path)
            fps = as_float(vm.get("fps") or 30.0, root / META, video_uid, "video_metadata.fps")
            width, height = int(vm.get("display_resolution_width") or 0), int(vm.get("display_resolution_height") or 0)
            check_stream(stream, video_path, root / META, video_uid, fps=("video_metadata.fps", fps),
                         size=("video_metadata.display_resolution_width/height", width, height) if width else None)
            source = VideoSource(
                dataset=DATASET, video_id=video_uid, path=video_path, fps=fps, width=stream.width or width,
                height=stream.height or height, camera=None, duration=stream.duration,
                fingerprint=video_fingerprint(video_path, entries), root=root, extras={"device": info.get("device")},
            )
        except InputError as exc:
            result.reject_video(exc, video_uid)
            continue
        result.videos[video_uid] = source
        for other in PASSES:
            unused = (passes.get(other) or {}).get("narrations") if other != pass_name else None
            if unused:
                result.reject("second_narration_pass", path, f"{video_uid}.{other}", "narrations",
                              f"{len(unused)} narrations of another annotator describing the actions of {pass_name} "
                              "(used); not used, so that one action does not become two clips", video_uid)
        for j, entry in enumerate(entries):
            record = f"{video_uid}.{pass_name}.narrations[{j}]"
            uid = entry.get("annotation_uid") or f"{video_uid}:{pass_name}:{j}"
            try:
                text = entry.get("narration_text")
                if not isinstance(text, str) or not text.strip():
                    raise InputError(path, record, "narration_text", f"expected text, got {text!r}")
                t = as_float(entry.get("timestamp_sec"), path, record, "timestamp_sec")
            except InputError as exc:
                result.reject("malformed_annotation", path, record, exc.field, exc.problem, video_uid, uid)
                continue
            tag = text.strip().split()[0].lower() if text.strip() else ""
            if "#unsure" in text.lower():
                result.reject("unsure", path, record, "narration_text", text, video_uid, uid)
                continue
            if tag != "#c":
                result.reject("not_camera_wearer", path, record, "narration_text", text, video_uid, uid)
                continue
            parsed = parse_narration(text)
            reason = manipulation_reject(parsed.verb, parsed.object)
            if reason:
                result.reject(reason, path, record, "narration_text", text, video_uid, uid)
                continue
            t0, t1 = window(t)
            result.add_clip(source, uid, text, parsed.verb, parsed.object, parsed.instruction, t, t0, t1,
                            from_segment=False, file=path, record=record, time_field="timestamp_sec")
    return result
