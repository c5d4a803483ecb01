"""Stage 4's refinement of the object's rigid motion on its own depth-lifted surface.

The tracked points give the first fit, and on small objects their KLT windows reach past the silhouette into the
static background, so the tracks lag the object and the rotation comes out short (issue 18). Here the start frame's
object surface (its mask's pixels lifted by depth) is aligned to frame t's (frame t's object mask, moved into
start-camera coordinates) by point-to-plane ICP from that fit, so that only object pixels count.

A surface constrains a rigid motion only partly: a box seen with one side face edge-on lets it slide along that
side, a cylinder lets it roll about its axis. Plain ICP moves freely along such directions (a toy box slid 6 mm),
so each Gauss-Newton step is taken only along the directions the surface pins down (the eigenvectors of the normal
equations with eigenvalues above `min_constraint` of the largest; Zhang et al.'s degeneracy-aware solution, 2016);
along the others the tracked fit stands.
"""
from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
from scipy.spatial import cKDTree

from tasks.extract.camera_motion import point_cloud
from tasks.extract.clip import ClipInput
from tasks.extract.segment import disk
from tasks.geometry import rotation_angle_deg, rotation_from_axis_angle, transform_points


@dataclass(frozen=True)
class SurfaceICPParams:
    """What each is for and how its default was chosen: docs/extraction.md."""

    enabled: bool = False  # on a fresh corpus it moved no pooled figure beyond noise, for 10-30x stage 4's time
    voxel_m: float = 0.002  # about a pixel of a small object at arm's length in a 512 px frame
    pixel_stride: int = 1  # small objects have few pixels: lift all of them
    max_depth_m: float = 5.0
    max_correspondence_m: tuple[float, ...] = (0.008, 0.004)  # coarse to fine
    iterations: int = 15  # Gauss-Newton steps per radius at most
    mask_erosion_px: int = 1  # silhouette pixels mix the object's depth with what is behind it
    min_points: int = 30  # fewer object points after voxelization: keep the tracked fit
    min_fitness: float = 0.5  # share of start-surface points with a frame-t point within the last radius
    # A direction whose curvature of the point-to-plane cost is under this share of the stiffest one's is left to
    # the tracked fit (rotations scaled by the object's radius, so that both are metres).
    min_constraint: float = 0.1
    max_correction_deg: float = 20.0  # a larger change than this of the tracked fit is ICP sliding, not refining
    max_correction_m: float = 0.02
    # The tracked points lag the object by a pixel or two (about 2-4 mm at arm's length in a 512 px frame): a
    # refined motion farther from them than this beyond the tracked fit's own median residual slid.
    max_track_disagreement_m: float = 0.003


@dataclass(frozen=True)
class SurfaceBridgeParams:
    """Stage 4's fallback where tracking loses the object (docs/extraction.md, `surface_bridge`)."""

    enabled: bool = True
    voxel_m: float = 0.002
    pixel_stride: int = 1
    max_depth_m: float = 5.0
    # From a guess centimetres off (the object held still, or moved by its visible surface's centroid): coarse to fine
    max_correspondence_m: tuple[float, ...] = (0.02, 0.01, 0.005)
    iterations: int = 20
    mask_erosion_px: int = 1
    min_points: int = 20  # fewer visible object points at frame t: no surface to register
    # share of frame t's visible surface within the finest radius of the earlier one: what it shows is on the object
    min_fitness: float = 0.6
    min_constraint: float = 0.1  # directions the surface does not pin down keep the guess (a sphere's turn)
    # Where the object is in the hand that holds it, it moves with the hand: frame t's hand near the
    # object is registered onto the hand of an earlier fitted frame (clips whose data marks the hands)
    hand_carry: bool = True
    carry_radius_m: float = 0.20  # a hand's length (an adult's is about 19 cm): the palm and fingers, not the arm
    # where the hand hiding the object does not carry a gap that fails the clip: its points within this of the
    # hand's pixels count as in it, the sliver in sight beside the fingers (about half a finger's width)
    held_within_m: float = 0.01


@dataclass(frozen=True)
class Surface:
    points: np.ndarray  # (N, 3) start-camera coordinates
    normals: np.ndarray  # (N, 3)


def object_surface(clip: ClipInput, depth: np.ndarray, t: int, mask: np.ndarray, start_from_camera: np.ndarray,
                   params) -> Surface:
    """Frame t's object surface (its mask's pixels lifted by depth, off the silhouette where enough remain) in
    start-camera coordinates, with normals."""
    region = np.asarray(mask, dtype=bool)
    if params.mask_erosion_px:
        eroded = cv2.erode(region.astype(np.uint8), disk(params.mask_erosion_px)) > 0
        region = eroded if eroded.sum() >= params.min_points else region
    if region.sum() < params.min_points:  # too few pixels for a surface (and Open3D's normals need some)
        return Surface(np.zeros((0, 3)), np.zeros((0, 3)))
    cloud = point_cloud(clip.frames[t], depth[t], region, clip.intrinsics, params)
    cloud.transform(start_from_camera[t])
    return Surface(np.asarray(cloud.points), np.asarray(cloud.normals))


def hand_surface(clip: ClipInput, depth: np.ndarray, t: int, start_from_camera: np.ndarray, centre: np.ndarray,
                 params: SurfaceBridgeParams) -> Surface:
    """Frame t's hand near the object it holds: the hand's pixels lifted by depth, those within `carry_radius_m` of
    the object's place `centre` (start-camera coordinates), so that the arm further off does not count. The object's
    own pixels stay out: at the source frame they would give the registration a surface that frame t lacks."""
    surface = object_surface(clip, depth, t, clip.hand_masks[t], start_from_camera, params)
    near = np.linalg.norm(surface.points - centre, axis=1) <= params.carry_radius_m
    return Surface(surface.points[near], surface.normals[near])


@dataclass(frozen=True)
class BridgedFit:
    """A surface registration frame s -> frame t (start-camera coordinates) with its paired points."""

    transform: np.ndarray  # (4, 4) points at frame s -> frame t
    fitness: float
    source_paired: np.ndarray  # (K, 3) at frame s
    target_paired: np.ndarray  # (K, 3) at frame t


def bridge_by_surface(source: Surface, target: Surface, guesses: list[np.ndarray],
                      params: SurfaceBridgeParams) -> BridgedFit | None:
    """The object's motion from frame s to frame t where no tracked point links them (the hand sweeps over a
    sparsely textured object, a fast turn), from the object's own surfaces at s (`source`) and t (`target`,
    `object_surface`): frame t's visible surface is registered onto frame s's by the constrained point-to-plane
    ICP, from each guess of the motion in turn and from the shift of the visible surface's centroid; the
    best-fitting registration is kept when at least `min_fitness` of frame t's surface lies on frame s's. Frame t's
    surface is the one moved: the hand closing over the object hides part of it, and what is still seen lay on it
    before."""
    if len(source.points) < params.min_points or len(target.points) < params.min_points:
        return None
    centre = target.points.mean(axis=0)
    radius = float(np.sqrt(((target.points - centre) ** 2).sum(axis=1).mean()))
    if radius <= 0:
        return None
    shift = np.eye(4)
    shift[:3, 3] = centre - source.points.mean(axis=0)
    best = None
    for guess in [*guesses, shift]:
        back, fitness = constrained_point_to_plane(target.points, source.points, source.normals,
                                                   np.linalg.inv(guess), centre, radius, params)
        if best is None or fitness > best[1]:
            best = (back, fitness)
    back, fitness = best
    if fitness < params.min_fitness:
        return None
    moved = transform_points(back, target.points)
    distance, nearest = cKDTree(source.points).query(moved, distance_upper_bound=params.max_correspondence_m[-1])
    paired = np.isfinite(distance)
    return BridgedFit(np.linalg.inv(back), fitness, source.points[nearest[paired]], target.points[paired])


class SurfaceRefiner:
    """Refines object motions of one clip against its start surface (built once)."""

    def __init__(self, clip: ClipInput, depth: np.ndarray, start_mask: np.ndarray, start_from_camera: np.ndarray,
                 params: SurfaceICPParams):
        self.clip, self.depth, self.start_from_camera, self.params = clip, depth, start_from_camera, params
        self.source = self._surface(0, start_mask).points
        self.centre = self.source.mean(axis=0) if len(self.source) else np.zeros(3)
        # the object's radius: turns scaled by it compare with shifts in the degeneracy test
        self.radius = float(np.sqrt(((self.source - self.centre) ** 2).sum(axis=1).mean())) if len(self.source) else 0

    def _surface(self, t: int, mask: np.ndarray) -> Surface:
        return object_surface(self.clip, self.depth, t, mask, self.start_from_camera, self.params)

    def refine(self, t: int, mask: np.ndarray, motion: np.ndarray, tracked_start: np.ndarray,
               tracked_now: np.ndarray) -> np.ndarray:
        """Frame t's object motion (start-camera coordinates, start surface -> frame t) refined from `motion`, or
        `motion` itself where the surfaces share too little, or where the refined motion disagrees with the tracked
        points it started from (`tracked_start` at the start frame -> `tracked_now` at frame t, start-camera
        coordinates) by more than their lag can explain: then the surface let ICP slide (a tray turning on its
        face, a carrot rolling about its axis with noisy normals)."""
        p = self.params
        if len(self.source) < p.min_points or self.radius <= 0:
            return motion
        target = self._surface(t, mask)
        if len(target.points) < p.min_points:
            return motion
        refined, fitness = constrained_point_to_plane(self.source, target.points, target.normals, motion,
                                                      self.centre, self.radius, p)
        turn = rotation_angle_deg(refined[:3, :3] @ motion[:3, :3].T)
        shift = np.linalg.norm(transform_points(refined, self.centre[None]) - transform_points(motion, self.centre[None]))
        disagreement = np.median(np.linalg.norm(transform_points(refined, tracked_start) - tracked_now, axis=1))
        agreement = np.median(np.linalg.norm(transform_points(motion, tracked_start) - tracked_now, axis=1))
        if (fitness < p.min_fitness or turn > p.max_correction_deg or shift > p.max_correction_m
                or disagreement > agreement + p.max_track_disagreement_m):
            return motion
        return refined


def constrained_point_to_plane(source: np.ndarray, target: np.ndarray, normals: np.ndarray, init: np.ndarray,
                               centre: np.ndarray, radius: float, p: SurfaceICPParams) -> tuple[np.ndarray, float]:
    """(target_from_source, fitness): point-to-plane ICP from `init` whose steps keep to the constrained directions.

    Each step pairs every moved source point x_i with its nearest target point q_i (normal n_i) within the radius
    and linearizes r_i = n_i . (x_i - q_i) in a twist about the moved object centre c: x -> x + w x (x - c) + v,
    so dr_i / d(radius w, v) = [(x_i - c) x n_i / radius, n_i]. H = J^T J = V diag(lambda) V^T; the step is
    -sum_k (v_k . J^T r / lambda_k) v_k over the k with lambda_k >= min_constraint * max(lambda)."""
    tree = cKDTree(target)
    transform, fitness = init.copy(), 0.0
    for radius_m in p.max_correspondence_m:
        for _ in range(p.iterations):
            moved = transform_points(transform, source)
            distance, nearest = tree.query(moved, distance_upper_bound=radius_m)
            paired = np.isfinite(distance)
            fitness = float(paired.mean())
            if paired.sum() < 6:
                return transform, fitness
            x, n = moved[paired], normals[nearest[paired]]
            c = transform_points(transform, centre[None])[0]
            residual = ((x - target[nearest[paired]]) * n).sum(axis=1)
            jacobian = np.concatenate([np.cross(x - c, n) / radius, n], axis=1)
            update, angle, shift = constrained_step(jacobian.T @ jacobian, jacobian.T @ residual, c, radius,
                                                    p.min_constraint)
            transform = update @ transform
            if angle < 1e-6 and shift < 1e-7:
                break
    return transform, fitness


def constrained_step(normal: np.ndarray, gradient: np.ndarray, centre: np.ndarray, radius: float,
                     min_constraint: float) -> tuple[np.ndarray, float, float]:
    """(update, turn in radians, shift in metres): the Gauss-Newton step of the normal equations `normal` (6 x 6)
    and `gradient` (J^T r) in the twist (radius w, v) about `centre`, taken only along the eigenvectors whose
    eigenvalue is at least `min_constraint` of the largest: -sum_k (v_k . g / lambda_k) v_k. The update moves a
    point x to R (x - c) + c + v with R the turn w; the identity where the equations are empty."""
    values, vectors = np.linalg.eigh(normal)
    if values[-1] <= 0:
        return np.eye(4), 0.0, 0.0
    kept = values >= min_constraint * values[-1]
    step = -vectors[:, kept] @ ((vectors[:, kept].T @ gradient) / values[kept])
    turn, shift = step[:3] / radius, step[3:]
    angle = float(np.linalg.norm(turn))
    rotation = rotation_from_axis_angle(turn, angle) if angle > 0 else np.eye(3)
    update = np.eye(4)
    update[:3, :3], update[:3, 3] = rotation, centre - rotation @ centre + shift
    return update, angle, float(np.linalg.norm(shift))
