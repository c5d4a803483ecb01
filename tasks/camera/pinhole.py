"""Pinhole geometry of undistorted frames: the intrinsics, lifting pixels with depth to camera points, projecting
them back, and looking up depth at sub-pixel positions.

Conventions: OpenCV camera axes (x right, y down, z forward), metres, pixel (0, 0) centred at 0.0.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Intrinsics:
    """Pinhole intrinsics of the (already undistorted) frames, pixels; pixel (0, 0) is centred at 0.0."""

    fx: float
    fy: float
    cx: float
    cy: float

    def matrix(self) -> np.ndarray:
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])


def backproject(uv: np.ndarray, z: np.ndarray, k: Intrinsics) -> np.ndarray:
    """Pixels (N, 2) with depths (N,) -> camera points (N, 3): X = z * K^-1 [u, v, 1]."""
    x = (uv[:, 0] - k.cx) / k.fx * z
    y = (uv[:, 1] - k.cy) / k.fy * z
    return np.stack([x, y, z], axis=1)


def project(points: np.ndarray, k: Intrinsics) -> np.ndarray:
    """Camera points (N, 3) -> pixels (N, 2): u = fx x / z + cx, v = fy y / z + cy."""
    z = points[:, 2]
    return np.stack([k.fx * points[:, 0] / z + k.cx, k.fy * points[:, 1] / z + k.cy], axis=1)


def pixel_depth(depth: np.ndarray, uv: np.ndarray) -> np.ndarray:
    """The depth of whole pixels uv (N, 2), each its own, NaN where unknown. Where `sample_depth` gives one at a whole
    pixel it is this; it gives none next to a depth step, which a sliver of an object one or two pixels wide is
    everywhere."""
    iu, iv = np.round(uv[:, 0]).astype(int), np.round(uv[:, 1]).astype(int)
    z = depth[iv, iu].astype(np.float64)
    return np.where(np.isfinite(z) & (z > 0), z, np.nan)


def sample_depth(depth: np.ndarray, uv: np.ndarray, max_relative_step: float = 0.05) -> np.ndarray:
    """Bilinear depth at sub-pixel positions (N, 2); NaN outside the image, where a neighbour is unknown, or across
    a depth discontinuity (neighbours differing by more than `max_relative_step` of the nearest), because blending
    an object's depth with the table behind it yields a point on neither. A stack of depth images (T, H, W) takes
    positions (T, N, 2): frame t's points on frame t, in one pass."""
    height, width = depth.shape[-2:]
    u, v = uv[..., 0], uv[..., 1]
    inside = (u >= 0) & (v >= 0) & (u <= width - 1) & (v <= height - 1)
    u0 = np.clip(np.floor(u).astype(int), 0, width - 2)
    v0 = np.clip(np.floor(v).astype(int), 0, height - 2)
    du, dv = np.clip(u - u0, 0, 1), np.clip(v - v0, 0, 1)
    frame = () if depth.ndim == 2 else (np.arange(len(depth))[:, None],)  # each point's own frame
    c00, c01 = depth[(*frame, v0, u0)], depth[(*frame, v0, u0 + 1)]
    c10, c11 = depth[(*frame, v0 + 1, u0)], depth[(*frame, v0 + 1, u0 + 1)]
    # the four corners as separate arrays, not stacked: a quarter of the time on whole images, the same values
    with np.errstate(invalid="ignore"):
        low = np.minimum(np.minimum(c00, c01), np.minimum(c10, c11))  # NaN when any corner is
        high = np.maximum(np.maximum(c00, c01), np.maximum(c10, c11))
        known = np.isfinite(low) & np.isfinite(high) & (low > 0)
        smooth = (high - low) <= max_relative_step * low
        z = (1 - du) * (1 - dv) * c00 + du * (1 - dv) * c01 + (1 - du) * dv * c10 + du * dv * c11
    return np.where(inside & known & smooth, z, np.nan)
