"""Fisheye624 frames -> a pinhole view, by remapping (cv2.remap with maps built once per camera).

The target pinhole keeps the source size and the original EgoScaler's focal-to-width ratio (605.343 px for
1408 px Aria frames), so the usable centre of the fisheye is kept at a resolution close to the source's.
"""
from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import cv2
import numpy as np

from tasks.camera import fisheye624

EGOSCALER_FOCAL_RATIO = 605.343 / 1408.0


@dataclass(frozen=True)
class Pinhole:
    fx: float
    fy: float
    cx: float
    cy: float
    width: int
    height: int


def target_pinhole(width: int, height: int) -> Pinhole:
    f = EGOSCALER_FOCAL_RATIO * width
    return Pinhole(f, f, (width - 1) / 2.0, (height - 1) / 2.0, width, height)


@lru_cache(maxsize=16)
def _maps(params: tuple[float, ...], width: int, height: int) -> tuple[np.ndarray, np.ndarray, Pinhole]:
    pin = target_pinhole(width, height)
    u, v = np.meshgrid(np.arange(width, dtype=np.float64), np.arange(height, dtype=np.float64))
    rays = np.stack([(u - pin.cx) / pin.fx, (v - pin.cy) / pin.fy, np.ones_like(u)], axis=-1).reshape(-1, 3)
    uv = fisheye624.project(rays, np.asarray(params)).reshape(height, width, 2).astype(np.float32)
    return uv[..., 0].copy(), uv[..., 1].copy(), pin


class Undistorter:
    """Maps frames, depth and label images of one fisheye camera to its target pinhole."""

    def __init__(self, params, width: int, height: int):
        self.map_x, self.map_y, self.pinhole = _maps(tuple(float(p) for p in params), width, height)

    def rgb(self, frame: np.ndarray) -> np.ndarray:
        return cv2.remap(frame, self.map_x, self.map_y, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT)

    def nearest(self, image: np.ndarray) -> np.ndarray:
        """Depth and labels: no interpolation across edges (it would invent depths and labels)."""
        return cv2.remap(image, self.map_x, self.map_y, cv2.INTER_NEAREST, borderMode=cv2.BORDER_CONSTANT)
