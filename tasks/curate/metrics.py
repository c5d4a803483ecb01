"""The curation math of the paper ("Data Curation Methods", "Action Representation"), on plain arrays.

Conventions (DESIGN.md): positions (T, 3) in the start-frame camera, quaternions (T, 4) as x, y, z, w relative to
the start frame, 2D tracks (T, 2) in pixels.
"""
from __future__ import annotations

import numpy as np


def travel_distance(positions: np.ndarray) -> float:
    """D = sum_t ||p_{t+1} - p_t||: long for registration failures, whose jumps add path length."""
    p = np.asarray(positions, dtype=np.float64).reshape(-1, 3)
    return float(np.linalg.norm(np.diff(p, axis=0), axis=1).sum())


def bgts(object_track: np.ndarray, background_track: np.ndarray) -> float:
    """Background track similarity: mean over steps of cos(u_t, b_t), u_t = o_{t+1} - o_t, b_t = q_{t+1} - q_t.

    High when the 'object' moves in the image like the background does, i.e. it only moves because the camera
    does (a static object named by the narration, or a mis-detection). A step where either displacement is zero
    contributes 0. With fewer than two frames there is no step and BGTS is 0.
    """
    o = np.asarray(object_track, dtype=np.float64).reshape(-1, 2)
    q = np.asarray(background_track, dtype=np.float64).reshape(-1, 2)
    if len(o) != len(q):
        raise ValueError(f"object track has {len(o)} frames, background track {len(q)}")
    if len(o) < 2:
        return 0.0
    u, b = np.diff(o, axis=0), np.diff(q, axis=0)
    norms = np.linalg.norm(u, axis=1) * np.linalg.norm(b, axis=1)
    cos = np.divide((u * b).sum(axis=1), norms, out=np.zeros(len(u)), where=norms > 0)
    return float(cos.mean())


def smooth_translations(positions: np.ndarray, window: int = 5) -> np.ndarray:
    """Centred moving average whose window shrinks symmetrically at the ends (1 frame at the first and last frame,
    3 frames at the second and second-to-last for the default 5), so the start pose stays the origin."""
    p = np.asarray(positions, dtype=np.float64).reshape(-1, 3)
    half = window // 2
    n = len(p)
    csum = np.vstack([np.zeros((1, 3)), np.cumsum(p, axis=0)])
    t = np.arange(n)
    radius = np.minimum(half, np.minimum(t, n - 1 - t))
    lo, hi = t - radius, t + radius + 1
    return (csum[hi] - csum[lo]) / (hi - lo)[:, None]


def rot6d(rotations: np.ndarray) -> np.ndarray:
    """First two columns of each R, column-major: [R00, R10, R20, R01, R11, R21]."""
    r = np.asarray(rotations, dtype=np.float64).reshape(-1, 3, 3)
    return np.concatenate([r[:, :, 0], r[:, :, 1]], axis=1)


def states(positions: np.ndarray, rotation_6d: np.ndarray) -> np.ndarray:
    """tau_t = [x, y, z, rot6D(R_t)] (T, 9)."""
    return np.concatenate([np.asarray(positions).reshape(-1, 3), np.asarray(rotation_6d).reshape(-1, 6)], axis=1)


def actions(state: np.ndarray) -> np.ndarray:
    """a_t = tau_{t+1} - tau_t (T, 9). The last frame has no successor: its action is zero (hold still), so that
    every frame of an exported episode carries an action."""
    s = np.asarray(state, dtype=np.float64).reshape(-1, 9)
    return np.vstack([np.diff(s, axis=0), np.zeros((min(len(s), 1), 9))])
