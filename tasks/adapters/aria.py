"""Project Aria side files shared by Ego-Exo4D, HD-EPIC and Nymeria: the camera-rgb calibration (MPS
`online_calibration.jsonl`), vrs_to_mp4 time maps, and MPS closed-loop trajectories.

Calibrations describe the sensor image; the MP4 exports are that image rotated 90 degrees clockwise, so the
camera model is rotated to the MP4 orientation here, once, and everything downstream works on upright frames.
"""
from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from egolake.errors import InputError
from tasks.adapters import vrs as vrs_recording
from tasks.adapters.base import Camera, StreamInfo, VideoSource, probe_video, require_inside
from tasks.camera import fisheye624
from tasks.geometry import quaternion_xyzw_to_matrix

RGB_LABEL = "camera-rgb"
# The JSON of an Aria calibration carries no image size: projectaria-tools' `mps.read_online_calibration` gives
# camera-rgb of a Gen1 device its full sensor size, 2880x2880, whatever resolution the recording's RGB stream had
# (1408 for most), and the parameters of real files are at that scale (f ~ 1220 px, centre ~ 1460 px).
MPS_RGB_SIZE = 2880
POSE_COLUMNS = ["tracking_timestamp_us", "tx_world_device", "ty_world_device", "tz_world_device",
                "qx_world_device", "qy_world_device", "qz_world_device", "qw_world_device"]


@dataclass(frozen=True)
class RgbCalibration:
    """camera-rgb as a calibration describes it: sensor orientation, on a `size` x `size` image."""

    params: tuple[float, ...]  # 15 Fisheye624 parameters
    size: int
    t_device_camera: np.ndarray  # 4x4, of the sensor camera
    source: str  # the file it was read from, for messages


def read_mps_rgb_calibration(path: Path) -> RgbCalibration:
    """camera-rgb of the first line of an MPS online_calibration.jsonl (the camera model does not drift enough
    within a take to matter at our scale). InputError naming the file, the line and the field otherwise."""
    try:
        with open(path) as fh:
            first = fh.readline()
        record = json.loads(first)
    except FileNotFoundError as exc:
        raise InputError(path, None, None, "Aria calibration file not found") from exc
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise InputError(path, "line 1", None, f"invalid JSON: {getattr(exc, 'msg', exc)}") from exc
    if not isinstance(record, dict):
        raise InputError(path, "line 1", None, f"expected a JSON object, got {type(record).__name__}")
    cameras = record.get("CameraCalibrations")
    cams = [c for c in cameras if isinstance(c, dict) and c.get("Label") == RGB_LABEL] \
        if isinstance(cameras, list) else []
    if not cams:
        raise InputError(path, "line 1", "CameraCalibrations", f"no '{RGB_LABEL}' entry")
    cam = cams[0]
    projection = cam.get("Projection") if isinstance(cam.get("Projection"), dict) else {}
    params = projection.get("Params")
    if projection.get("Name") != "FisheyeRadTanThinPrism" or not isinstance(params, list) or len(params) != 15:
        raise InputError(path, "line 1", f"CameraCalibrations[{RGB_LABEL}].Projection",
                         "expected FisheyeRadTanThinPrism with 15 params")
    if not all(isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) for v in params):
        raise InputError(path, "line 1", f"CameraCalibrations[{RGB_LABEL}].Projection.Params",
                         f"expected 15 finite numbers, got {params!r}")
    t = cam.get("T_Device_Camera") or {}
    try:
        w, (x, y, z) = t["UnitQuaternion"]
        t_dc = np.eye(4)
        t_dc[:3, :3] = quaternion_xyzw_to_matrix([x, y, z, w])
        t_dc[:3, 3] = t["Translation"]
    except (KeyError, TypeError, ValueError) as exc:
        raise InputError(path, "line 1", f"CameraCalibrations[{RGB_LABEL}].T_Device_Camera",
                         "expected Translation and UnitQuaternion [w, [x, y, z]]") from exc
    return RgbCalibration(tuple(float(v) for v in params), MPS_RGB_SIZE, t_dc, str(path))


def upright_camera(calibration: RgbCalibration, width: int, height: int, video: Path) -> Camera:
    """The camera of the decoded frames: the calibration rescaled to their size, then turned to the MP4 (upright)
    orientation, as projectaria-tools' `rescale` + `rotate_camera_calib_cw90deg` do."""
    if width != height or width <= 0:
        raise InputError(video, None, None, f"Aria RGB frames are square, these are {width}x{height}")
    sensor = fisheye624.rescale_params(calibration.params, calibration.size, width)
    return Camera("fisheye624", width, width, tuple(float(v) for v in fisheye624.rotate_params_cw90(sensor, width)))


def stream_camera(read_calibration, stream: StreamInfo, video: Path
                  ) -> tuple[Camera | None, tuple | None, str | None, RgbCalibration | None]:
    """(camera of the decoded frames, T_device_camera as nested tuples, why the video's unit must fail, the
    calibration read) for an adapter's VideoSource; `read_calibration()` returns the RgbCalibration. A calibration
    that cannot be read is an unreadable input like a corrupt video: its unit fails with the error in the ledger,
    and rerun-failed retries it once the file is repaired (a reject would be final). An unreadable video has no
    frame size: no camera."""
    try:
        calibration = read_calibration()
        camera = None if stream.problem else upright_camera(calibration, stream.width, stream.height, video)
    except InputError as exc:
        return None, None, "; ".join(p for p in (stream.problem, str(exc)) if p), None
    return camera, tuple(map(tuple, calibration.t_device_camera)), stream.problem, calibration


ARIA_INPUTS = ("auto", "mp4", "vrs")


@dataclass
class AriaRgb:
    """The RGB input of one Aria recording as an adapter's VideoSource needs it."""

    path: Path  # the MP4 export or the VRS recording
    stream: StreamInfo
    camera: Camera | None
    t_device_camera: tuple | None  # 4x4 as nested tuples
    device_offset_ns: int | None  # device clock at video time 0
    problem: str | None  # why the unit of this video must fail (an unreadable video or calibration)
    calibration: RgbCalibration | None = None

    def extras(self) -> dict:
        """What VideoSource.extras records of the calibration: the file and the image size it describes."""
        c = self.calibration
        return {"calibration": None if c is None else {"source": c.source, "size": c.size}}


def open_rgb(root: Path, record: str, aria_input: str, mp4: Path, vrs: Path, mps_calibration: Path,
             time_map: Path | None) -> AriaRgb:
    """Choose and probe the RGB of one recording. `aria_input`: `mp4`, `vrs`, or `auto` (the MP4 export where it
    exists, being cheaper to decode, else the VRS). The camera comes from the MPS online calibration where the
    dataset ships one, else from the VRS's factory calibration; the device clock from the VRS's own timestamps, or
    for an MP4 from vrs_to_mp4's `time_map`. A chosen file that is missing raises InputError (the video's clips
    become rejects); one that cannot be read fails the video's unit (AriaRgb.problem)."""
    if aria_input not in ARIA_INPUTS:
        raise ValueError(f"aria_input {aria_input!r}: expected one of {', '.join(ARIA_INPUTS)}")
    use_vrs = aria_input == "vrs" or (aria_input == "auto" and not mp4.exists() and vrs.exists())
    factory = None
    if use_vrs:
        path = require_inside(root, vrs, record=record)
        if not path.exists():
            raise InputError(path, record, None, f"VRS recording not found (--aria-input {aria_input})")
        try:
            recording = vrs_recording.probe(path)
            stream, offset, factory = recording.stream, recording.first_device_ns, recording.calibration
        except InputError as exc:
            stream, offset = StreamInfo(problem=str(exc)), None
    else:
        path = require_inside(root, mp4, record=record)
        if not path.exists():
            raise InputError(path, record, None,
                             f"video file not found (--aria-input {aria_input}; --aria-input vrs reads {vrs.name})")
        stream = probe_video(path)
        offset = None if time_map is None else read_device_offset_ns(require_inside(root, time_map, record=record))

    def calibration() -> RgbCalibration:
        if mps_calibration.exists():
            return read_mps_rgb_calibration(require_inside(root, mps_calibration, record=record))
        recorded = factory if use_vrs else (
            vrs_recording.probe(require_inside(root, vrs, record=record)).calibration if vrs.exists() else None)
        if recorded is None:
            raise InputError(mps_calibration, record, None,
                             "no Aria calibration: neither this MPS file nor a VRS recording with one")
        return recorded

    camera, t_dc, problem, read = stream_camera(calibration, stream, path)
    return AriaRgb(path, stream, camera, t_dc, offset, problem, read)


def frame_device_ns(video: VideoSource, indices) -> np.ndarray:
    """Device-clock time of frames of the video: a VRS's own capture timestamps; for an MP4 export, the clock at
    its time 0 plus k / fps (vrs_to_mp4 writes frames at the nominal rate)."""
    indices = np.asarray(indices)
    if video.path.suffix == ".vrs":
        return vrs_recording.device_times_ns(video.path)[indices]
    return video.device_offset_ns + np.rint(indices / video.fps * 1e9).astype(np.int64)


def read_device_offset_ns(time_csv: Path) -> int:
    """Device clock at MP4 time 0, from vrs_to_mp4's `mp4_time_ns, relative_vrs_device_time_ns,
    vrs_device_time_ns` map (assumed affine with slope 1, as the export writes it)."""
    try:
        frame = pd.read_csv(time_csv, nrows=2)
        return int(frame["vrs_device_time_ns"].iloc[0] - frame["mp4_time_ns"].iloc[0])
    except FileNotFoundError as exc:
        raise InputError(time_csv, None, None, "vrs_to_mp4 time map not found") from exc
    except (KeyError, IndexError, ValueError) as exc:
        raise InputError(time_csv, "row 0", "vrs_device_time_ns", f"unreadable time map: {exc}") from exc


def world_from_camera(trajectory_csv: Path, device_times_ns: np.ndarray, t_device_camera: np.ndarray) -> np.ndarray:
    """(T, 4, 4) poses of the *upright* (MP4) camera at the given device times, interpolated from the MPS
    closed-loop trajectory (linear in translation, normalized-linear in quaternion: the trajectory is ~1 kHz)."""
    try:
        frame = pd.read_csv(trajectory_csv, usecols=POSE_COLUMNS)
    except FileNotFoundError as exc:
        raise InputError(trajectory_csv, None, None, "MPS closed-loop trajectory not found") from exc
    except ValueError as exc:
        raise InputError(trajectory_csv, None, None, f"missing trajectory columns: {exc}") from exc
    values = frame.to_numpy(np.float64)
    if not np.isfinite(values).all():
        row, col = map(int, np.argwhere(~np.isfinite(values))[0])
        raise InputError(trajectory_csv, f"row {row}", POSE_COLUMNS[col], f"{values[row, col]} is not a finite number")
    t_us = frame["tracking_timestamp_us"].to_numpy(np.float64)
    query = np.asarray(device_times_ns, dtype=np.float64) / 1000.0
    if len(t_us) < 2 or query.min() < t_us[0] - 1e3 or query.max() > t_us[-1] + 1e3:
        raise InputError(trajectory_csv, None, "tracking_timestamp_us", "trajectory does not cover the clip")
    pos = np.stack([np.interp(query, t_us, frame[c].to_numpy()) for c in POSE_COLUMNS[1:4]], axis=1)
    quat = frame[POSE_COLUMNS[4:8]].to_numpy(np.float64)  # x, y, z, w
    sign = np.sign(np.sum(quat[1:] * quat[:-1], axis=1))  # keep consecutive quaternions in one hemisphere
    quat[1:] *= np.cumprod(np.where(sign == 0, 1, sign))[:, None]
    q = np.stack([np.interp(query, t_us, quat[:, i]) for i in range(4)], axis=1)
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    upright = np.eye(4)
    upright[:3, :3] = fisheye624.R_SENSOR_UPRIGHT
    out = np.empty((len(query), 4, 4))
    for i, ((x, y, z, w), p) in enumerate(zip(q, pos)):
        t_wd = np.eye(4)
        t_wd[:3, :3] = quaternion_xyzw_to_matrix([x, y, z, w])
        t_wd[:3, 3] = p
        out[i] = t_wd @ t_device_camera @ upright
    return out
