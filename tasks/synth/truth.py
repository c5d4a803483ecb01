"""Ground truth re-expressed for an extracted trajectory (DESIGN.md, "Synthetic corpus").

An extractor picks its own start frame and samples its own timestamps (the clip window at ~15 fps), which are not
the GT action's. From the per-frame GT tables (`frames`: camera world poses; `object_poses`: object world poses
and the centroid of each object's visible surface in its own frame) the truth is recomputed in the camera of the
extraction's start frame, at the extraction's frames:

- material point: the visible-surface centroid of the start frame (object coordinates), moved rigidly with the
  object, in the start camera;
- origin: the object's origin in the start camera;
- rotation: R0 R_obj(t) R_obj(t0)^T R0^T with R0 = world -> start camera;
- camera: start_from_camera(t) = inverse(world_from_camera(t0)) world_from_camera(t), what camera-motion removal
  estimates.

Usage:
    truth = VideoTruth.from_tables(frames_rows, object_poses_rows)      # rows of one video
    gt = truth.reexpress("knife", frame_indices)                         # frame_indices[0] is the start frame
    errors = trajectory_errors(gt, positions, quaternions_xyzw)

    corpus = CorpusTruth(corpus_dir, "hdepic")                           # joined to lake rows by clip_id
    gt = corpus.reexpress(trajectory_row)                                # at the row's own timestamps
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from tasks.geometry import quaternion_xyzw_to_matrix


def pose(position, quaternion_xyzw) -> np.ndarray:
    out = np.eye(4)
    out[:3, :3], out[:3, 3] = quaternion_xyzw_to_matrix(quaternion_xyzw), position
    return out


def geodesic_deg(rotations: np.ndarray) -> np.ndarray:
    """(..., 3, 3) -> rotation angle in degrees."""
    trace = np.trace(rotations, axis1=-2, axis2=-1)
    return np.degrees(np.arccos(np.clip((trace - 1.0) / 2.0, -1.0, 1.0)))


@dataclass(frozen=True)
class Reexpressed:
    frame_indices: np.ndarray  # (T,)
    positions: np.ndarray | None  # (T, 3) material point, start camera; None when invisible at the start frame
    origin_positions: np.ndarray  # (T, 3)
    rotations: np.ndarray  # (T, 3, 3)
    start_from_camera: np.ndarray  # (T, 4, 4)
    material_point_object: np.ndarray | None  # (3,)
    start_visible_pixels: int


class VideoTruth:
    """World poses of one video's camera and objects per frame index."""

    def __init__(self, world_from_camera: dict[int, np.ndarray], world_from_object: dict[tuple[str, int], np.ndarray],
                 visible_centroid: dict[tuple[str, int], np.ndarray | None], visible_pixels: dict[tuple[str, int], int]):
        self.world_from_camera = world_from_camera
        self.world_from_object = world_from_object
        self.visible_centroid = visible_centroid
        self.visible_pixels = visible_pixels

    @classmethod
    def from_tables(cls, frames: list[dict], object_poses: list[dict]) -> "VideoTruth":
        """Rows (dicts) of the GT `frames` and `object_poses` tables of one video."""
        cams = {int(r["frame_index"]): pose(r["camera_position"], r["camera_quaternion"]) for r in frames}
        objs, cents, pix = {}, {}, {}
        for r in object_poses:
            key = (r["object"], int(r["frame_index"]))
            objs[key] = pose(r["position"], r["quaternion"])
            c = r.get("visible_centroid_object")
            cents[key] = None if c is None else np.asarray(c, dtype=np.float64)
            pix[key] = int(r.get("visible_pixels") or 0)
        return cls(cams, objs, cents, pix)

    def shows(self, obj: str, frame_indices) -> bool:
        """Whether any pixel of object `obj` is in sight in any of the frames."""
        return any(self.visible_pixels.get((obj, int(k)), 0) > 0 for k in frame_indices)

    def reexpress(self, obj: str, frame_indices) -> Reexpressed:
        """GT of object `obj` over the given video frames, in the camera of frame_indices[0]."""
        idx = np.asarray(frame_indices, dtype=int)
        k0 = int(idx[0])
        missing = [int(k) for k in idx if k not in self.world_from_camera or (obj, int(k)) not in self.world_from_object]
        if missing:
            raise KeyError(f"no ground truth for object {obj!r} at frames {missing[:5]}")
        cam0_from_world = np.linalg.inv(self.world_from_camera[k0])
        r0 = cam0_from_world[:3, :3]
        obj0 = self.world_from_object[(obj, k0)]
        start_from_obj = np.stack([cam0_from_world @ self.world_from_object[(obj, int(k))] for k in idx])
        material = self.visible_centroid[(obj, k0)]
        positions = None if material is None else start_from_obj[:, :3, :3] @ material + start_from_obj[:, :3, 3]
        rotations = np.stack([r0 @ self.world_from_object[(obj, int(k))][:3, :3] @ obj0[:3, :3].T @ r0.T for k in idx])
        start_from_camera = np.stack([cam0_from_world @ self.world_from_camera[int(k)] for k in idx])
        return Reexpressed(idx, positions, start_from_obj[:, :3, 3].copy(), rotations, start_from_camera, material,
                           self.visible_pixels[(obj, k0)])


RATIO_MIN_DEG = 10.0  # below it an angle ratio is mostly noise


def trajectory_errors(gt: Reexpressed, positions, quaternions_xyzw) -> dict[str, np.ndarray]:
    """Per-frame errors of an estimated trajectory against its re-expressed GT: `position_m` (material point; NaN
    when the object is invisible at the start), `origin_m`, `rotation_deg` (angle of R_est^T R_gt), and
    `rotation_ratio`, the estimated rotation angle over the true one where the object has turned at least
    `RATIO_MIN_DEG` from the start (NaN elsewhere): under 1, the rotation is under-estimated."""
    p = np.asarray(positions, dtype=np.float64)
    r = quaternion_xyzw_to_matrix(quaternions_xyzw)
    true_angle = geodesic_deg(gt.rotations)
    with np.errstate(invalid="ignore", divide="ignore"):
        ratio = np.where(true_angle >= RATIO_MIN_DEG, geodesic_deg(r) / true_angle, np.nan)
    out = {"origin_m": np.linalg.norm(p - gt.origin_positions, axis=1),
           "rotation_deg": geodesic_deg(np.swapaxes(r, -1, -2) @ gt.rotations), "rotation_ratio": ratio}
    out["position_m"] = (np.full(len(p), np.nan) if gt.positions is None
                         else np.linalg.norm(p - gt.positions, axis=1))
    return out


def camera_errors(gt: Reexpressed, start_from_camera) -> dict[str, np.ndarray]:
    """Per-frame camera-motion removal errors: translation (m) and rotation (deg) of est^-1 gt."""
    delta = np.linalg.inv(np.asarray(start_from_camera, dtype=np.float64)) @ gt.start_from_camera
    return {"translation_m": np.linalg.norm(delta[:, :3, 3], axis=1), "rotation_deg": geodesic_deg(delta[:, :3, :3])}


class CorpusTruth:
    """The ground truth of one dataset of a synthetic corpus (`<corpus>/ground_truth/<dataset>/`), joined to lake
    rows by clip_id: the GT action of a clip, and the GT re-expressed for a `trajectories` row at its own start
    frame and timestamps."""

    def __init__(self, corpus: str | Path, dataset: str):
        import pyarrow.parquet as pq

        directory = Path(corpus) / "ground_truth" / dataset
        self.actions = {r["clip_id"]: r for r in pq.read_table(directory / "actions.parquet").to_pylist()}
        self.videos = {r["video_id"]: r for r in pq.read_table(directory / "videos.parquet").to_pylist()}
        self._directory = directory
        self._truths: dict[str, VideoTruth] = {}

    def is_clean(self, clip_id: str) -> bool:
        """A GT action with no injected failure (DESIGN.md: the accuracy figures are over clean actions)."""
        action = self.actions.get(clip_id)
        return action is not None and not action["failures"]

    def in_sight(self, clip_id: str) -> bool:
        """Whether any pixel of the clip's object shows in any frame of its GT action (an egg the hand closed over
        before it moved, kept hidden until it is put down, shows none: no extractor can see it, and rejecting it is
        the right outcome)."""
        action = self.actions[clip_id]
        return self._video(action["video_id"]).shows(action["object"],
                                                     range(action["start_frame"], action["end_frame"] + 1))

    def _video(self, video_id: str) -> VideoTruth:
        if video_id not in self._truths:
            import pyarrow.parquet as pq

            def rows(table: str) -> list[dict]:
                return pq.read_table(self._directory / f"{table}.parquet",
                                     filters=[("video_id", "==", video_id)]).to_pylist()

            self._truths[video_id] = VideoTruth.from_tables(rows("frames"), rows("object_poses"))
        return self._truths[video_id]

    def start_point(self, clip_id: str, t_start: float) -> np.ndarray | None:
        """The clip's material point (its object's visible centroid) in the camera of the frame at `t_start` (s from
        the video's first frame); None where no part of it is in sight there."""
        positions = self.reexpress({"clip_id": clip_id, "timestamps": [t_start]}).positions
        return None if positions is None else positions[0]

    def reexpress(self, row: dict) -> Reexpressed:
        """GT for a `trajectories` row (status 'ok'): its timestamps are seconds from the video's first frame."""
        action = self.actions[row["clip_id"]]
        fps = self.videos[action["video_id"]]["fps"]
        indices = np.rint(np.asarray(row["timestamps"]) * fps).astype(int)
        return self._video(action["video_id"]).reexpress(action["object"], indices)
