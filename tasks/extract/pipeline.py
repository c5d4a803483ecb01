"""EgoScaler stages 2-4 for one clip: depth and segmentation, point tracking, camera-motion removal, rigid fit.

An adapter decodes a clip's window into a `ClipInput`, builds the backends once, and calls
`extract(clip, backends).row()`; an `ExtractionError` means the clip cannot be extracted, and
`failed_row(clip, error, backends)` is what to record instead.
"""
from __future__ import annotations

import functools
import time
from collections.abc import Callable
from contextlib import contextmanager, suppress
from dataclasses import dataclass, replace

import cv2
import numpy as np

from tasks.camera.pinhole import backproject, pixel_depth, project, sample_depth
from tasks.errors import EmptyMaskError, RotationFitError, StartNotLinkedError, TooFewTrackedPointsError
from tasks.extract.action import Bounds, trim_clip
from tasks.extract.backends import Backends, PipelineParams
from tasks.extract.clip import ClipInput
from tasks.extract.photometric import PhotometricRefiner
from tasks.extract.rotate import RobustFit, robust_kabsch, second_consensus
from tasks.extract.segment import disk
from tasks.extract.surface import (Surface, SurfaceBridgeParams, SurfaceRefiner, bridge_by_surface, hand_surface,
                                   object_surface)
from tasks.extract.track import Tracks, grid_points
from tasks.geometry import quaternion_xyzw, rigid, transform_points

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


def mean_track(tracks: Tracks) -> np.ndarray:
    """Image-plane mean position per frame, (T, 2), integrated from the mean displacement of the points visible in
    both of each pair of frames: a plain per-frame mean jumps whenever a point is lost, which BGTS would read as
    motion. Equals the plain mean when no point is lost."""
    track = np.zeros((len(tracks.uv), 2))
    track[0] = tracks.uv[0, tracks.visible[0]].mean(axis=0)
    for t in range(1, len(tracks.uv)):
        both = tracks.visible[t] & tracks.visible[t - 1]
        step = (tracks.uv[t, both] - tracks.uv[t - 1, both]).mean(axis=0) if both.any() else np.zeros(2)
        track[t] = track[t - 1] + step
    return track


def background_regions(depth: np.ndarray, start_mask: np.ndarray, object_tracks: Tracks,
                       margin_px: int, hand_masks: np.ndarray | None = None,
                       object_masks: np.ndarray | None = None) -> np.ndarray:
    """(T, H, W) static-pixel masks for registration: everything with depth except the object, taken as the start
    mask on frame 0 and the convex hull of the visible object tracks later, and except the hands where the clip
    marks them, and except frame t's object mask where the clip has per-frame masks, all grown by `margin_px`.
    (Without hand masks colored ICP's correspondence radius, the fitness floor and the tracked-point check bound the
    hand's effect.)"""
    regions = np.isfinite(depth) & (depth > 0)
    kernel = disk(margin_px)
    for t in range(len(depth)):
        occupied = start_mask.astype(np.uint8) if t == 0 else np.zeros(depth.shape[1:], np.uint8)
        points = object_tracks.uv[t, object_tracks.visible[t]]
        if len(points) >= 3:
            cv2.fillConvexPoly(occupied, cv2.convexHull(points.round().astype(np.int32)), 1)
        if hand_masks is not None:
            occupied |= hand_masks[t].astype(np.uint8)
        if object_masks is not None:  # per-frame object masks (oracle): the object wherever the tracks are lost
            occupied |= object_masks[t].astype(np.uint8)
        regions[t] &= ~_grown(occupied, kernel, margin_px)
    return regions


def _grown(occupied: np.ndarray, kernel: np.ndarray, margin_px: int) -> np.ndarray:
    """cv2.dilate(occupied, kernel) > 0, dilating only the occupied pixels' bounding box grown by the margin (the
    object and hands cover a small part of the frame; the result is the same)."""
    grown = np.zeros(occupied.shape, dtype=bool)
    left, top, width, height = cv2.boundingRect(occupied)
    if width == 0:
        return grown
    rows = slice(max(top - margin_px, 0), top + height + margin_px)
    columns = slice(max(left - margin_px, 0), left + width + margin_px)
    grown[rows, columns] = cv2.dilate(occupied[rows, columns], kernel) > 0
    return grown


def reseeded(tracks: Tracks, clip: ClipInput, backends: Backends, depth: np.ndarray, static: np.ndarray) -> Tracks:
    """Background tracks that survive a head turn: when fewer than `reseed_fraction` of the last seeded set (or
    under twice `min_background_points`) remain at frame t + 1, a new set sampled on frame t's static region is
    tracked from t on, so that frames t and t + 1 share it. Columns of a later set are invisible before their seed
    frame: the pairs a camera-motion backend or `mean_track` compares are always two sightings of one point."""
    p = backends.config.pipeline
    uv, visible = [tracks.uv], [tracks.visible]
    seeded = tracks.visible.shape[1]
    for t in range(1, clip.num_frames - 1):
        alive = sum(int(v[t + 1].sum()) for v in visible)
        if alive >= max(2 * p.min_background_points, p.reseed_fraction * seeded):
            continue
        fresh = grid_points(static[t], p.max_background_points)
        fresh = fresh[np.isfinite(sample_depth(depth[t], fresh))]
        if len(fresh) <= alive:
            continue
        later = backends.tracker.track(clip.frames[t:], fresh)
        if later.visible[1].mean() < p.reseed_fraction:
            continue  # frame t + 1 itself is untrackable (blur, a washed-out view): re-seeding cannot help
        uv.append(np.concatenate([np.zeros((t, len(fresh), 2)), later.uv]))
        visible.append(np.concatenate([np.zeros((t, len(fresh)), dtype=bool), later.visible]))
        seeded = len(fresh)
    return Tracks(np.concatenate(uv, axis=1), np.concatenate(visible, axis=1))


def projected_background(uv0: np.ndarray, depth: np.ndarray, start_from_camera: np.ndarray, intrinsics,
                         tolerance_m: float) -> Tracks:
    """Background tracks where the camera motion is known ahead (dataset poses), without tracking: start-frame
    background points lifted by their depth, moved into each frame's camera and projected. A point is visible in
    frame t where it lands in the image in front of the camera and frame t's depth agrees with it (within
    `tolerance_m` + 2%), so that the hand or the object passing in front hides it as it would a tracked point."""
    points = backproject(uv0, sample_depth(depth[0], uv0), intrinsics)
    uv = np.zeros((len(depth), len(uv0), 2))
    z = np.zeros((len(depth), len(uv0)))
    for t in range(len(depth)):
        camera = transform_points(np.linalg.inv(start_from_camera[t]), points)
        z[t] = camera[:, 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            uv[t] = np.where((z[t] > 0)[:, None], project(camera, intrinsics), -1.0)
    return Tracks(uv, (z > 0) & depth_agrees(sample_depth(depth, uv), z, tolerance_m))


def depth_agrees(seen: np.ndarray, z: np.ndarray, tolerance_m: float) -> np.ndarray:
    """Whether the depth a frame shows at a point's pixel is the point's own depth z, within `tolerance_m` + 2% of z
    (False where the frame shows no depth): else something is in front of it, or it is behind what is seen."""
    with np.errstate(invalid="ignore"):
        return np.abs(seen - z) <= tolerance_m + 0.02 * z


def _check_background(tracks: Tracks, clip: ClipInput, p: PipelineParams) -> None:
    kept = tracks.visible.sum(axis=1)
    if kept.min() < p.min_background_points:
        worst = int(np.argmin(kept))
        raise TooFewTrackedPointsError(f"clip {clip.clip_id}: frame {worst} keeps {int(kept[worst])} background "
                                       f"points, fewer than {p.min_background_points}")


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
    the silhouette, where depth mixes object and table and KLT windows straddle the edge), its step at least
    `object_point_spacing_px` unless the mask is too small for `min_sampled_points` at that step, eroding less on
    small or hand-occluded masks until `min_sampled_points` with valid depth remain (else the most found). A point
    counts where `sample_depth` finds no depth step around it; where that leaves fewer than `min_object_points`, the
    mask is a sliver (an object one or two pixels wide in the hand), and every pixel of it with a depth of its own
    is a point (`pixel_depth`: the seed frames' depth of every point set)."""
    best = np.zeros((0, 2))
    for radius in range(p.mask_erosion_px, -1, -1):
        region = cv2.erode(mask.astype(np.uint8), disk(radius)) > 0 if radius else mask
        uv = grid_points(region, p.max_object_points, p.object_point_spacing_px, p.min_sampled_points)
        uv = uv[np.isfinite(sample_depth(depth0, uv))]
        if len(uv) >= p.min_sampled_points:
            return uv
        best = uv if len(uv) > len(best) else best
    if len(best) < p.min_object_points:
        v, u = np.nonzero(mask)
        sliver = np.stack([u, v], axis=1).astype(np.float64)
        sliver = sliver[np.isfinite(pixel_depth(depth0, sliver))]
        best = sliver if len(sliver) > len(best) else best
    return best


def _per_frame_masks(clip: ClipInput, backends: Backends) -> np.ndarray | None:
    """The clip's per-frame object masks where the segmenter is the oracle (the object's visible pixels in every
    frame); None for segmenters that give the start frame only (motion, grounded-sam)."""
    if backends.config.segmenter != "oracle" or clip.masks is None:
        return None
    return np.asarray(clip.masks, dtype=bool)


@dataclass
class _Chained:
    positions: np.ndarray
    rotations: np.ndarray
    track_2d: np.ndarray
    tracked_points: np.ndarray
    by_points: np.ndarray  # (T,) bool: frames fitted by tracked object points (not by a surface, nor interpolated)
    track_seconds: float


@dataclass
class _PointSet:
    """Object points seeded at frame `start` and tracked from there: 3D at the seed frame in start-camera
    coordinates, per later frame their 2D positions and whether they are usable."""
    start: int
    seed_points: np.ndarray  # (N, 3) start-camera coordinates at frame `start`
    uv: np.ndarray  # (T - start, N, 2)
    usable: np.ndarray  # (T - start, N)
    z: np.ndarray  # (T - start, N)
    drifted: np.ndarray  # (N,)


def _pixels_in_frame(points: np.ndarray, motion: np.ndarray, start_from_camera: np.ndarray, intrinsics,
                    shape: tuple[int, int]) -> tuple[np.ndarray, np.ndarray]:
    """Start-camera points moved by `motion` and seen from a frame whose camera is `start_from_camera`: the
    integer pixels (K, 2) of those that land in the image (height, width) in front of the camera, and their depths."""
    camera = transform_points(np.linalg.inv(start_from_camera) @ motion, points)
    uv = np.round(project(camera, intrinsics)).astype(int)
    height, width = shape
    inside = (uv[:, 0] >= 0) & (uv[:, 1] >= 0) & (uv[:, 0] < width) & (uv[:, 1] < height) & (camera[:, 2] > 0)
    return uv[inside], camera[inside, 2]


class _PredictedMasks:
    """Object masks of later frames for segmenters that give the start frame only: the start mask's surface moved
    by the object motion fitted so far, projected into frame t, kept where frame t's depth agrees with it (within
    `tolerance_m` + 2%) so that the hand closing over the object is not taken for it."""

    def __init__(self, clip: ClipInput, depth: np.ndarray, start_mask: np.ndarray, start_from_camera: np.ndarray,
                 tolerance_m: float):
        region = cv2.erode(start_mask.astype(np.uint8), disk(1)) > 0
        v, u = np.nonzero(region if region.sum() >= 3 else start_mask)
        z = depth[0][v, u].astype(np.float64)
        known = np.isfinite(z) & (z > 0)
        self.points = backproject(np.stack([u[known], v[known]], axis=1).astype(np.float64), z[known],
                                  clip.intrinsics)
        self.clip, self.depth, self.start_from_camera, self.tolerance_m = clip, depth, start_from_camera, tolerance_m
        self.masks = {0: np.asarray(start_mask, dtype=bool)}

    def set(self, t: int, motion: np.ndarray) -> None:
        """Frame t's mask from its fitted object motion (start-camera coordinates)."""
        height, width = self.depth.shape[1:]
        uv, z = _pixels_in_frame(self.points, motion, self.start_from_camera[t], self.clip.intrinsics, (height, width))
        seen = self.depth[t][uv[:, 1], uv[:, 0]]
        agree = depth_agrees(seen, z, self.tolerance_m)
        mask = np.zeros((height, width), np.uint8)
        mask[uv[agree, 1], uv[agree, 0]] = 1
        self.masks[t] = cv2.morphologyEx(mask, cv2.MORPH_CLOSE, disk(1)) > 0  # splatting leaves pinholes

    def __getitem__(self, t: int) -> np.ndarray:
        return self.masks[t]


@dataclass(frozen=True)
class _ChainFrames:
    """What every step of the chained fit reads: the clip, its depth, the camera motion, and the clip's own
    object masks grown by `mask_slack_px` (None where masks are predicted as the fit goes)."""
    clip: ClipInput
    depth: np.ndarray  # (T, H, W)
    start_from_camera: np.ndarray  # (T, 4, 4)
    grown_masks: np.ndarray | None  # (T, H, W) bool

    def on_mask(self, t: int, uv: np.ndarray) -> np.ndarray:
        """Whether points stay on frame t's object mask: known ahead only for the clip's own masks; predicted ones
        follow the fit, whose RANSAC rejects the points that left the object."""
        if self.grown_masks is None:
            return np.ones(len(uv), dtype=bool)
        iu = np.clip(np.round(uv[:, 0]).astype(int), 0, self.grown_masks.shape[2] - 1)
        iv = np.clip(np.round(uv[:, 1]).astype(int), 0, self.grown_masks.shape[1] - 1)
        return self.grown_masks[t, iv, iu]

    def start_points(self, t: int, uv: np.ndarray, z: np.ndarray) -> np.ndarray:
        """Frame t's pixels with their depths, lifted into start-camera coordinates."""
        return transform_points(self.start_from_camera[t], backproject(uv, z, self.clip.intrinsics))


def _point_set(frames: _ChainFrames, tracker, start: int, uv0: np.ndarray, timings: dict[str, float],
               tracks: Tracks | None = None, z: np.ndarray | None = None) -> _PointSet:
    """Points uv0 of frame `start` tracked to the clip's end (unless `tracks` already follows them, and `z` holds
    their depths)."""
    if tracks is None:
        with _timed(timings, "track"):
            tracks = tracker.track(frames.clip.frames[start:], uv0)
    if z is None:
        z = sample_depth(frames.depth[start:], tracks.uv)
        z[0] = pixel_depth(frames.depth[start], uv0)
    usable = tracks.visible & np.isfinite(z)
    for k in range(1, len(tracks.uv)):
        usable[k] &= frames.on_mask(start + k, tracks.uv[k])
    return _PointSet(start, frames.start_points(start, uv0, z[0]), tracks.uv, usable, z,
                     np.zeros(len(uv0), dtype=bool))


@dataclass(frozen=True)
class _TrackedFit:
    """A rigid fit seed frame -> frame t of tracked points, with the inlier correspondences it explains (start-camera
    coordinates), which score a refinement of it."""
    rotation: np.ndarray
    translation: np.ndarray
    inliers: np.ndarray  # (N,) bool over the correspondences given
    seed_inliers: np.ndarray  # (K, 3) at the seed frame
    current_inliers: np.ndarray  # (K, 3) at frame t


def _rigid_fit(frames: _ChainFrames, seed_points: np.ndarray, uv: np.ndarray, z: np.ndarray, t: int,
               p: PipelineParams, expected: Callable[[], np.ndarray] | None = None) -> _TrackedFit | None:
    """Rigid fit seed -> frame t of the given correspondences, or None when too few are explained. `expected` gives
    the step seed -> t (start-camera coordinates) at the object's last fitted velocity; where the correspondences
    split into two rigid groups, the one moving more as expected wins (`_as_expected`)."""
    needed = max(p.min_object_points, p.min_inlier_fraction * len(uv))
    if len(uv) < p.min_object_points:
        return None
    current = frames.start_points(t, uv, z)
    result = robust_kabsch(seed_points, current, p.rotation_inlier_m, seed=t)
    if result.inliers.sum() < needed:
        return None
    if expected is not None:
        result = _as_expected(seed_points, current, result, expected, p, needed, t)
    return _TrackedFit(result.rotation, result.translation, result.inliers, seed_points[result.inliers],
                       current[result.inliers])


def _as_expected(seed_points: np.ndarray, current: np.ndarray, fit: RobustFit, expected: Callable[[], np.ndarray],
                 p: PipelineParams, needed: float, t: int) -> RobustFit:
    """Of the largest consensus `fit` and the one its rejected points make (a fit itself: at least `needed`), the one
    that moves the seed points nearer to where the expected step puts them. Tracks that slid together along a thin
    or uniform object (a knife's blade in a fast hand turn) are rigid among themselves and can outnumber the right
    ones; the object does not change its velocity from one frame to the next by the length of such a slide."""
    other = second_consensus(seed_points, current, fit, p.rotation_inlier_m, needed, seed=t)
    if other is None:
        return fit
    where = transform_points(expected(), seed_points)
    def off(f: RobustFit) -> float:
        return float(np.linalg.norm(f.apply(seed_points) - where, axis=1).mean())
    return other if off(other) < off(fit) else fit


def _follow(frames: _ChainFrames, points: _PointSet, t: int, p: PipelineParams,
            expected: Callable[[], np.ndarray] | None):
    """(the fit of the point set's seed frame -> frame t or None, the points it used); the points the fit rejects
    are marked drifted, out of later fits. `expected`: the step seed frame -> t at the object's last fitted
    velocity (`_rigid_fit`)."""
    k = t - points.start
    used = points.usable[k] & ~points.drifted
    result = _rigid_fit(frames, points.seed_points[used], points.uv[k, used], points.z[k, used], t, p, expected)
    if result is not None:
        points.drifted[np.nonzero(used)[0][~result.inliers]] = True
    return result, int(used.sum())


def _bridge(frames: _ChainFrames, tracker, masks, last_good: int, t: int, p: PipelineParams,
            timings: dict[str, float]):
    """The fit last_good -> t of points sampled on the last fitted frame's mask and tracked straight to frame t,
    or None."""
    uv = object_points(masks[last_good], frames.depth[last_good], p)
    if len(uv) < p.min_object_points:
        return None
    with _timed(timings, "track"):
        pair = tracker.track(frames.clip.frames[[last_good, t]], uv)
    z0 = pixel_depth(frames.depth[last_good], uv)
    z1 = sample_depth(frames.depth[t], pair.uv[1])
    ok = pair.visible[1] & np.isfinite(z0) & np.isfinite(z1) & frames.on_mask(t, pair.uv[1])
    return _rigid_fit(frames, frames.start_points(last_good, uv[ok], z0[ok]), pair.uv[1, ok], z1[ok], t, p)


def _velocity_guess(motion: np.ndarray, fitted: np.ndarray, centre: np.ndarray, last_good: int, t: int) -> np.ndarray:
    """The motion last_good -> t (start-camera coordinates) at the object's last fitted velocity: its centre's shift
    and its turn about the centre per frame between the two latest fits, carried on for t - last_good frames."""
    from scipy.spatial.transform import Rotation

    earlier = np.nonzero(fitted[:last_good])[0]
    if not len(earlier):
        return np.eye(4)
    a, b = int(earlier[-1]), last_good
    step = (t - b) / (b - a)
    delta = motion[b] @ np.linalg.inv(motion[a])
    turn = Rotation.from_matrix(delta[:3, :3]).as_rotvec() * step
    c_a, c_b = transform_points(motion[a], centre[None])[0], transform_points(motion[b], centre[None])[0]
    rotation = Rotation.from_rotvec(turn).as_matrix()
    return rigid(rotation, c_b + step * (c_b - c_a) - rotation @ c_b)


def _expected_step(motion: np.ndarray, fitted: np.ndarray, centre: np.ndarray, last_good: int, seed: int,
                   t: int) -> np.ndarray:
    """The step seed frame -> t (start-camera coordinates) at the object's last fitted velocity."""
    return _velocity_guess(motion, fitted, centre, last_good, t) @ motion[last_good] @ np.linalg.inv(motion[seed])


def _surface_bridge(surface_at: Callable[[int], Surface], sources: tuple[int, ...], motion: np.ndarray,
                    fitted: np.ndarray, centre: np.ndarray, last_good: int, t: int, params: SurfaceBridgeParams,
                    object_points_paired: bool = True) -> _TrackedFit | None:
    """The fit last_good -> t by surfaces (tasks/extract/surface.py) where no tracked point links them: frame t's
    surface registered onto each source frame's in turn, from the guesses that the object was held still or kept its
    velocity since last_good (and moved by the visible surface's centroid, which the registration adds). The first
    source that fits wins; registering onto an early frame keeps a run of bridged frames from adding up their
    errors, onto last_good's covers what that frame did not show. `object_points_paired` False: the paired points
    are not the object's (the hand that holds it), so the frame counts no tracked object points."""
    steps = (np.eye(4), _velocity_guess(motion, fitted, centre, last_good, t))
    target = surface_at(t)
    for s in dict.fromkeys(sources):
        fit = bridge_by_surface(surface_at(s), target,
                                [g @ motion[last_good] @ np.linalg.inv(motion[s]) for g in steps], params)
        if fit is not None:
            step = fit.transform @ motion[s] @ np.linalg.inv(motion[last_good])
            paired = np.full(len(fit.source_paired) if object_points_paired else 0, True)
            return _TrackedFit(step[:3, :3], step[:3, 3], paired,
                               transform_points(motion[last_good] @ np.linalg.inv(motion[s]), fit.source_paired),
                               fit.target_paired)
    return None


def _in_hand(frames: _ChainFrames, start_points: np.ndarray, motion: np.ndarray, fitted: np.ndarray,
             centre: np.ndarray, last_good: int, t: int, within_m: float) -> bool:
    """Whether the object is in the hand at frame t: most of its tracked start points, moved to where the object
    would be if held still or moving on at its last fitted velocity since last_good, project onto frame t's hand
    pixels or within `within_m` of them (at the points' depth). The hand hides most of what it holds, and the sliver
    still in sight lies between or beside the fingers. (A tray that turned its seen face away is not in the hand,
    and the hand's turn would not carry it: its points land on itself.) The points, not the start surface: a sliver
    in sight has too few pixels for a surface."""
    hands = frames.clip.hand_masks[t]
    for step in (np.eye(4), _velocity_guess(motion, fitted, centre, last_good, t)):
        uv, z = _pixels_in_frame(start_points, step @ motion[last_good], frames.start_from_camera[t],
                                 frames.clip.intrinsics, hands.shape)
        if not len(uv):
            continue
        reach = int(np.ceil(frames.clip.intrinsics.fx * within_m / np.median(z)))
        near = cv2.dilate(hands.astype(np.uint8), disk(reach)) > 0 if reach > 0 else hands
        if near[uv[:, 1], uv[:, 0]].mean() > 0.5:
            return True
    return False


def _carrying_hand(fitted_hand: Callable[[int], Surface], frames: _ChainFrames, motion: np.ndarray,
                   fitted: np.ndarray, centre: np.ndarray, last_good: int,
                   params: SurfaceBridgeParams) -> Callable[[int], Surface]:
    """Frame k's hand around the object's place: a fitted frame's around its fit (`fitted_hand`, built once per
    frame), frame t's around where the object would be at its last fitted velocity."""
    def at(k: int) -> Surface:
        if fitted[k]:
            return fitted_hand(k)
        place = transform_points(_velocity_guess(motion, fitted, centre, last_good, k) @ motion[last_good],
                                 centre[None])[0]
        return hand_surface(frames.clip, frames.depth, k, frames.start_from_camera, place, params)
    return at


def _fill_gaps(positions: np.ndarray, rotations: np.ndarray, fitted: np.ndarray) -> None:
    """In place: each frame without a fit interpolated between the fits around it (position linear, rotation
    slerp), or holding the last fitted pose after the last fit."""
    from scipy.spatial.transform import Rotation, Slerp

    known = np.nonzero(fitted)[0]
    for t in np.nonzero(~fitted)[0]:
        before, after = known[known < t].max(), known[known > t]
        if len(after) == 0:
            positions[t], rotations[t] = positions[before], rotations[before]
            continue
        after = after.min()
        w = (t - before) / (after - before)
        positions[t] = (1 - w) * positions[before] + w * positions[after]
        slerp = Slerp([0.0, 1.0], Rotation.from_matrix(np.stack([rotations[before], rotations[after]])))
        rotations[t] = slerp([w]).as_matrix()[0]


def _projected_track(positions: np.ndarray, start_from_camera: np.ndarray, intrinsics) -> np.ndarray:
    """(T, 2): the material point projected into each frame (the tracked point sets change along the chain)."""
    camera_points = np.array([transform_points(np.linalg.inv(pose), position[None])[0]
                              for pose, position in zip(start_from_camera, positions)])
    return project(camera_points, intrinsics)


def _chained_fit(clip: ClipInput, backends: Backends, depth: np.ndarray, masks, object_uv: np.ndarray,
                 object_tracks: Tracks, object_z: np.ndarray, start_from_camera: np.ndarray,
                 start_centroid: np.ndarray) -> _Chained:
    """Occlusion-robust rigid fit over per-frame object masks: the clip's own (oracle), or `_PredictedMasks`.

    Differences from the start-mask path (and from the original, which drops a clip as soon as one frame keeps
    under half of the start points): the object motion is a chain of rigid fits. A point set seeded at frame s is
    followed by the tracker; frame t's fit maps its 3D points at s to those at t (both in start-camera coordinates
    through the camera motion), so the object's motion is M(t) = F_{s->t} M(s). When the set falls under
    `reseed_fraction` of its seeding size, a new set is sampled from frame t's mask and continues the chain; a point
    leaving frame t's mask (by `mask_slack_px`) counts as lost, since it went onto the hand that covers the object.
    Where the points on the clip's own masks split into two rigid groups, the group moving as the object last did
    wins, not the larger (`_as_expected`).
    When no fit is possible (the hand hides the object, every track is lost), each following frame is bridged
    directly to the last fitted frame: points sampled on that frame's mask, tracked over the two frames; failing
    that, by the object's visible surface registered onto the start frame's or the last fitted frame's
    (`surface_bridge`; with predicted masks, frame t's is predicted where the object would be held still). The
    frames still without a fit are interpolated (position linear, rotation slerp) and a trailing gap holds the last
    pose. A gap longer than `max_gap_frames` is fitted again with one more fallback:
    where the object is in the hand (`_in_hand`), the hand that carries it; the clip fails only when that gap stays too
    long. The material point convention is unchanged: position(t) is the start surface centroid moved by M(t)."""
    p, tracker, num_frames = backends.config.pipeline, backends.tracker, clip.num_frames
    predicted = isinstance(masks, _PredictedMasks)
    grown = None if predicted else np.asarray(masks, dtype=bool) if p.mask_slack_px == 0 else np.stack(
        [cv2.dilate(m.astype(np.uint8), disk(p.mask_slack_px)) > 0 for m in masks])
    frames = _ChainFrames(clip, depth, start_from_camera, grown)
    timings = {"track": 0.0}
    motion = np.tile(np.eye(4), (num_frames, 1, 1))  # object motion in start-camera coordinates, M(0) = I
    fitted = np.zeros(num_frames, dtype=bool)
    fitted[0] = True
    tracked = np.zeros(num_frames, dtype=int)
    tracked[0] = len(object_uv)
    by_points = np.zeros(num_frames, dtype=bool)
    surface_bridge = backends.config.surface_bridge
    # each frame's object surface is built once per mask (a predicted mask changes as the fit goes): the start
    # frame's is the source of every bridged frame
    surfaces: dict[int, Surface] = {}

    def surface_at(k: int) -> Surface:
        if k not in surfaces:
            surfaces[k] = object_surface(clip, depth, k, masks[k], start_from_camera, surface_bridge)
        return surfaces[k]

    def predict(k: int, fit: np.ndarray) -> None:
        """Frame k's predicted mask from the object motion `fit`."""
        masks.set(k, fit)
        surfaces.pop(k, None)
    # Where the object is in the hand that holds it, it moves with the hand: frame t's hand registered
    # onto the hand of the last frame the object's own points fitted (the hand was not there at the start), or of
    # the last fitted frame
    carry_hand = surface_bridge.hand_carry and clip.hand_masks is not None
    fitted_hand = functools.cache(lambda k: hand_surface(clip, depth, k, start_from_camera,
                                                         transform_points(motion[k], start_centroid[None])[0],
                                                         surface_bridge))
    anchor = 0
    refiner = SurfaceRefiner(clip, depth, masks[0], start_from_camera,
                             backends.config.surface_icp) if backends.config.surface_icp.enabled else None
    settings = backends.config.photometric
    photometric = PhotometricRefiner(clip, depth, masks[0], start_from_camera, settings) \
        if settings.enabled and (settings.predicted_masks or not predicted) else None
    current = _point_set(frames, tracker, 0, object_uv, timings, object_tracks, object_z)
    start_points = current.seed_points
    seeded_count = len(object_uv)
    last_good = 0
    # the hand carries the object only across a gap that would otherwise fail the clip (a short gap is interpolated
    # better than the hand's turn, acting over the hand-object distance, carries it): first where the hand hides most
    # of the object, then, where that still fails the clip, also where its sliver in sight lies beside the fingers
    reaches = tuple(dict.fromkeys((0.0, surface_bridge.held_within_m))) if carry_hand else ()
    carrying = 0  # how many of the reaches the gap has been fitted again with
    t = 1
    while t < num_frames:
        # with the clip's own masks every followed point lies on the object, so two rigid groups among them are
        # right and wrong tracks of it; with predicted ones the other group is as likely the hand that holds it
        expected = None if predicted else functools.partial(_expected_step, motion, fitted, start_centroid,
                                                            last_good, current.start, t)
        result, kept = _follow(frames, current, t, p, expected)
        base = current.start
        if result is None:
            # kept 0: the chain re-seeds on a bridged frame
            result, base, kept = _bridge(frames, tracker, masks, last_good, t, p, timings), last_good, 0
        by_points[t] = result is not None
        if result is None and surface_bridge.enabled:
            if predicted:  # frame t's object pixels where the object would be, held still since its last fit
                predict(t, motion[last_good])
            result = _surface_bridge(surface_at, (0, last_good), motion, fitted, start_centroid, last_good, t,
                                     surface_bridge)
            if result is None and carrying and _in_hand(frames, start_points, motion, fitted, start_centroid,
                                                        last_good, t, reaches[carrying - 1]):
                hand = _carrying_hand(fitted_hand, frames, motion, fitted, start_centroid, last_good, surface_bridge)
                result = _surface_bridge(hand, (anchor, last_good), motion, fitted, start_centroid, last_good, t,
                                         surface_bridge, object_points_paired=False)
        if result is None:
            if t - last_good > p.max_gap_frames:
                if carrying < len(reaches):
                    # nothing changed since last_good: the gap's frames are fitted again, now also by the hand
                    carrying, t = carrying + 1, last_good + 1
                    continue
                if last_good == 0:
                    raise StartNotLinkedError(
                        f"clip {clip.clip_id}: frames 1-{t} after its start frame at {clip.timestamps[0]:.2f} s "
                        f"(the last of its frames in sight tried): none fits to it, {t} frames, more than "
                        f"{p.max_gap_frames}")
                raise TooFewTrackedPointsError(
                    f"clip {clip.clip_id}: frames {last_good + 1}-{t}: too few object points for a rigid fit over "
                    f"{t - last_good} frames, more than {p.max_gap_frames}")
            t += 1
            continue
        motion[t] = rigid(result.rotation, result.translation) @ motion[base]
        if refiner is not None:
            if predicted:  # frame t's object pixels as the tracked fit predicts them
                predict(t, motion[t])
            # the fit's points where they were at the start frame: the seed frame's, moved back by the object
            tracked_start = transform_points(np.linalg.inv(motion[base]), result.seed_inliers)
            motion[t] = refiner.refine(t, masks[t], motion[t], tracked_start, result.current_inliers)
        if photometric is not None:
            if predicted:
                predict(t, motion[t])
            motion[t] = photometric.refine(t, masks[t], motion[t])
        tracked[t] = int(result.inliers.sum())
        fitted[t] = True
        last_good = t
        if tracked[t]:
            anchor, carrying = t, 0
        if predicted:
            predict(t, motion[t])
        if kept < max(p.min_object_points, p.reseed_fraction * seeded_count) and t < num_frames - 1:
            uv = object_points(masks[t], depth[t], p)
            if len(uv) >= p.min_object_points:
                current, seeded_count = _point_set(frames, tracker, t, uv, timings), len(uv)
        t += 1

    positions = np.array([transform_points(m, start_centroid[None])[0] for m in motion])
    rotations = motion[:, :3, :3].copy()
    _fill_gaps(positions, rotations, fitted)
    return _Chained(positions, rotations, _projected_track(positions, start_from_camera, clip.intrinsics), tracked,
                    by_points, timings["track"])


def _completed_by_tracking(clip: ClipInput, backends: Backends, depth: np.ndarray, mask: np.ndarray,
                           chained: _Chained, start_from_camera: np.ndarray,
                           start_centroid: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(start mask, positions): where the segmenter can grow its start region by the object's tracked motion
    (`MotionSegmenter.tracked_completion`), from the frames fitted by tracked points, the trajectory's material
    point becomes the grown region's surface centroid c'. The motion is the same, so position(t) moves by
    R(t) (c' - c). Otherwise both as they were."""
    complete = getattr(backends.segmenter, "tracked_completion", None)
    if complete is None:
        return mask, chained.positions
    motions = []
    for k in np.nonzero(chained.by_points)[0]:
        camera_from_start = np.linalg.inv(start_from_camera[k])
        object_motion = rigid(chained.rotations[k], chained.positions[k] - chained.rotations[k] @ start_centroid)
        motions.append((int(k), camera_from_start @ object_motion, camera_from_start))
    grown = complete(mask, clip, depth, motions)
    centroid = surface_centroid(grown, depth[0], clip)
    if centroid is None or grown.sum() < backends.config.pipeline.min_mask_pixels:
        return mask, chained.positions
    return grown, chained.positions + np.einsum("tij,j->ti", chained.rotations, centroid - start_centroid)


def sight_starts(clip: ClipInput, backends: Backends) -> list[int]:
    """The frames a clip may start at: with per-frame object masks (oracle), those where its own mask shows at
    least `min_mask_pixels`, within the first `max_first_sight_fraction` of the window (an object that comes out from
    behind another or into view after the window opens starts its trajectory there); otherwise, or when it shows
    in none of them (the clip is left to fail on its empty start mask), the window's first frame."""
    masks = _per_frame_masks(clip, backends)
    if masks is None:
        return [0]
    p = backends.config.pipeline
    seen = np.nonzero(masks.sum(axis=(1, 2)) >= p.min_mask_pixels)[0]
    seen = seen[seen <= p.max_first_sight_fraction * (clip.num_frames - 1)]
    return [int(k) for k in seen] or [0]


def extract(clip: ClipInput, backends: Backends) -> Extraction:
    """Stages 2-4 for one clip; raises an ExtractionError subclass when the clip cannot be extracted.

    The clip starts at its first sight of the object (`sight_starts`); where no later frame can be fitted to that
    start (the sliver in sight there is too little to follow: `StartNotLinkedError`), at the next frame in sight."""
    starts = sight_starts(clip, backends)
    for start in starts[:-1]:
        with suppress(StartNotLinkedError):  # the next frame in sight
            return _extract_from(_from_frame(clip, start), backends)
    return _extract_from(_from_frame(clip, starts[-1]), backends)


def _from_frame(clip: ClipInput, start: int) -> ClipInput:
    return clip if start == 0 else trim_clip(clip, Bounds(float(clip.timestamps[start]), float(clip.timestamps[-1])))


def _extract_from(clip: ClipInput, backends: Backends) -> Extraction:
    p = backends.config.pipeline
    timings: dict[str, float] = {}
    with _timed(timings, "depth"):
        depth = backends.depth.estimate(clip)
        if clip.lead_in is not None:  # the segmenter compares its frames as it does the clip's: depth alike
            clip = replace(clip, lead_in=replace(clip.lead_in, depth=backends.depth.estimate(clip.lead_in)))

    with _timed(timings, "segment"):
        mask = np.asarray(backends.segmenter.segment(clip, depth), dtype=bool)
        if mask.sum() < p.min_mask_pixels:
            raise EmptyMaskError(f"clip {clip.clip_id}: start-frame mask of '{clip.object_name}' has {int(mask.sum())}"
                                 f" pixels, fewer than {p.min_mask_pixels}")

    with _timed(timings, "track"):
        object_uv = object_points(mask, depth[0], p)
        occupied = mask | (clip.hand_masks[0] if clip.hand_masks is not None else False)
        background_region = ~_grown(occupied.astype(np.uint8), disk(p.background_margin_px), p.background_margin_px)
        background_uv = grid_points(background_region, p.max_background_points)
        background_uv = background_uv[np.isfinite(sample_depth(depth[0], background_uv))]
        if len(object_uv) < p.min_object_points:
            raise EmptyMaskError(f"clip {clip.clip_id}: only {len(object_uv)} start-frame object points with valid "
                                 f"depth, fewer than {p.min_object_points}")
        if len(background_uv) < p.min_background_points:
            raise TooFewTrackedPointsError(f"clip {clip.clip_id}: only {len(background_uv)} background points with "
                                           f"valid depth on the start frame, fewer than {p.min_background_points}")
        tracks_background = backends.camera_motion.reads_tracks
        tracks = backends.tracker.track(clip.frames, np.concatenate([object_uv, background_uv]) if tracks_background
                                        else object_uv)
        object_tracks = tracks.select(slice(0, len(object_uv)))
        # Depth at every tracked object point; a point counts in frame t if tracked and its depth is usable.
        object_z = sample_depth(depth, object_tracks.uv)
        object_z[0] = pixel_depth(depth[0], object_uv)  # whole pixels: their own depth, a sliver's too
        usable = object_tracks.visible & np.isfinite(object_z)
        needed = max(p.min_object_points, int(np.ceil(p.min_kept_fraction * len(object_uv))))
        worst = int(np.argmin(usable.sum(axis=1)))
        per_frame_masks = _per_frame_masks(clip, backends)
        if per_frame_masks is None and not p.chain_start_mask and usable[worst].sum() < needed:
            raise TooFewTrackedPointsError(f"clip {clip.clip_id}: frame {worst} keeps {int(usable[worst].sum())} of "
                                           f"{len(object_uv)} object points, fewer than {needed}")
        static = background_tracks = None
        if tracks_background:
            static = background_regions(depth, mask, object_tracks, p.background_margin_px, clip.hand_masks,
                                        per_frame_masks)
            background_tracks = reseeded(tracks.select(slice(len(object_uv), None)), clip, backends, depth, static)
            _check_background(background_tracks, clip, p)

    with _timed(timings, "register"):
        motion = backends.camera_motion.estimate(clip, depth, static, background_tracks)
        if background_tracks is None:  # camera poses from the dataset: the background's image motion follows
            background_tracks = projected_background(background_uv, depth, motion.start_from_camera, clip.intrinsics,
                                                     p.predicted_mask_tolerance_m)
            _check_background(background_tracks, clip, p)

    chained = None
    with _timed(timings, "rotate"):
        start_points = backproject(object_uv, object_z[0], clip.intrinsics)
        start_centroid = surface_centroid(mask, depth[0], clip)
        if start_centroid is None:
            start_centroid = start_points.mean(axis=0)
        if per_frame_masks is not None or p.chain_start_mask:
            masks = per_frame_masks if per_frame_masks is not None else _PredictedMasks(
                clip, depth, mask, motion.start_from_camera, p.predicted_mask_tolerance_m)
            chained = _chained_fit(clip, backends, depth, masks, object_uv, object_tracks, object_z,
                                   motion.start_from_camera, start_centroid)
            timings["track"] += chained.track_seconds
            timings["rotate"] = timings.get("rotate", 0.0) - chained.track_seconds
            positions, rotations, object_track_2d, tracked = chained.positions, chained.rotations, \
                chained.track_2d, chained.tracked_points
        else:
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
            object_track_2d, tracked = mean_track(object_tracks), usable.sum(axis=1)

    if chained is not None and per_frame_masks is None:
        with _timed(timings, "segment"):  # the start region once more, by the motion it was tracked by
            mask, positions = _completed_by_tracking(clip, backends, depth, mask, chained, motion.start_from_camera,
                                                     start_centroid)
            object_track_2d = _projected_track(positions, motion.start_from_camera, clip.intrinsics)

    return Extraction(
        clip=clip, backend_names=backends.names(), start_mask=mask, positions=positions, rotations=rotations,
        object_track_2d=object_track_2d, background_track_2d=mean_track(background_tracks),
        tracked_points=tracked, registration_fitness=motion.fitness, registration_rmse=motion.rmse,
        start_from_camera=motion.start_from_camera, timings=timings)
