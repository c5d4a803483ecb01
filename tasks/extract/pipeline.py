"""EgoScaler stages 2-4 for one clip: depth and segmentation, point tracking, camera-motion removal, rigid fit.

An adapter decodes a clip's window into a `ClipInput`, builds the backends once, and calls
`extract(clip, backends).row()`; an `ExtractionError` means the clip cannot be extracted, and
`failed_row(clip, error, backends)` is what to record instead.
"""
from __future__ import annotations

import time
from contextlib import contextmanager
from dataclasses import dataclass

import cv2
import numpy as np

from tasks.extract.backends import Backends
from tasks.extract.clip import ClipInput
from tasks.extract.errors import EmptyMaskError, RotationFitError, TooFewTrackedPointsError
from tasks.extract.geometry import backproject, quaternion_xyzw, sample_depth, transform_points
from tasks.extract.rotate import robust_kabsch
from tasks.extract.track import Tracks, grid_points

EXTRACTOR_VERSION = "egolake-egoscaler/0.1"


@dataclass
class Extraction:
    clip: ClipInput
    backend_names: dict[str, str]
    start_mask: np.ndarray  # (H, W) bool
    positions: np.ndarray  # (T, 3) start-frame camera, metres
    rotations: np.ndarray  # (T, 3, 3) relative to the start frame
    object_track_2d: np.ndarray  # (T, 2)
    background_track_2d: np.ndarray  # (T, 2)
    tracked_points: np.ndarray  # (T,) object points used by the rigid fit
    registration_fitness: np.ndarray  # (T,), NaN where the backend does not register
    registration_rmse: np.ndarray  # (T,)
    start_from_camera: np.ndarray  # (T, 4, 4)
    timings: dict[str, float]  # seconds per stage

    def row(self) -> dict:
        """A silver `trajectories` row (schemas/tables.py)."""
        def optional(values):
            return [None if not np.isfinite(v) else float(v) for v in values]

        return {
            "clip_id": self.clip.clip_id, "dataset": self.clip.dataset, "status": "ok", "error": None,
            "timestamps": self.clip.timestamps.tolist(),
            "positions": self.positions.tolist(),
            "quaternions": [quaternion_xyzw(r).tolist() for r in self.rotations],
            "object_track_2d": self.object_track_2d.tolist(),
            "background_track_2d": self.background_track_2d.tolist(),
            "diagnostics": {"tracked_points": [int(n) for n in self.tracked_points],
                            "registration_fitness": optional(self.registration_fitness),
                            "registration_rmse": optional(self.registration_rmse)},
            "extractor_version": EXTRACTOR_VERSION,
            "backends": self.backend_names,
        }


def failed_row(clip: ClipInput, error: Exception, backends: Backends) -> dict:
    """The `trajectories` row recording why a clip could not be extracted."""
    return {"clip_id": clip.clip_id, "dataset": clip.dataset, "status": "failed",
            "error": f"{type(error).__name__}: {error}", "timestamps": None, "positions": None, "quaternions": None,
            "object_track_2d": None, "background_track_2d": None, "diagnostics": None,
            "extractor_version": EXTRACTOR_VERSION, "backends": backends.names()}


@contextmanager
def _timed(timings: dict[str, float], stage: str):
    start = time.perf_counter()
    yield
    timings[stage] = timings.get(stage, 0.0) + time.perf_counter() - start


def _disk(radius_px: int) -> np.ndarray:
    return cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * radius_px + 1, 2 * radius_px + 1))


def mean_track(tracks: Tracks) -> np.ndarray:
    """Image-plane mean position per frame, (T, 2), integrated from the mean displacement of the points visible in
    both of each pair of frames: a plain per-frame mean jumps whenever a point is lost, which BGTS would read as
    motion. Equals the plain mean when no point is lost."""
    track = np.zeros((len(tracks.uv), 2))
    track[0] = tracks.uv[0].mean(axis=0)
    for t in range(1, len(tracks.uv)):
        both = tracks.visible[t] & tracks.visible[t - 1]
        step = (tracks.uv[t, both] - tracks.uv[t - 1, both]).mean(axis=0) if both.any() else np.zeros(2)
        track[t] = track[t - 1] + step
    return track


def background_regions(depth: np.ndarray, start_mask: np.ndarray, object_tracks: Tracks,
                       margin_px: int, hand_masks: np.ndarray | None = None) -> np.ndarray:
    """(T, H, W) static-pixel masks for registration: everything with depth except the object, taken as the start
    mask on frame 0 and the convex hull of the visible object tracks later, and except the hands where the clip
    marks them, all grown by `margin_px`. (Without hand masks colored ICP's correspondence radius, the fitness
    floor and the tracked-point check bound the hand's effect.)"""
    regions = np.isfinite(depth) & (depth > 0)
    kernel = _disk(margin_px)
    for t in range(len(depth)):
        occupied = start_mask.astype(np.uint8) if t == 0 else np.zeros(depth.shape[1:], np.uint8)
        points = object_tracks.uv[t, object_tracks.visible[t]]
        if len(points) >= 3:
            cv2.fillConvexPoly(occupied, cv2.convexHull(points.round().astype(np.int32)), 1)
        if hand_masks is not None:
            occupied |= hand_masks[t].astype(np.uint8)
        regions[t] &= cv2.dilate(occupied, kernel) == 0
    return regions


def surface_centroid(mask: np.ndarray, depth: np.ndarray, clip: ClipInput) -> np.ndarray | None:
    """Centroid of the start mask's pixels lifted with their own depth: the material point the trajectory follows
    (the visible surface's centroid; the tracked points, sampled on an eroded mask to keep off the silhouette,
    would pull it towards the object's interior faces). Depths far from the mask's median (a pixel of the table
    behind a mislabelled edge) are left out."""
    v, u = np.nonzero(mask)
    z = depth[v, u].astype(np.float64)
    known = np.isfinite(z) & (z > 0)
    if known.sum() < 3:
        return None
    v, u, z = v[known], u[known], z[known]
    median = np.median(z)
    spread = 1.4826 * np.median(np.abs(z - median))
    near = np.abs(z - median) <= 3.0 * spread + 0.02
    return backproject(np.stack([u[near], v[near]], axis=1).astype(np.float64), z[near], clip.intrinsics).mean(axis=0)


def object_points(mask: np.ndarray, depth0: np.ndarray, p) -> np.ndarray:
    """Start-frame object points to track, (N, 2): a grid on the mask eroded by `mask_erosion_px` (points keep off
    the silhouette, where depth mixes object and table and KLT windows straddle the edge), eroding less on small
    or hand-occluded masks until `min_sampled_points` with valid depth remain (else the most found)."""
    best = np.zeros((0, 2))
    for radius in range(p.mask_erosion_px, -1, -1):
        region = cv2.erode(mask.astype(np.uint8), _disk(radius)) > 0 if radius else mask
        uv = grid_points(region, p.max_object_points)
        uv = uv[np.isfinite(sample_depth(depth0, uv))]
        if len(uv) >= p.min_sampled_points:
            return uv
        best = uv if len(uv) > len(best) else best
    return best


def extract(clip: ClipInput, backends: Backends) -> Extraction:
    """Stages 2-4 for one clip; raises an ExtractionError subclass when the clip cannot be extracted."""
    p = backends.config.pipeline
    timings: dict[str, float] = {}
    with _timed(timings, "depth"):
        depth = backends.depth.estimate(clip)

    with _timed(timings, "segment"):
        mask = np.asarray(backends.segmenter.segment(clip, depth), dtype=bool)
        if mask.sum() < p.min_mask_pixels:
            raise EmptyMaskError(f"clip {clip.clip_id}: start-frame mask of '{clip.object_name}' has {int(mask.sum())}"
                                 f" pixels, fewer than {p.min_mask_pixels}")

    with _timed(timings, "track"):
        object_uv = object_points(mask, depth[0], p)
        occupied = mask | (clip.hand_masks[0] if clip.hand_masks is not None else False)
        background_region = cv2.dilate(occupied.astype(np.uint8), _disk(p.background_margin_px)) == 0
        background_uv = grid_points(background_region, p.max_background_points)
        background_uv = background_uv[np.isfinite(sample_depth(depth[0], background_uv))]
        if len(object_uv) < p.min_object_points:
            raise EmptyMaskError(f"clip {clip.clip_id}: only {len(object_uv)} start-frame object points with valid "
                                 f"depth, fewer than {p.min_object_points}")
        if len(background_uv) < p.min_background_points:
            raise TooFewTrackedPointsError(f"clip {clip.clip_id}: only {len(background_uv)} background points with "
                                           f"valid depth on the start frame, fewer than {p.min_background_points}")
        tracks = backends.tracker.track(clip.frames, np.concatenate([object_uv, background_uv]))
        object_tracks = tracks.select(slice(0, len(object_uv)))
        background_tracks = tracks.select(slice(len(object_uv), None))
        # Depth at every tracked object point; a point counts in frame t if tracked and its depth is usable.
        object_z = np.stack([sample_depth(depth[t], object_tracks.uv[t]) for t in range(clip.num_frames)])
        usable = object_tracks.visible & np.isfinite(object_z)
        needed = max(p.min_object_points, int(np.ceil(p.min_kept_fraction * len(object_uv))))
        worst = int(np.argmin(usable.sum(axis=1)))
        if usable[worst].sum() < needed:
            raise TooFewTrackedPointsError(f"clip {clip.clip_id}: frame {worst} keeps {int(usable[worst].sum())} of "
                                           f"{len(object_uv)} object points, fewer than {needed}")
        background_kept = background_tracks.visible.sum(axis=1)
        if background_kept.min() < p.min_background_points:
            worst = int(np.argmin(background_kept))
            raise TooFewTrackedPointsError(f"clip {clip.clip_id}: frame {worst} keeps {int(background_kept[worst])} "
                                           f"background points, fewer than {p.min_background_points}")

    with _timed(timings, "register"):
        static = background_regions(depth, mask, object_tracks, p.background_margin_px, clip.hand_masks)
        motion = backends.camera_motion.estimate(clip, depth, static, background_tracks)

    with _timed(timings, "rotate"):
        start_points = backproject(object_uv, object_z[0], clip.intrinsics)
        start_centroid = surface_centroid(mask, depth[0], clip)
        if start_centroid is None:
            start_centroid = start_points.mean(axis=0)
        positions = np.tile(start_centroid, (clip.num_frames, 1))
        rotations = np.tile(np.eye(3), (clip.num_frames, 1, 1))
        drifted = np.zeros(len(object_uv), dtype=bool)
        for t in range(1, clip.num_frames):
            # A point the rigid fit rejected once has slid off the object (onto the hand, across a textureless
            # patch): it stays out of later fits, like a track KLT lost.
            used = usable[t] & ~drifted
            current = transform_points(motion.start_from_camera[t],
                                       backproject(object_tracks.uv[t, used], object_z[t, used], clip.intrinsics))
            fit = robust_kabsch(start_points[used], current, p.rotation_inlier_m, seed=t)
            if fit.inliers.sum() < max(p.min_object_points, p.min_inlier_fraction * used.sum()):
                raise RotationFitError(f"clip {clip.clip_id}: frame {t}: rigid fit explains {int(fit.inliers.sum())}"
                                       f" of {int(used.sum())} object points within {p.rotation_inlier_m} m")
            rotations[t] = fit.rotation
            drifted[np.nonzero(used)[0][~fit.inliers]] = True
            # The start surface centroid moved by the fitted motion: the same material point in every frame, even
            # when some points are lost or rejected (the centroid of the surviving points would wander across the
            # object).
            positions[t] = fit.apply(start_centroid[None])[0]

    return Extraction(
        clip=clip, backend_names=backends.names(), start_mask=mask, positions=positions, rotations=rotations,
        object_track_2d=mean_track(object_tracks), background_track_2d=mean_track(background_tracks),
        tracked_points=usable.sum(axis=1), registration_fitness=motion.fitness, registration_rmse=motion.rmse,
        start_from_camera=motion.start_from_camera, timings=timings)
