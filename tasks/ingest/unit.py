"""One ingest unit's extraction and commit: one commit unit (dataset, shard, part) = its clips (bronze) and their
trajectories (silver), written in one attempt so that the two tables never disagree.

Per video: open once, decode each clip's window only, undistort Aria fisheye frames (and the sensor depth and masks
beside them) to a pinhole, estimate Ego4D intrinsics with COLMAP once per video, then run the EgoScaler stages.
A clip that cannot be extracted is a 'failed' trajectory row with its error; an unreadable input (a corrupt video,
a missing side file) is a failed unit, so that `rerun-failed` retries it once the input is repaired. In a new unit
of several videos (one that supersedes no commit) only the video of the unreadable input fails: the unit commits its
other videos, and the failed one is recorded in a part of its own, which is what `rerun-failed` then retries.
"""
from __future__ import annotations

import json
from types import SimpleNamespace
from dataclasses import dataclass, field, replace
from pathlib import Path

import cv2
import numpy as np

from egolake.errors import InputError, LakeError
from egolake.lake import Lake
from schemas import from_rows
from tasks.adapters.base import HAND_ID, VideoSource, require_inside
from tasks.camera.pinhole import Intrinsics
from tasks.camera.undistort import Undistorter
from tasks.errors import ExtractionError, InvalidActionError
from tasks.extract.action import ActionWindow, build_action, trim_clip
from tasks.extract.backends import Backends, ExtractConfig, build_backends
from tasks.extract.clip import ClipInput, per_frame, stacked
from tasks.extract.pipeline import extract, failed_row
from tasks.ingest.plan import EXTRACT_STAGE, Unit, part_key
from tasks.video.decode import VideoWindows, open_video


@dataclass(frozen=True)
class IngestConfig:
    extract: ExtractConfig = field(default_factory=lambda: ExtractConfig(camera_motion="auto"))
    target_fps: float = 15.0  # trajectories are sampled at about this rate (the original used 20 fps)

    @property
    def version(self) -> str:
        return f"{self.extract.fingerprint()}-fps{self.target_fps:g}"


def _read_stack(root: Path, directory: Path, indices: np.ndarray, flags: int, record: str) -> np.ndarray:
    images = []
    for k in indices:
        path = require_inside(root, directory / f"{int(k):06d}.png", record=record)
        image = cv2.imread(str(path), flags)
        if image is None:
            raise InputError(path, record, None, "missing or unreadable side-car image")
        images.append(image)
    return np.stack(images)


def _instance_ids(root: Path, mask_dir: Path, object_name: str | None) -> list[int]:
    names = json.loads(require_inside(root, mask_dir / "instances.json").read_text())
    if not object_name:
        return []
    exact = [int(i) for i, n in names.items() if n == object_name]
    return exact or [int(i) for i, n in names.items() if n in object_name or object_name in n]


class VideoClips:
    """What every clip of one video shares: the open file, the undistortion maps, the intrinsics. `object_masks`,
    `hand_labels`: which labels of the video's mask folder are read (neither: the folder is not opened)."""

    def __init__(self, video: VideoSource, target_fps: float, intrinsics: Intrinsics | None = None,
                 object_masks: bool = True, hand_labels: bool = True):
        self.video, self.object_masks, self.hand_labels = video, object_masks, hand_labels
        self.stride = max(1, int(round(video.fps / target_fps)))
        self.undistorter = None
        if video.camera is not None and video.camera.model == "fisheye624":
            self.undistorter = Undistorter(video.camera.params, video.width, video.height)
            p = self.undistorter.pinhole
            intrinsics = Intrinsics(p.fx, p.fy, p.cx, p.cy)
        elif video.camera is not None:
            intrinsics = Intrinsics(*video.camera.params)
        if intrinsics is None:
            raise ValueError(f"{video.video_id}: intrinsics needed (estimate them for a video without a camera)")
        self.intrinsics = intrinsics

    def _pinhole(self, images: np.ndarray, nearest: bool) -> np.ndarray:
        if self.undistorter is None:
            return images
        remap = self.undistorter.nearest if nearest else self.undistorter.rgb
        return np.stack([remap(im) for im in images])

    def clip_input(self, windows: VideoWindows, clip: dict, camera_poses,
                   lead_in_s: tuple[float, ...] = ()) -> ClipInput:
        """The clip's window; with `lead_in_s` its `lead_in` holds the frame each lead before the window (decoded
        apart, so the window's frames are those it has without them) and the window's first frame."""
        record = f"clip {clip['annotation_uid']}"
        fps = self.video.fps
        earlier = sorted({round((clip["t_start"] - lead) * fps) / fps for lead in lead_in_s if clip["t_start"] >= lead})
        pre = []
        for t in earlier:
            try:  # half a frame either side: a recording's capture times jitter around k / fps
                frames, indices, times = windows.window(t - 0.5 / fps, t + 0.5 / fps, 1, record)
            except InputError:
                continue  # no frame there (a dropped frame): the lead-in goes without it; the window decides the clip
            pre.append(self._decoded((frames[:1], indices[:1], times[:1]), clip, camera_poses, record))
        window = ClipInput(**self._decoded(windows.window(clip["t_start"], clip["t_end"], self.stride, record), clip,
                                           camera_poses, record))
        return replace(window, lead_in=stacked(window, pre + [per_frame(window, [0])])) if pre else window

    def _decoded(self, decoded: tuple[np.ndarray, np.ndarray, np.ndarray], clip: dict, camera_poses,
                 record: str) -> dict:
        """ClipInput's fields for decoded (frames, frame indices, timestamps), with the sidecars beside them."""
        frames, indices, times = decoded
        depth = masks = hands = None
        if self.video.depth_dir is not None:
            depth_mm = _read_stack(self.video.root, self.video.depth_dir, indices, cv2.IMREAD_UNCHANGED, record)
            depth = self._pinhole(depth_mm, nearest=True).astype(np.float32) / 1000.0
        if self.video.mask_dir is not None and (self.object_masks or self.hand_labels):
            ids = _instance_ids(self.video.root, self.video.mask_dir, clip["object"])
            raw_labels = _read_stack(self.video.root, self.video.mask_dir, indices, cv2.IMREAD_UNCHANGED, record)
            labels = self._pinhole(raw_labels, True)
            if self.hand_labels:
                hands = labels == HAND_ID
            if ids and self.object_masks:
                masks = np.isin(labels, ids)
        poses = camera_poses(self.video, indices) if camera_poses else None
        return dict(clip_id=clip["clip_id"], object_name=clip["object"] or "", frames=self._pinhole(frames, False),
                    timestamps=times, intrinsics=self.intrinsics, depth=depth, masks=masks, world_from_camera=poses,
                    dataset=clip["dataset"], hand_masks=hands)


def _with_intrinsics(clip: dict, k: Intrinsics | None) -> dict:
    if k is None:
        return clip
    base = clip["intrinsics"] or {"model": "pinhole", "params": None}
    return {**clip, "intrinsics": {**base, "fx": k.fx, "fy": k.fy, "cx": k.cx, "cy": k.cy}}


def extract_video(video: VideoSource, clips: list[dict], backends: Backends, action, config: IngestConfig,
                  estimate_intrinsics, camera_poses) -> tuple[list[dict], list[dict]]:
    """(clips rows with the intrinsics used, trajectories rows) for the clips of one video."""
    if video.unreadable:
        raise InputError(video.path, video.video_id, None, video.unreadable)
    intrinsics = None
    if video.camera is None:
        try:
            intrinsics = estimate_intrinsics(video)
        except ExtractionError as exc:  # the paper's rule: no intrinsics, no clips from this video
            return clips, [failed_row(SimpleNamespace(clip_id=c["clip_id"], dataset=c["dataset"]), exc, backends)
                           for c in clips]
    shared = VideoClips(video, config.target_fps, intrinsics, object_masks=backends.config.reads_object_masks,
                         hand_labels=backends.config.reads_hand_labels)
    traj_rows, clip_rows = [], []
    neighbours = narration_neighbours(clips)
    with open_video(video.path, video.fps) as windows:
        for clip in sorted(clips, key=lambda c: c["t_start"]):
            clip_in = shared.clip_input(windows, clip, camera_poses, backends.config.lead_in_s)
            try:
                clip_in, clip = _refine_bounds(action, clip_in, clip, neighbours[clip["clip_id"]],
                                               backends.config.lead_in_s)
                traj_rows.append(extract(clip_in, backends).row())
            except ExtractionError as exc:
                traj_rows.append(failed_row(clip_in, exc, backends))
            clip_rows.append(_with_intrinsics(clip, shared.intrinsics))
    return clip_rows, traj_rows


def narration_neighbours(clips: list[dict]) -> dict[str, tuple[float | None, float | None]]:
    """Per clip id, the narration times of the previous and the next candidate action of its video (None: none)."""
    timed = sorted((c for c in clips if c.get("t_narration") is not None), key=lambda c: c["t_narration"])
    out: dict[str, tuple[float | None, float | None]] = {c["clip_id"]: (None, None) for c in clips}
    for i, clip in enumerate(timed):
        out[clip["clip_id"]] = (timed[i - 1]["t_narration"] if i else None,
                                timed[i + 1]["t_narration"] if i + 1 < len(timed) else None)
    return out


def _refine_bounds(action, clip_in: ClipInput, clip: dict, neighbours: tuple[float | None, float | None],
                   lead_in_s: tuple[float, ...] = ()) -> tuple[ClipInput, dict]:
    """Stage 1's temporal half: dataset segments stay as they are; windows around a narration time are refined
    from the video (or by a VLM), between the `neighbours`' narration times, and the clip row records the
    refined bounds. The refined clip keeps lead-in frames `lead_in_s` before its start where the window has them."""
    window = ActionWindow.from_clip(clip_in, clip["narration"] or "", clip["bounds"] == "segment")
    window = replace(window, t_narration=clip.get("t_narration"), neighbours=neighbours)
    bounds = action.refine(window)
    if not bounds.valid:
        raise InvalidActionError(f"clip {clip['clip_id']}: {action.name} judged it no object interaction: "
                                 f"{bounds.detail}")
    if clip["bounds"] == "segment":
        return clip_in, clip
    refined = {**clip, "t_start": bounds.t_start, "t_end": bounds.t_end, "bounds": "refined"}
    return trim_clip(clip_in, bounds, lead_in_s), refined


def _backend_chooser(extract_config: ExtractConfig):
    """Backends per video. camera_motion 'auto' uses the dataset's own camera poses (`slam`) where it ships them
    (Aria MPS trajectories, Ego-Exo4D camera poses) and registers point clouds (`colored-icp`) elsewhere."""
    from tasks.ingest.poses import has_camera_poses

    if extract_config.camera_motion != "auto":
        fixed = build_backends(extract_config)
        return lambda video: fixed
    slam = build_backends(replace(extract_config, camera_motion="slam"))
    icp = build_backends(replace(extract_config, camera_motion="colored-icp"))
    return lambda video: slam if has_camera_poses(video) else icp


def extract_unit(lake: Lake, unit: Unit, clips: list[dict], videos: dict[str, VideoSource], config: IngestConfig,
                 run_id: str, flow_run_id: str | None = None, estimate_intrinsics=None, camera_poses=None) -> dict:
    """Run and commit one unit; raises (after recording the failed attempt) when an input is unreadable or a
    backend cannot be built.

    Under the unit's lease: when a concurrent run attempted the unit after this one planned it, that attempt
    decides, and this run does not do the work again (it is `skipped`, or fails naming the other run's error)."""
    with lake.lease(EXTRACT_STAGE, unit.dataset, unit.shard, unit.part, run_id=run_id) as lease:
        latest = lake.latest_attempt(EXTRACT_STAGE, unit.dataset, unit.shard, unit.part)
        if latest is not None and latest["attempt"] > unit.after:
            if latest["status"] != "succeeded":
                raise LakeError(f"{unit.dataset} shard {unit.shard} part {unit.part}: attempt {latest['attempt']} "
                                f"of the concurrent run {latest['run_id']} failed: {latest['error_message']} (see "
                                f"`egolake shards --status failed`; `egolake rerun-failed` retries it)")
            return {"dataset": unit.dataset, "shard": unit.shard, "part": unit.part, "clips": 0, "ok": 0,
                    "failed": 0, "skipped": latest["run_id"]}
        return _extract_leased(lake, lease, unit, clips, videos, config, run_id, flow_run_id, estimate_intrinsics,
                               camera_poses)


def _fail_alone(lake: Lake, unit: Unit, video_id: str, clips: int, error: InputError, config: IngestConfig,
                run_id: str, flow_run_id: str | None) -> None:
    """Record `error` as the failed attempt of a part holding `video_id` alone, so that rerun-failed retries that
    video and not the unit's committed others."""
    alone = replace(unit, part=part_key([video_id]), videos={video_id: unit.videos[video_id]})
    try:
        with lake.attempt(stage=EXTRACT_STAGE, dataset=unit.dataset, shard=unit.shard, part=alone.part,
                          run_id=run_id, flow_run_id=flow_run_id, rows_in=clips, input_fingerprint=alone.fingerprint,
                          params_version=config.version, videos=alone.videos):
            raise error
    except InputError:
        pass  # recorded


def _extract_leased(lake, lease, unit, clips, videos, config, run_id, flow_run_id, estimate_intrinsics,
                    camera_poses) -> dict:
    """The unit's work and commit, its lease held by the caller."""
    from tasks.camera.colmap import estimate_video_intrinsics
    from tasks.ingest.poses import camera_poses as dataset_camera_poses

    estimate_intrinsics = estimate_intrinsics or estimate_video_intrinsics
    unit_clips = [c for c in clips if c["video_id"] in unit.videos]
    with lake.attempt(stage=EXTRACT_STAGE, dataset=unit.dataset, shard=unit.shard, part=unit.part, run_id=run_id,
                      flow_run_id=flow_run_id, rows_in=len(unit_clips), input_fingerprint=unit.fingerprint,
                      params_version=config.version, videos=unit.videos, lease=lease) as att:
        # built inside the attempt: a backend that cannot be built (an unknown name, missing weights, `openai`
        # without an endpoint) is the unit's recorded failure, which rerun-failed retries once the config is fixed
        with att.timing("backends"):
            backends_for = _backend_chooser(config.extract)
            action = build_action(config.extract)
        clip_rows, traj_rows, unreadable = [], [], {}
        with att.timing("extract"):
            for video_id in sorted(unit.videos):
                mine = [c for c in unit_clips if c["video_id"] == video_id]
                if not mine:
                    continue
                video = videos[video_id]
                backends = backends_for(video)
                poses = camera_poses or (dataset_camera_poses if backends.config.camera_motion == "slam" else None)
                try:
                    done_clips, done_traj = extract_video(video, mine, backends, action, config, estimate_intrinsics,
                                                          poses)
                except InputError as exc:
                    # a changed unit keeps its last commit whole until all of its inputs read
                    if len(unit.videos) == 1 or unit.reason == "changed":
                        raise
                    unreadable[video_id] = (exc, len(mine))
                    continue
                clip_rows += [{**c, "shard": unit.shard} for c in done_clips]
                traj_rows += done_traj
        if unreadable:  # the commit is of the videos that read
            att.videos = {v: fp for v, fp in unit.videos.items() if v not in unreadable}
            att.rows_in = len(unit_clips) - sum(n for _, n in unreadable.values())
            att.input_fingerprint = replace(unit, videos=att.videos).fingerprint
        att.write("clips", from_rows("clips", clip_rows))
        att.write("trajectories", from_rows("trajectories", traj_rows))
    for video_id, (exc, clips_of_video) in unreadable.items():
        _fail_alone(lake, unit, video_id, clips_of_video, exc, config, run_id, flow_run_id)
    if unreadable:
        raise next(iter(unreadable.values()))[0]
    ok = sum(r["status"] == "ok" for r in traj_rows)
    return {"dataset": unit.dataset, "shard": unit.shard, "part": unit.part, "clips": len(clip_rows), "ok": ok,
            "failed": len(traj_rows) - ok, "skipped": None}
