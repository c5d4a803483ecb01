"""Ground-truth Parquet tables beside the corpus (`<out>/ground_truth/<dataset>/<table>.parquet`).

Conventions (DESIGN.md): world = MuJoCo world (z up, metres); cameras have OpenCV axes (x right, y down,
z forward); quaternions are (x, y, z, w). For Aria-layout datasets the camera is the MP4's (upright) camera; the
calibration files describe the sensor camera, which is it turned by R_SENSOR_UPRIGHT (tasks/camera/fisheye624).
"""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from egolake.ids import clip_id
from tasks.synth.frames import mask_instances
from tasks.synth.geometry import mat_to_quat, wxyz_to_xyzw
from tasks.synth.layouts.common import AnnotationRecord, RenderedVideo

VEC3 = pa.list_(pa.float64(), 3)
VEC4 = pa.list_(pa.float64(), 4)

VIDEOS = pa.schema([
    ("dataset", pa.string()), ("video_id", pa.string()), ("video_uri", pa.string()), ("depth_dir", pa.string()),
    ("mask_dir", pa.string()), ("fps", pa.float64()), ("num_frames", pa.int32()), ("width", pa.int32()),
    ("height", pa.int32()), ("camera_model", pa.string()), ("fx", pa.float64()), ("fy", pa.float64()),
    ("cx", pa.float64()), ("cy", pa.float64()), ("params", pa.list_(pa.float64())), ("sensor_params", pa.list_(pa.float64())),
    ("device_time_offset_ns", pa.int64()),
    ("mask_instances", pa.list_(pa.struct([("id", pa.int32()), ("name", pa.string())]))), ("corrupt", pa.string()),
])
FRAMES = pa.schema([
    ("dataset", pa.string()), ("video_id", pa.string()), ("frame_index", pa.int32()), ("timestamp", pa.float64()),
    ("camera_position", VEC3), ("camera_quaternion", VEC4),
])
OBJECT_POSES = pa.schema([
    ("dataset", pa.string()), ("video_id", pa.string()), ("frame_index", pa.int32()), ("object", pa.string()),
    ("instance_id", pa.int32()), ("position", VEC3), ("quaternion", VEC4), ("visible_pixels", pa.int32()),
    ("visible_centroid_object", VEC3),
])
ACTIONS = pa.schema([
    ("clip_id", pa.string()), ("dataset", pa.string()), ("video_id", pa.string()), ("annotation_key", pa.string()),
    ("action_index", pa.int32()), ("verb", pa.string()), ("motion", pa.string()), ("object", pa.string()),
    ("narrated_object", pa.string()), ("narration", pa.string()), ("t_narration", pa.float64()), ("t_start", pa.float64()),
    ("t_end", pa.float64()), ("start_frame", pa.int32()), ("end_frame", pa.int32()), ("timestamps", pa.list_(pa.float64())),
    ("positions", pa.list_(VEC3)), ("origin_positions", pa.list_(VEC3)), ("quaternions", pa.list_(VEC4)),
    ("material_point_object", VEC3), ("start_visible_pixels", pa.int32()), ("failures", pa.list_(pa.string())),
])
FAILURES = pa.schema([
    ("dataset", pa.string()), ("video_id", pa.string()), ("clip_id", pa.string()), ("annotation_key", pa.string()),
    ("kind", pa.string()), ("detail", pa.string()), ("t_start", pa.float64()), ("t_end", pa.float64()),
])
TABLES = {"videos": VIDEOS, "frames": FRAMES, "object_poses": OBJECT_POSES, "actions": ACTIONS, "failures": FAILURES}


def _quat(r: np.ndarray) -> list[float]:
    return wxyz_to_xyzw(mat_to_quat(r)).tolist()


def action_trajectory(video: RenderedVideo, action) -> dict:
    """The moved object's motion over the action's frames in the start-frame camera (DESIGN.md conventions)."""
    truth, fps = video.truth, video.plan.fps
    first = min(int(math.ceil(action.t_start * fps - 1e-9)), video.num_frames - 1)
    last = min(int(math.floor(action.t_end * fps + 1e-9)), video.num_frames - 1)
    r_c0, p_c0 = truth.camera_rot[first], truth.camera_pos[first]
    obj_r0 = truth.object_rot[action.obj][first]
    material = truth.visible_centroid_local[action.obj][first]
    positions, origins, quats = [], [], []
    for k in range(first, last + 1):
        r_o, p_o = truth.object_rot[action.obj][k], truth.object_pos[action.obj][k]
        origins.append(r_c0.T @ (p_o - p_c0))
        if material is not None:
            positions.append(r_c0.T @ (p_o + r_o @ material - p_c0))
        # R0 * R_obj(t) * R_obj(t0)^T * R0^T with R0 = world -> start camera
        quats.append(_quat(r_c0.T @ r_o @ obj_r0.T @ r_c0))
    return {
        "start_frame": first, "end_frame": last, "timestamps": [truth.times[k] for k in range(first, last + 1)],
        "positions": [p.tolist() for p in positions] if material is not None else None,
        "origin_positions": [p.tolist() for p in origins], "quaternions": quats,
        "material_point_object": material.tolist() if material is not None else None,
        "start_visible_pixels": truth.visible_pixels[action.obj][first],
    }


def tables(dataset: str, videos: list[RenderedVideo], records: list[AnnotationRecord]) -> dict[str, pa.Table]:
    rows = {name: [] for name in TABLES}
    for v in videos:
        cam = v.camera
        cx, cy = cam.principal_point
        fisheye = cam.model == "fisheye624"
        rows["videos"].append({
            "dataset": dataset, "video_id": v.video_id, "video_uri": str(v.video_path), "depth_dir": str(v.depth_dir),
            "mask_dir": str(v.mask_dir), "fps": v.plan.fps, "num_frames": v.num_frames, "width": cam.width,
            "height": cam.height, "camera_model": cam.model, "fx": cam.fx, "fy": cam.fx, "cx": cx, "cy": cy,
            "params": [float(p) for p in cam.params] if fisheye else None,
            "sensor_params": [float(p) for p in cam.sensor_params] if fisheye else None,
            "device_time_offset_ns": v.device_offset_ns,
            "mask_instances": [{"id": k, "name": n} for k, n in sorted(mask_instances(v.plan.objects).items())],
            "corrupt": v.plan.corrupt,
        })
        t = v.truth
        for k in range(v.num_frames):
            rows["frames"].append({"dataset": dataset, "video_id": v.video_id, "frame_index": k, "timestamp": t.times[k],
                                   "camera_position": t.camera_pos[k].tolist(), "camera_quaternion": _quat(t.camera_rot[k])})
            for i, n in enumerate(v.plan.objects):
                c = t.visible_centroid_local[n][k]
                rows["object_poses"].append({
                    "dataset": dataset, "video_id": v.video_id, "frame_index": k, "object": n, "instance_id": i + 1,
                    "position": t.object_pos[n][k].tolist(), "quaternion": _quat(t.object_rot[n][k]),
                    "visible_pixels": t.visible_pixels[n][k], "visible_centroid_object": None if c is None else c.tolist(),
                })
        if v.plan.corrupt:
            rows["failures"].append({"dataset": dataset, "video_id": v.video_id, "clip_id": None, "annotation_key": None,
                                     "kind": "corrupt_video", "detail": v.plan.corrupt, "t_start": None, "t_end": None})
    by_video = {v.video_id: v for v in videos}
    for rec in records:
        v = by_video[rec.video_id]
        action = v.plan.actions[rec.action_index]
        cid = clip_id(dataset, rec.video_id, rec.annotation_key)
        failures = list(action.failures) + (["corrupt_video"] if v.plan.corrupt else []) + (["malformed_annotation"] if rec.malformed else [])
        rows["actions"].append({
            "clip_id": cid, "dataset": dataset, "video_id": rec.video_id, "annotation_key": rec.annotation_key,
            "action_index": rec.action_index, "verb": action.verb.lemma, "motion": action.motion, "object": action.obj,
            "narrated_object": action.narrated_obj, "narration": rec.narration, "t_narration": rec.t_narration,
            "t_start": action.t_start, "t_end": action.t_end, **action_trajectory(v, action), "failures": failures,
        })
        details = {
            "static_object_narration": f"narration names '{action.narrated_obj}', the hand moves '{action.obj}'",
            "abrupt_camera_motion": f"head jerk at t={action.abrupt[0]:.3f} s" if action.abrupt else "",
            "textureless_view": "washed-out frames from 25% of the action to its end",
        }
        for kind in action.failures:
            rows["failures"].append({"dataset": dataset, "video_id": rec.video_id, "clip_id": cid, "annotation_key": rec.annotation_key,
                                     "kind": kind, "detail": details[kind], "t_start": action.t_start, "t_end": action.t_end})
        if rec.malformed:
            rows["failures"].append({"dataset": dataset, "video_id": rec.video_id, "clip_id": cid, "annotation_key": rec.annotation_key,
                                     "kind": "malformed_annotation", "detail": rec.malformed, "t_start": None, "t_end": None})
    return {name: pa.Table.from_pylist(rows[name], schema=TABLES[name]) for name in TABLES}


def write(out: Path, dataset: str, videos: list[RenderedVideo], records: list[AnnotationRecord]) -> dict[str, Path]:
    folder = out / "ground_truth" / dataset
    folder.mkdir(parents=True, exist_ok=True)
    paths = {}
    for name, table in tables(dataset, videos, records).items():
        paths[name] = folder / f"{name}.parquet"
        pq.write_table(table, paths[name])
    return paths
