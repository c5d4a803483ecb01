"""What every layout writer shares: the rendered-video record, annotation records, and Aria/MPS side files."""
from __future__ import annotations

import json
import uuid
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd

from tasks.camera import fisheye624
from tasks.geometry import quaternion_xyzw_to_matrix
from tasks.synth.cameras import ARIA_RGB_PARAMS_2880, ARIA_T_DEVICE_RGB
from tasks.synth.frames import FrameTruth
from tasks.synth.geometry import mat_to_quat
from tasks.synth.motion import Motion
from tasks.synth.plan import VideoPlan


@dataclass
class RenderedVideo:
    video_id: str
    plan: VideoPlan
    camera: object  # PinholeCamera | FisheyeCamera
    video_path: Path  # relative to the dataset root
    depth_dir: Path
    mask_dir: Path
    truth: FrameTruth | None = None
    device_offset_ns: int | None = None  # Aria device clock at video time 0
    extra: dict = field(default_factory=dict)  # layout-specific names (take name, participant, ...)

    @property
    def num_frames(self) -> int:
        return len(self.truth.times) if self.truth else 0


@dataclass
class AnnotationRecord:
    """One annotation row as written, with the key the lake adapter will derive its clip_id from."""

    video_id: str
    annotation_key: str
    action_index: int
    narration: str | None
    t_narration: float | None  # seconds on the video clock
    malformed: str | None = None  # which field was damaged, and how


def uid(rng: np.random.Generator) -> str:
    return str(uuid.UUID(bytes=rng.bytes(16), version=4))


def device_time_ns(video: RenderedVideo, t: float | np.ndarray) -> np.ndarray:
    return video.device_offset_ns + np.rint(np.asarray(t) * 1e9).astype(np.int64)


def write_time_csv(path: Path, video: RenderedVideo) -> None:
    """vrs_to_mp4's per-frame time map: `mp4_time_ns, relative_vrs_device_time_ns, vrs_device_time_ns`."""
    mp4_ns = np.rint(np.asarray(video.truth.times) * 1e9).astype(np.int64)
    dev = device_time_ns(video, video.truth.times)
    pd.DataFrame({"mp4_time_ns": mp4_ns, "relative_vrs_device_time_ns": dev - dev[0], "vrs_device_time_ns": dev}).to_csv(path, index=False)


def _t_device_camera() -> np.ndarray:
    w, (x, y, z) = ARIA_T_DEVICE_RGB["UnitQuaternion"]
    t = np.eye(4)
    t[:3, :3] = quaternion_xyzw_to_matrix([x, y, z, w])
    t[:3, 3] = ARIA_T_DEVICE_RGB["Translation"]
    return t


def camera_calibration_json() -> dict:
    """The camera-rgb entry as Aria calibration JSON carries it: sensor (VRS) orientation, 15 Fisheye624 params at
    the full 2880x2880 sensor whatever size the video is, as in real files: readers must rescale to the frames."""
    return {
        "Calibrated": True,
        "Projection": {"Params": [float(v) for v in ARIA_RGB_PARAMS_2880], "Description": "see FisheyeRadTanThinPrism.h",
                       "Name": "FisheyeRadTanThinPrism"},
        "T_Device_Camera": ARIA_T_DEVICE_RGB,
        "SerialNumber": "0450577b730401974401100000000000",
        "Label": "camera-rgb",
    }


def device_poses(video: RenderedVideo, times: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """World-from-device poses: the MP4 (upright) camera turned into the sensor frame, then out of the device."""
    motion = Motion(video.plan)
    t_dc = _t_device_camera()
    t_cd = np.linalg.inv(t_dc)
    pos, rot = [], []
    for t in times:
        p, r_upright = motion.camera_pose(float(t))
        t_ws = np.eye(4)
        t_ws[:3, :3] = r_upright @ fisheye624.R_SENSOR_UPRIGHT.T
        t_ws[:3, 3] = p
        t_wd = t_ws @ t_cd
        pos.append(t_wd[:3, 3])
        rot.append(t_wd[:3, :3])
    return np.array(pos), np.array(rot)


TRAJECTORY_COLUMNS = [
    "graph_uid", "tracking_timestamp_us", "utc_timestamp_ns", "tx_world_device", "ty_world_device", "tz_world_device",
    "qx_world_device", "qy_world_device", "qz_world_device", "qw_world_device", "device_linear_velocity_x_device",
    "device_linear_velocity_y_device", "device_linear_velocity_z_device", "angular_velocity_x_device",
    "angular_velocity_y_device", "angular_velocity_z_device", "gravity_x_world", "gravity_y_world", "gravity_z_world",
    "quality_score", "geo_available", "tx_ecef_device", "ty_ecef_device", "tz_ecef_device", "qx_ecef_device",
    "qy_ecef_device", "qz_ecef_device", "qw_ecef_device",
]
UTC_OFFSET_NS = 1_686_767_072_800_000_000  # a fixed wall-clock epoch for the synthetic devices


def write_closed_loop_trajectory(path: Path, video: RenderedVideo, rate_hz: float, rng: np.random.Generator) -> None:
    """MPS closed-loop trajectory (same columns as the real file) sampled from the continuous head motion."""
    n = int(np.floor(video.plan.duration * rate_hz))
    times = np.arange(n) / rate_hz
    pos, rot = device_poses(video, times)
    quats = np.array([mat_to_quat(r) for r in rot])  # w, x, y, z
    dt = 1.0 / rate_hz
    vel_world = np.gradient(pos, dt, axis=0)
    vel_device = np.einsum("nji,nj->ni", rot, vel_world)
    omega = np.zeros((n, 3))
    for i in range(n - 1):  # body rates from consecutive orientations (small-angle log map)
        d = rot[i].T @ rot[i + 1]
        omega[i] = np.array([d[2, 1] - d[1, 2], d[0, 2] - d[2, 0], d[1, 0] - d[0, 1]]) / (2 * dt)
    if n > 1:
        omega[-1] = omega[-2]
    dev_ns = device_time_ns(video, times)
    zeros = np.zeros(n)
    frame = pd.DataFrame({
        "graph_uid": uid(rng), "tracking_timestamp_us": dev_ns // 1000, "utc_timestamp_ns": dev_ns + UTC_OFFSET_NS,
        "tx_world_device": pos[:, 0], "ty_world_device": pos[:, 1], "tz_world_device": pos[:, 2],
        "qx_world_device": quats[:, 1], "qy_world_device": quats[:, 2], "qz_world_device": quats[:, 3], "qw_world_device": quats[:, 0],
        "device_linear_velocity_x_device": vel_device[:, 0], "device_linear_velocity_y_device": vel_device[:, 1],
        "device_linear_velocity_z_device": vel_device[:, 2], "angular_velocity_x_device": omega[:, 0],
        "angular_velocity_y_device": omega[:, 1], "angular_velocity_z_device": omega[:, 2],
        "gravity_x_world": zeros, "gravity_y_world": zeros, "gravity_z_world": zeros - 9.81, "quality_score": 1.0,
        "geo_available": 0, "tx_ecef_device": zeros, "ty_ecef_device": zeros, "tz_ecef_device": zeros,
        "qx_ecef_device": zeros, "qy_ecef_device": zeros, "qz_ecef_device": zeros, "qw_ecef_device": zeros + 1.0,
    }, columns=TRAJECTORY_COLUMNS)
    path.parent.mkdir(parents=True, exist_ok=True)
    frame.to_csv(path, index=False, float_format="%.9f")


def write_online_calibration(path: Path, video: RenderedVideo) -> None:
    """MPS online calibration: one JSON per line, about one a second (the camera model does not drift here)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    lines = []
    for t in np.arange(0.0, video.plan.duration, 1.0):
        dev = int(device_time_ns(video, t))
        lines.append(json.dumps({
            "utc_timestamp_ns": dev + UTC_OFFSET_NS, "tracking_timestamp_us": dev // 1000,
            "ImuCalibrations": [], "CameraCalibrations": [camera_calibration_json()],
        }))
    path.write_text("\n".join(lines) + "\n")
