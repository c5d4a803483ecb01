"""Small rotation helpers. Internal quaternions are MuJoCo's (w, x, y, z); GT tables store (x, y, z, w)."""
from __future__ import annotations

import numpy as np

from tasks.geometry import quaternion_xyzw


def mat_to_quat(m: np.ndarray) -> np.ndarray:
    """Rotation matrix to MuJoCo's (w, x, y, z), w >= 0."""
    return np.roll(quaternion_xyzw(np.asarray(m, dtype=np.float64)), 1)


def axis_angle(axis, angle: float) -> np.ndarray:
    """Rotation matrix about a unit axis (Rodrigues)."""
    a = np.asarray(axis, dtype=np.float64)
    a = a / np.linalg.norm(a)
    k = np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])
    return np.eye(3) + np.sin(angle) * k + (1 - np.cos(angle)) * (k @ k)


def rot_z(angle: float) -> np.ndarray:
    return axis_angle((0, 0, 1), angle)


def wxyz_to_xyzw(q: np.ndarray) -> np.ndarray:
    return np.asarray(q)[..., [1, 2, 3, 0]]


def min_jerk(s: np.ndarray | float) -> np.ndarray | float:
    """Minimum-jerk time scaling on [0, 1]: the velocity profile of human reaching movements."""
    s = np.clip(s, 0.0, 1.0)
    return s * s * s * (10 - 15 * s + 6 * s * s)


# OpenCV camera axes (x right, y down, z forward) from MuJoCo/OpenGL camera axes (x right, y up, z backward)
CV_FROM_GL = np.diag([1.0, -1.0, -1.0])
