"""Stage 4: the object's rigid motion relative to the start frame, by Kabsch SVD over tracked 3D correspondences.

The original fits all correspondences with no outlier rejection; a few mistracked points (a point sliding onto the
hand or the background) then tilt the whole rotation, so here a RANSAC over minimal 3-point samples picks the
inliers and the final rotation is the Kabsch fit of those inliers alone.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np


def kabsch(source: np.ndarray, target: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Least-squares rotation R and translation t (no scale) with target ~= R source + t, for (N, 3) arrays.

    Centre both sets, H = sum (s_i - s_mean)(q_i - q_mean)^T = U S V^T, R = V diag(1, 1, d) U^T with
    d = sign(det(V U^T)) so that a reflection is never returned; t = q_mean - R s_mean.
    """
    source_mean, target_mean = source.mean(axis=0), target.mean(axis=0)
    h = (source - source_mean).T @ (target - target_mean)
    u, _, vt = np.linalg.svd(h)
    d = np.sign(np.linalg.det(vt.T @ u.T)) or 1.0
    rotation = vt.T @ np.diag([1.0, 1.0, d]) @ u.T
    return rotation, target_mean - rotation @ source_mean


@dataclass(frozen=True)
class RobustFit:
    rotation: np.ndarray
    translation: np.ndarray
    inliers: np.ndarray  # (N,) bool

    def apply(self, points: np.ndarray) -> np.ndarray:
        return points @ self.rotation.T + self.translation


def robust_kabsch(source: np.ndarray, target: np.ndarray, inlier_distance_m: float, iterations: int = 200,
                  seed: int = 0) -> RobustFit:
    """Kabsch fit that ignores outliers: RANSAC on random 3-point subsets scores each hypothesis by the number of
    residuals ||R s + t - q|| under `inlier_distance_m`; the best consensus set is refitted, and its inliers
    recomputed, until it stops changing."""
    count = len(source)
    if count < 3:
        raise ValueError(f"robust_kabsch needs at least 3 correspondences, got {count}")
    rng = np.random.default_rng(seed)
    best = np.ones(count, dtype=bool)
    best_count, needed, done = -1, iterations, 0
    while done < min(needed, iterations):
        sample = rng.choice(count, size=3, replace=False)
        rotation, translation = kabsch(source[sample], target[sample])
        inliers = np.linalg.norm(source @ rotation.T + translation - target, axis=1) < inlier_distance_m
        if inliers.sum() > best_count:
            best, best_count = inliers, int(inliers.sum())
            # Adaptive stop: enough samples that one was all-inlier with 99.9% probability, w = inlier ratio.
            inlier_ratio = best_count / count
            needed = int(np.ceil(np.log(1e-3) / np.log(np.clip(1.0 - inlier_ratio**3, 1e-12, 1.0 - 1e-12))))
        done += 1
    if best_count < 3:
        best = np.ones(count, dtype=bool)
    for _ in range(10):
        rotation, translation = kabsch(source[best], target[best])
        refreshed = np.linalg.norm(source @ rotation.T + translation - target, axis=1) < inlier_distance_m
        if refreshed.sum() < 3 or np.array_equal(refreshed, best):
            break
        best = refreshed
    else:
        rotation, translation = kabsch(source[best], target[best])
    return RobustFit(rotation, translation, best)


def second_consensus(source: np.ndarray, target: np.ndarray, fit: RobustFit, inlier_distance_m: float,
                     min_inliers: float, seed: int = 0) -> RobustFit | None:
    """The rigid fit that the correspondences `fit` rejected make among themselves (its inliers over all of them),
    or None where they are too few or agree on no motion (under `min_inliers` inliers): a group of tracks that went
    wrong together (slid along a thin or uniform object) is rigid in itself, and can outnumber the right ones."""
    rest = np.nonzero(~fit.inliers)[0]
    if len(rest) < max(3, min_inliers):
        return None
    other = robust_kabsch(source[rest], target[rest], inlier_distance_m, seed=seed)
    if other.inliers.sum() < min_inliers:
        return None
    inliers = np.zeros(len(source), dtype=bool)
    inliers[rest[other.inliers]] = True
    return RobustFit(other.rotation, other.translation, inliers)
