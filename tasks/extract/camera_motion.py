"""Stage 3: camera-motion removal. Each backend returns start_from_camera[t], the rigid transform taking frame t's
camera coordinates into the start frame's (identity at t = 0), so that object points of every frame can be compared
in one coordinate system regardless of the wearer's head motion."""
from __future__ import annotations

import re
from contextlib import contextmanager
from dataclasses import dataclass

import numpy as np
import open3d as o3d

from tasks.camera.pinhole import Intrinsics, backproject, sample_depth
from tasks.errors import MissingInputError, RegistrationError
from tasks.extract.clip import ClipInput
from tasks.extract.rotate import robust_kabsch
from tasks.extract.track import Tracks
from tasks.geometry import transform_points


@dataclass(frozen=True)
class CameraMotion:
    start_from_camera: np.ndarray  # (T, 4, 4)
    fitness: np.ndarray  # (T,) registration fitness, NaN where the backend does not register (slam)
    rmse: np.ndarray  # (T,) inlier RMSE in metres, NaN likewise


class SlamCameraMotion:
    """Relative poses from a closed-loop trajectory shipped with the dataset (Aria MPS):
    start_from_camera[t] = inverse(world_from_camera[0]) @ world_from_camera[t]."""

    name = "slam"
    reads_tracks = False  # the background's image motion then follows from the poses (pipeline.projected_background)

    def estimate(self, clip: ClipInput, depth: np.ndarray, background: None, tracks: None) -> CameraMotion:
        if clip.world_from_camera is None:
            raise MissingInputError(f"clip {clip.clip_id}: camera motion 'slam' needs world_from_camera poses")
        poses = np.asarray(clip.world_from_camera, dtype=np.float64)
        nan = np.full(len(poses), np.nan)
        return CameraMotion(np.linalg.inv(poses[0]) @ poses, nan, nan.copy())


@dataclass(frozen=True)
class ColoredICPParams:
    """Colored ICP's knobs; what each is for and how its default was chosen: docs/extraction.md."""

    voxel_m: float = 0.02  # downsampling voxel (the original's 0.1 m suits rooms, not a tabletop)
    max_correspondence_m: tuple[float, ...] = (0.04, 0.02)  # coarse to fine, one ICP run per radius
    iterations: int = 15  # per radius (the original: 30 at one radius); starting from the tracked fit it converges
    reference: str = "start"  # register frame t to the start frame ("start") or to t-1 and chain ("previous")
    min_fitness: float = 0.3  # the original has no floor; below this the pair shares too little to trust
    min_points: int = 200
    pixel_stride: int = 2  # lift every n-th pixel: the voxel grid thins them anyway, and it is ~3x faster
    max_depth_m: float = 5.0  # original
    init_inlier_m: float = 0.01  # RANSAC inlier distance of the initial guess from tracked background points
    accept_slack_m: float = 0.0  # ICP kept only when the tracked points' median residual worsens by at most this
    icp_below_inliers: int = 50  # ICP runs only where fewer tracked points support the tracked fit (0: everywhere)


def point_cloud(rgb: np.ndarray, depth: np.ndarray, region: np.ndarray, intrinsics: Intrinsics,
                params: ColoredICPParams) -> o3d.geometry.PointCloud:
    """Coloured cloud of the pixels in `region` with known depth, voxel-downsampled, with normals (colored ICP
    needs target normals; radius 2 voxels and 30 neighbours as the original)."""
    stride = params.pixel_stride
    v, u = np.mgrid[0:depth.shape[0]:stride, 0:depth.shape[1]:stride]
    z = depth[v, u]
    keep = region[v, u] & np.isfinite(z) & (z > 0) & (z < params.max_depth_m)
    uv = np.stack([u[keep], v[keep]], axis=1).astype(np.float64)
    cloud = o3d.geometry.PointCloud()
    cloud.points = o3d.utility.Vector3dVector(backproject(uv, z[keep].astype(np.float64), intrinsics))
    cloud.colors = o3d.utility.Vector3dVector(rgb[v[keep], u[keep]].astype(np.float64) / 255.0)
    cloud = cloud.voxel_down_sample(params.voxel_m)
    cloud.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=2 * params.voxel_m, max_nn=30))
    return cloud


@contextmanager
def _one_thread():
    """Open3D's parallel reductions (TBB) sum in the order the threads run: the same clouds registered twice gave
    transformations 1e-15 apart, which a rerun's rows then showed. On one thread the sums, and the rows, repeat."""
    before = o3d.utility.get_max_threads()
    o3d.utility.set_max_threads(1)
    try:
        yield
    finally:
        o3d.utility.set_max_threads(before)


def colored_icp(source: o3d.geometry.PointCloud, target: o3d.geometry.PointCloud, init: np.ndarray,
                params: ColoredICPParams) -> tuple[np.ndarray, float, float]:
    """Open3D colored ICP (Park et al. 2017) over the radius schedule: target_from_source, fitness (share of source
    points with a target point within the last radius) and inlier RMSE."""
    transformation = init
    for radius in params.max_correspondence_m:
        try:
            with _one_thread():
                result = o3d.pipelines.registration.registration_colored_icp(
                    source, target, radius, transformation,
                    o3d.pipelines.registration.TransformationEstimationForColoredICP(),
                    o3d.pipelines.registration.ICPConvergenceCriteria(relative_fitness=1e-6, relative_rmse=1e-6,
                                                                      max_iteration=params.iterations))
        except RuntimeError as exc:  # Open3D raises when no correspondence is left within the radius
            # Open3D's message is coloured and prefixed with its C++ signature and source line: keep the sentence.
            message = re.sub(r"\x1b\[[0-9;]*m", "", str(exc)).strip().rsplit(": ", 1)[-1]
            raise RegistrationError(f"colored ICP at radius {radius} m: {message}") from exc
        transformation = np.asarray(result.transformation)
    return transformation, float(result.fitness), float(result.inlier_rmse)


def _background_pairs(tracks: Tracks, depth: np.ndarray, intrinsics: Intrinsics, target: int, source: int):
    """3D positions (source, target) of the tracked background points seen, with depth, in both frames."""
    both = tracks.visible[target] & tracks.visible[source]
    z_target = sample_depth(depth[target], tracks.uv[target, both])
    z_source = sample_depth(depth[source], tracks.uv[source, both])
    known = np.isfinite(z_target) & np.isfinite(z_source)
    return (backproject(tracks.uv[source, both][known], z_source[known], intrinsics),
            backproject(tracks.uv[target, both][known], z_target[known], intrinsics))


def initial_guess(tracks: Tracks, depth: np.ndarray, intrinsics: Intrinsics, target: int, source: int,
                  inlier_m: float) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
    """target_from_source from the tracked background points seen in both frames: lift each to 3D with its frame's
    depth and fit a rigid motion robustly. It stands in for the original's FPFH + RANSAC global registration, at a
    fraction of the cost, since the tracker already provides the correspondences. Returns the transform and the
    inlier correspondences (source, target) that score a refinement."""
    source_points, target_points = _background_pairs(tracks, depth, intrinsics, target, source)
    if len(source_points) < 6:
        return None
    fit = robust_kabsch(source_points, target_points, inlier_m)
    if fit.inliers.sum() < 6:
        return None
    out = np.eye(4)
    out[:3, :3], out[:3, 3] = fit.rotation, fit.translation
    return out, source_points[fit.inliers], target_points[fit.inliers]


def _residual(target_from_source: np.ndarray, source_points: np.ndarray, target_points: np.ndarray) -> float:
    return float(np.median(np.linalg.norm(transform_points(target_from_source, source_points) - target_points,
                                          axis=1)))


class ColoredICPCameraMotion:
    """Colored ICP of each frame's background cloud to the start frame's (or the previous frame's, chained):
    start_from_camera[t] = start_from_camera[reference] @ reference_from_camera.

    The initial guess is the robust rigid fit of the tracked background points (3D by depth). Where at least
    `icp_below_inliers` tracked points support it, it is the answer and no cloud is built (on the same clips ICP
    rarely beat it, at 10x the time: docs/extraction.md); elsewhere the ICP result replaces it only when it
    explains those tracked points about as well (`accept_slack_m`). The per-frame fitness is the ICP's (NaN where
    ICP did not run); the RMSE is the accepted transform's median residual on the tracked points when there are
    any, else the ICP inlier RMSE."""

    name = "colored-icp"
    reads_tracks = True

    def __init__(self, params: ColoredICPParams = ColoredICPParams()):
        if params.reference not in ("previous", "start"):
            raise ValueError(f"colored-icp reference must be 'previous' or 'start', got {params.reference!r}")
        self.params = params

    def estimate(self, clip: ClipInput, depth: np.ndarray, background: np.ndarray, tracks: Tracks) -> CameraMotion:
        p = self.params
        num_frames = clip.num_frames
        start_from_camera = np.tile(np.eye(4), (num_frames, 1, 1))
        fitness, rmse = np.ones(num_frames), np.zeros(num_frames)
        clouds: dict[int, o3d.geometry.PointCloud] = {}

        def cloud(t: int) -> o3d.geometry.PointCloud:  # built when a registration needs it, once
            if t not in clouds:
                clouds[t] = point_cloud(clip.frames[t], depth[t], background[t], clip.intrinsics, p)
                if len(clouds[t].points) < p.min_points:
                    raise RegistrationError(f"clip {clip.clip_id}: frame {t} has {len(clouds[t].points)} background "
                                            f"points after voxelization, fewer than {p.min_points}")
            return clouds[t]

        for t in range(1, num_frames):
            reference = t - 1 if p.reference == "previous" else 0
            guess = initial_guess(tracks, depth, clip.intrinsics, reference, t, p.init_inlier_m)
            # The tracked pairs live in frame `reference` (anchor: identity) or, when no track links frame t to
            # the start any more (re-seeded after a head turn), in frame t - 1, chained to the start through its
            # motion; `anchor` maps a reference_from_camera candidate to the pairs' frame.
            anchor = np.eye(4)
            if guess is not None:
                init = guess[0]
            elif p.reference == "start" and (guess := initial_guess(tracks, depth, clip.intrinsics, t - 1, t,
                                                                    p.init_inlier_m)) is not None:
                anchor = np.linalg.inv(start_from_camera[t - 1])
                init = start_from_camera[t - 1] @ guess[0]
            else:  # no usable tracks: start from the previous motion (frame 0) or from rest
                init = np.eye(4) if p.reference == "previous" else start_from_camera[t - 1]
            if guess is not None and len(guess[1]) >= p.icp_below_inliers > 0:  # enough tracks: they decide alone
                reference_from_camera, fitness[t] = init, np.nan
                rmse[t] = _residual(anchor @ init, guess[1], guess[2])
            else:
                target = cloud(reference)  # first: a reference frame without background is the one named
                reference_from_camera, fitness[t], rmse[t] = self._refine(clip, cloud(t), target, init, guess,
                                                                          anchor, t, reference)
            start_from_camera[t] = (start_from_camera[reference] @ reference_from_camera if p.reference == "previous"
                                    else reference_from_camera)
        return CameraMotion(start_from_camera, fitness, rmse)

    def _refine(self, clip: ClipInput, source, target, init: np.ndarray, guess, anchor: np.ndarray, t: int,
                reference: int) -> tuple[np.ndarray, float, float]:
        """Colored ICP from `init`, kept only when it explains the tracked pairs (if any) as well: (reference_from_
        camera, fitness, rmse)."""
        p = self.params
        try:
            reference_from_camera, fitness, rmse = colored_icp(source, target, init, p)
        except RegistrationError as exc:
            if guess is None:
                raise RegistrationError(f"clip {clip.clip_id}: frame {t} to frame {reference}: {exc}") from exc
            reference_from_camera, fitness, rmse = init, np.nan, 0.0
        if guess is not None:
            icp_residual = _residual(anchor @ reference_from_camera, guess[1], guess[2])
            guess_residual = _residual(anchor @ init, guess[1], guess[2])
            if icp_residual > guess_residual + p.accept_slack_m:
                reference_from_camera = init
            rmse = min(icp_residual, guess_residual + p.accept_slack_m)
        elif fitness < p.min_fitness:
            raise RegistrationError(f"clip {clip.clip_id}: colored ICP of frame {t} to frame {reference} has "
                                    f"fitness {fitness:.2f} < {p.min_fitness}")
        return reference_from_camera, fitness, rmse
