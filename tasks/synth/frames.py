"""Render one planned video: MP4 colour, 16-bit depth PNGs, 8-bit instance-mask PNGs, and per-frame truth.

Formats (documented in docs/synthetic-corpus.md):
- depth: `<stem>_depth/<frame:06d>.png`, uint16, z-depth along the optical axis in millimetres (0 = no depth);
- masks: `<stem>_masks/<frame:06d>.png`, uint8 instance ids (0 background, 1..N the video's objects in the order
  of `<stem>_masks/instances.json`, 255 the hand).
"""
from __future__ import annotations

import json
from dataclasses import dataclass, field
from fractions import Fraction
from pathlib import Path

import cv2
import numpy as np

from tasks.adapters.base import HAND_ID
from tasks.scene.tabletop import HAND_BODY, HEAD_BODY, HEAD_CAMERA, SceneConfig, scene_xml
from tasks.scene.assets import body_name
from tasks.synth.geometry import mat_to_quat
from tasks.synth.motion import Motion
from tasks.synth.plan import VideoPlan


@dataclass
class FrameTruth:
    """Per-frame ground truth of one video, in world coordinates (MuJoCo world: z up, metres)."""

    times: list[float] = field(default_factory=list)
    camera_pos: list[np.ndarray] = field(default_factory=list)
    camera_rot: list[np.ndarray] = field(default_factory=list)  # columns: camera x right, y down, z forward
    object_pos: dict[str, list[np.ndarray]] = field(default_factory=dict)
    object_rot: dict[str, list[np.ndarray]] = field(default_factory=dict)
    visible_pixels: dict[str, list[int]] = field(default_factory=dict)
    visible_centroid_local: dict[str, list[np.ndarray | None]] = field(default_factory=dict)


def mask_instances(objects: tuple[str, ...]) -> dict[int, str]:
    ids = {0: "background", HAND_ID: "hand"}
    ids.update({i + 1: name for i, name in enumerate(objects)})
    return ids


def _washout(rgb: np.ndarray) -> np.ndarray:
    """A textureless view: defocus and glare leave a flat, bright image with almost no trackable texture."""
    blurred = cv2.GaussianBlur(rgb, (0, 0), sigmaX=7).astype(np.float32)
    mean = blurred.mean(axis=(0, 1), keepdims=True)
    return np.clip(mean + 0.12 * (blurred - mean) + 70.0, 0, 255).astype(np.uint8)


def textureless_intervals(plan: VideoPlan) -> list[tuple[float, float]]:
    return [
        (a.t_start + 0.25 * (a.t_end - a.t_start), a.t_end)
        for a in plan.actions
        if "textureless_view" in a.failures
    ]


def render_video(plan: VideoPlan, camera, video_path: Path, depth_dir: Path, mask_dir: Path, progress=None) -> FrameTruth:
    import av
    import mujoco

    from tasks.synth.render import FrameRenderer

    rw, rh = camera.render_size
    model = mujoco.MjModel.from_xml_string(scene_xml(SceneConfig(plan.objects, rw, rh, camera.render_fovy)))
    data = mujoco.MjData(model)
    renderer = FrameRenderer(model, rw, rh)
    motion = Motion(plan)
    cam_id = model.camera(HEAD_CAMERA).id
    head_mocap = model.body(HEAD_BODY).mocapid[0]
    hand_mocap = model.body(HAND_BODY).mocapid[0]
    qpos_adr = {n: model.jnt_qposadr[model.joint(f"{body_name(n)}_joint").id] for n in plan.objects}
    body_to_instance = np.zeros(model.nbody + 1, np.uint8)  # last slot: pixels with no geometry (-1)
    for i, n in enumerate(plan.objects):
        body_to_instance[model.body(body_name(n)).id] = i + 1
    body_to_instance[model.body(HAND_BODY).id] = HAND_ID
    washouts = textureless_intervals(plan)

    video_path.parent.mkdir(parents=True, exist_ok=True)
    depth_dir.mkdir(parents=True, exist_ok=True)
    mask_dir.mkdir(parents=True, exist_ok=True)
    (mask_dir / "instances.json").write_text(json.dumps({str(k): v for k, v in mask_instances(plan.objects).items()}, indent=1))
    truth = FrameTruth(
        object_pos={n: [] for n in plan.objects}, object_rot={n: [] for n in plan.objects},
        visible_pixels={n: [] for n in plan.objects}, visible_centroid_local={n: [] for n in plan.objects},
    )
    n_frames = int(np.floor(plan.duration * plan.fps))
    pixel_rays = camera.pixel_rays()

    container = av.open(str(video_path), "w", format="mp4")
    # fixed encoder settings and one thread: identical input frames give identical files
    stream = container.add_stream("libx264", rate=Fraction(plan.fps).limit_denominator(1000),
                                  options={"crf": "18", "preset": "veryfast", "threads": "1"})
    stream.width, stream.height, stream.pix_fmt = camera.width, camera.height, "yuv420p"
    try:
        for k in range(n_frames):
            t = k / plan.fps
            cam_pos, cam_rot = motion.camera_pose(t)
            data.mocap_pos[head_mocap] = cam_pos
            # MuJoCo cameras look down their -z with y up: undo the OpenCV axis flip
            data.mocap_quat[head_mocap] = mat_to_quat(cam_rot @ np.diag([1.0, -1.0, -1.0]))
            hand_pos, hand_rot = motion.hand_pose(t)
            data.mocap_pos[hand_mocap] = hand_pos
            data.mocap_quat[hand_mocap] = mat_to_quat(hand_rot)
            poses = motion.object_poses(t)
            for n, (p, r) in poses.items():
                data.qpos[qpos_adr[n]:qpos_adr[n] + 3] = p
                data.qpos[qpos_adr[n] + 3:qpos_adr[n] + 7] = mat_to_quat(r)
            mujoco.mj_forward(model, data)
            rgb, depth, body_ids = camera.to_output(*renderer.render(data, cam_id))
            mask = body_to_instance[body_ids]
            if any(a <= t <= b for a, b in washouts):
                rgb = _washout(rgb)

            frame = av.VideoFrame.from_ndarray(np.ascontiguousarray(rgb), format="rgb24")
            for packet in stream.encode(frame):
                container.mux(packet)
            depth_mm = np.clip(np.rint(depth * 1000.0), 0, 65535).astype(np.uint16)
            cv2.imwrite(str(depth_dir / f"{k:06d}.png"), depth_mm)
            cv2.imwrite(str(mask_dir / f"{k:06d}.png"), mask)

            truth.times.append(t)
            truth.camera_pos.append(cam_pos)
            truth.camera_rot.append(cam_rot)
            for i, n in enumerate(plan.objects):
                p, r = poses[n]
                truth.object_pos[n].append(np.asarray(p, dtype=np.float64))
                truth.object_rot[n].append(np.asarray(r, dtype=np.float64))
                sel = (mask == i + 1) & (depth > 0)
                count = int(sel.sum())
                truth.visible_pixels[n].append(count)
                if count == 0:
                    truth.visible_centroid_local[n].append(None)
                    continue
                # centroid of the visible surface, from the exact (unquantised) depth, in the object's own frame
                pts_cam = pixel_rays[sel] * depth[sel][:, None].astype(np.float64)
                world = cam_pos + pts_cam.mean(axis=0) @ cam_rot.T
                truth.visible_centroid_local[n].append(r.T @ (world - p))
            if progress is not None:
                progress()
        for packet in stream.encode():
            container.mux(packet)
    finally:
        container.close()
        renderer.close()
    return truth
