"""Stage 2b: point tracking. Points are sampled on the start frame (on the object mask and on the background) and
followed through the window; a track is lost for good at its first unreliable step."""
from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np


@dataclass(frozen=True)
class Tracks:
    uv: np.ndarray  # (T, N, 2) float64 pixel positions; meaningless where not visible
    visible: np.ndarray  # (T, N) bool; a tracker's output is visible at frame 0, a re-seeded set from its seed on

    def select(self, columns) -> "Tracks":
        return Tracks(self.uv[:, columns], self.visible[:, columns])


def grid_points(region: np.ndarray, max_points: int, min_step: int = 1, min_points: int = 0) -> np.ndarray:
    """Pixel positions (N, 2) as (u, v) on a regular grid inside a boolean region, the grid step chosen so that
    at most about `max_points` land inside (a grid spreads points evenly, so the centroid is the region's), and no
    finer than `min_step` unless that leaves fewer than about `min_points`."""
    area = int(region.sum())
    if area == 0:
        return np.zeros((0, 2))
    step = max(int(np.ceil(np.sqrt(area / max_points))), min_step)
    if min_points:
        step = min(step, max(1, int(np.sqrt(area / min_points))))
    height, width = region.shape
    v, u = np.mgrid[step // 2:height:step, step // 2:width:step]
    keep = region[v, u]
    return np.stack([u[keep], v[keep]], axis=1).astype(np.float64)


def to_gray(frames: np.ndarray) -> list[np.ndarray]:
    return [cv2.cvtColor(frame, cv2.COLOR_RGB2GRAY) for frame in frames]


@dataclass(frozen=True)
class KLTParams:
    # On small objects a window reaching past the silhouette takes in the static background, and the track lags the
    # object: the rotation is under-estimated. 15 -> 9 px took an untuned 512 px corpus's rotation median from 2.6
    # to 2.4 degrees and its estimated / true angle from 0.93 to 0.96, at a third of the tracking time
    # (docs/extraction.md).
    window_px: int = 9
    pyramid_levels: int = 3
    forward_backward_max_px: float = 1.0  # a step whose backward track misses its start by more is unreliable
    iterations: int = 30


class KLTTracker:
    """OpenCV pyramidal Lucas-Kanade, frame to frame, with a forward-backward check at every step: track t -> t+1,
    track the result back to t, and keep the point only if it returns within `forward_backward_max_px`."""

    name = "klt"

    def __init__(self, params: KLTParams = KLTParams()):
        self.params = params

    def track(self, frames: np.ndarray, points: np.ndarray) -> Tracks:
        num_frames, count = len(frames), len(points)
        uv = np.zeros((num_frames, count, 2))
        visible = np.zeros((num_frames, count), dtype=bool)
        uv[0], visible[0] = points, True
        if count == 0:
            return Tracks(uv, visible)

        p = self.params
        lk = dict(winSize=(p.window_px, p.window_px), maxLevel=p.pyramid_levels,
                  criteria=(cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, p.iterations, 0.01))
        gray = to_gray(frames)
        height, width = gray[0].shape
        for t in range(1, num_frames):
            alive = np.nonzero(visible[t - 1])[0]
            uv[t] = uv[t - 1]
            if len(alive) == 0:
                continue
            rows, columns, offset = self._neighbourhood(uv[t - 1, alive], height, width)
            before, after = gray[t - 1][rows, columns], gray[t][rows, columns]
            previous = (uv[t - 1, alive] - offset).astype(np.float32).reshape(-1, 1, 2)
            forward, status_f, _ = cv2.calcOpticalFlowPyrLK(before, after, previous, None, **lk)
            backward, status_b, _ = cv2.calcOpticalFlowPyrLK(after, before, forward, None, **lk)
            round_trip = np.linalg.norm(backward.reshape(-1, 2) - previous.reshape(-1, 2), axis=1)
            forward = forward.reshape(-1, 2) + offset
            inside = (forward[:, 0] >= 0) & (forward[:, 1] >= 0) & (forward[:, 0] <= width - 1) & (
                forward[:, 1] <= height - 1)
            ok = status_f.ravel().astype(bool) & status_b.ravel().astype(bool) & inside & (
                round_trip < p.forward_backward_max_px)
            uv[t, alive] = forward
            visible[t, alive] = ok
        return Tracks(uv, visible)

    def _neighbourhood(self, points: np.ndarray, height: int, width: int):
        """The part of the frame a step can reach from `points`: their bounding box grown by the farthest a window
        can move through the pyramid (window x 2^levels), its corner on the coarsest level's pixel grid so that
        the cropped pyramids hold the same pixels as the whole frame's. Each call builds its pyramids over this
        crop only: an object's points need a small part of the frame."""
        cell = 2 ** self.params.pyramid_levels
        reach = self.params.window_px * cell
        left, top = (np.floor(points.min(axis=0)).astype(int) - reach) // cell * cell
        right, bottom = np.ceil(points.max(axis=0)).astype(int) + reach
        left, top = max(left, 0), max(top, 0)
        return slice(top, min(bottom + 1, height)), slice(left, min(right + 1, width)), np.array([left, top])
