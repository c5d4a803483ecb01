"""Camera geometry shared by the stages: pinhole lifting and projection, depth lookup, rigid transforms, quaternions.

Conventions: OpenCV camera axes (x right, y down, z forward), metres, pixel (0, 0) centred at 0.0; rigid transforms
are 4x4 matrices `a_from_b` mapping points of frame b into frame a; quaternions are (x, y, z, w).
"""
from __future__ import annotations

import numpy as np

from tasks.extract.clip import Intrinsics


def backproject(uv: np.ndarray, z: np.ndarray, k: Intrinsics) -> np.ndarray:
    """Pixels (N, 2) with depths (N,) -> camera points (N, 3): X = z * K^-1 [u, v, 1]."""
    x = (uv[:, 0] - k.cx) / k.fx * z
    y = (uv[:, 1] - k.cy) / k.fy * z
    return np.stack([x, y, z], axis=1)


def project(points: np.ndarray, k: Intrinsics) -> np.ndarray:
    """Camera points (N, 3) -> pixels (N, 2): u = fx x / z + cx, v = fy y / z + cy."""
    z = points[:, 2]
    return np.stack([k.fx * points[:, 0] / z + k.cx, k.fy * points[:, 1] / z + k.cy], axis=1)


def sample_depth(depth: np.ndarray, uv: np.ndarray, max_relative_step: float = 0.05) -> np.ndarray:
    """Bilinear depth at sub-pixel positions (N, 2); NaN outside the image, where a neighbour is unknown, or across
    a depth discontinuity (neighbours differing by more than `max_relative_step` of the nearest), because blending
    an object's depth with the table behind it yields a point on neither."""
    height, width = depth.shape
    u, v = uv[:, 0], uv[:, 1]
    inside = (u >= 0) & (v >= 0) & (u <= width - 1) & (v <= height - 1)
    u0 = np.clip(np.floor(u).astype(int), 0, width - 2)
    v0 = np.clip(np.floor(v).astype(int), 0, height - 2)
    du, dv = np.clip(u - u0, 0, 1), np.clip(v - v0, 0, 1)
    corners = np.stack([depth[v0, u0], depth[v0, u0 + 1], depth[v0 + 1, u0], depth[v0 + 1, u0 + 1]], axis=1)
    weights = np.stack([(1 - du) * (1 - dv), du * (1 - dv), (1 - du) * dv, du * dv], axis=1)
    with np.errstate(invalid="ignore"):
        known = np.all(np.isfinite(corners) & (corners > 0), axis=1)
        smooth = (corners.max(axis=1) - corners.min(axis=1)) <= max_relative_step * corners.min(axis=1)
        z = np.sum(corners * weights, axis=1)
    return np.where(inside & known & smooth, z, np.nan)


def transform_points(a_from_b: np.ndarray, points: np.ndarray) -> np.ndarray:
    return points @ a_from_b[:3, :3].T + a_from_b[:3, 3]


def rigid(rotation: np.ndarray, translation: np.ndarray) -> np.ndarray:
    out = np.eye(4)
    out[:3, :3], out[:3, 3] = rotation, translation
    return out


def rotation_angle_deg(rotation: np.ndarray) -> float:
    """Geodesic angle of a rotation matrix: acos((trace - 1) / 2)."""
    return float(np.degrees(np.arccos(np.clip((np.trace(rotation) - 1.0) / 2.0, -1.0, 1.0))))


def quaternion_xyzw_to_matrix(quaternions) -> np.ndarray:
    """(..., 4) quaternions (x, y, z, w), normalized here -> (..., 3, 3) rotation matrices."""
    q = np.asarray(quaternions, dtype=np.float64)
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    x, y, z, w = np.moveaxis(q, -1, 0)
    return np.stack([
        np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
        np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
        np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1)], -2)


def quaternion_xyzw(rotation: np.ndarray) -> np.ndarray:
    """Rotation matrix -> unit quaternion (x, y, z, w) with w >= 0 (Shepperd's method: branch on the largest of
    w, x, y, z so the square root is never taken of a small number)."""
    r = rotation
    trace = np.trace(r)
    if trace > max(r[0, 0], r[1, 1], r[2, 2]):
        s = 2.0 * np.sqrt(1.0 + trace)
        q = np.array([(r[2, 1] - r[1, 2]) / s, (r[0, 2] - r[2, 0]) / s, (r[1, 0] - r[0, 1]) / s, s / 4.0])
    elif r[0, 0] >= r[1, 1] and r[0, 0] >= r[2, 2]:
        s = 2.0 * np.sqrt(1.0 + r[0, 0] - r[1, 1] - r[2, 2])
        q = np.array([s / 4.0, (r[0, 1] + r[1, 0]) / s, (r[0, 2] + r[2, 0]) / s, (r[2, 1] - r[1, 2]) / s])
    elif r[1, 1] >= r[2, 2]:
        s = 2.0 * np.sqrt(1.0 + r[1, 1] - r[0, 0] - r[2, 2])
        q = np.array([(r[0, 1] + r[1, 0]) / s, s / 4.0, (r[1, 2] + r[2, 1]) / s, (r[0, 2] - r[2, 0]) / s])
    else:
        s = 2.0 * np.sqrt(1.0 + r[2, 2] - r[0, 0] - r[1, 1])
        q = np.array([(r[0, 2] + r[2, 0]) / s, (r[1, 2] + r[2, 1]) / s, s / 4.0, (r[1, 0] - r[0, 1]) / s])
    q /= np.linalg.norm(q)
    return q if q[3] >= 0 else -q


def rotation_from_axis_angle(axis: np.ndarray, angle_rad: float) -> np.ndarray:
    """Rodrigues: R = I + sin(a) [k]x + (1 - cos(a)) [k]x^2."""
    k = np.asarray(axis, dtype=np.float64)
    k = k / np.linalg.norm(k)
    kx = np.array([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]])
    return np.eye(3) + np.sin(angle_rad) * kx + (1.0 - np.cos(angle_rad)) * kx @ kx
