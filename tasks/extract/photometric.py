"""Stage 4's refinement of the object's rigid motion by photometric alignment of its own depth-lifted pixels.

The tracked points give the first fit, and on small objects their KLT windows reach past the silhouette into the
static background, so the tracks lag the object and the rotation comes out short (issue 18). Here every start-frame
object pixel (the start mask, lifted by its depth) is moved by the object's motion, seen from frame t's camera and
compared with the grey level frame t shows there; the motion is refined by Gauss-Newton on those differences, so that
only the object's own pixels count and each by its own grey level (no window around it). The start frame is the
reference of every frame, so errors do not add up along the clip.

    r_i(M) = I_t(pi(C_t^-1 M X_i)) (1 + e + k . n_i) + b - I_0(u_i) (1 + k . R n_i)

with X_i the start pixel u_i lifted by its depth, n_i its surface normal, C_t frame t's camera in start-camera
coordinates, pi the projection and R the object's rotation. (e, b) are frame t's gain and offset against the start
frame (exposure), and k the light: a Lambertian surface lit from a direction fixed in the room (fixed in start-camera
coordinates) shows albedo x (ambient + n . light), so a face turned towards the light brightens by
(1 + k . R n) / (1 + k . n), R taken at the tracked fit's turn: the light is a nuisance, not evidence of the
turn. All five are linear in the residual and solved in closed form at each step, the pose by Gauss-Newton. The
pixels compared at frame t are those in sight at the tracked fit: landing on frame t's object mask with frame t's
depth their own (the object's far side turned towards the camera, the hand in front, hide the others).
Textureless directions (a flat-colour face sliding along itself, a cylinder rolling) leave the normal equations
flat: as in `surface.constrained_point_to_plane`, a step is taken only along the directions the pixels pin down.
"""
from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from tasks.camera.pinhole import backproject, project, sample_depth
from tasks.extract.clip import ClipInput
from tasks.extract.segment import disk
from tasks.extract.surface import constrained_step
from tasks.geometry import rotation_angle_deg, transform_points


@dataclass(frozen=True)
class PhotometricParams:
    """What each is for and how its default was chosen: docs/extraction.md (`photometric`)."""

    enabled: bool = False  # better rotation on three untuned corpora, at 8-12x the extraction time: docs
    # frame t's mask predicted from the tracked fit itself (a segmenter with a start mask only) cannot tell the
    # hand or the background from the object there: the refinement was worse on it, so it stays off then
    predicted_masks: bool = False
    blur_px: tuple[float, ...] = (2.0, 1.0, 0.0)  # Gaussian sigma per pass, coarse to fine: the fit starts a pixel off
    iterations: int = 10  # Gauss-Newton steps per pass at most
    mask_erosion_px: int = 1  # silhouette pixels blend the object with what is behind it
    max_points: int = 4000  # object pixels used at most (a grid over the mask)
    min_points: int = 20  # fewer pixels in sight at frame t: keep the tracked fit
    huber_grey: float = 10.0  # grey levels (of 255) where a residual's weight starts to fall (specular highlights)
    occlusion_m: float = 0.01  # frame t's depth within this (+ 2 %) of the moved pixel's: the pixel is in sight
    shading: bool = True  # the light term k: faces turning towards or away from the room's light change brightness
    light_prior: float = 1.0  # weight of "no shading" (k = 0) against the light's evidence, in frames of it
    # a direction whose curvature is under this share of the stiffest one's is left to the tracked fit (rotations
    # scaled by the object's radius, so that both are metres)
    min_constraint: float = 0.02
    max_correction_deg: float = 20.0  # a larger change than this of the tracked fit is a slide, not a refinement
    max_correction_m: float = 0.02
    min_kept_in_sight: float = 0.8  # share of the compared pixels still in sight at the refined motion: else a slide


@dataclass(frozen=True)
class _Template:
    points: np.ndarray  # (N, 3) start-camera coordinates
    normals: np.ndarray  # (N, 3) unit surface normals towards the camera, 0 where the depth does not give one
    grey: list[np.ndarray]  # per pass: (N,) the start frame's grey level at each pixel


def _grey(frame: np.ndarray) -> np.ndarray:
    return cv2.cvtColor(frame, cv2.COLOR_RGB2GRAY).astype(np.float32)


def _blurred(grey: np.ndarray, sigma: float) -> np.ndarray:
    return cv2.GaussianBlur(grey, (0, 0), sigma) if sigma > 0 else grey


def surface_normals(depth: np.ndarray, uv: np.ndarray, intrinsics) -> np.ndarray:
    """(N, 3) unit normals at integer pixels uv from their neighbours one pixel away lifted by depth (central
    differences), facing the camera; 0 where a neighbour has no depth or lies across a depth edge."""
    def lifted(du, dv):
        shifted = uv + np.array([du, dv], dtype=np.float64)
        return backproject(shifted, sample_depth(depth, shifted), intrinsics)

    normals = np.cross(lifted(1, 0) - lifted(-1, 0), lifted(0, 1) - lifted(0, -1))
    length = np.linalg.norm(normals, axis=1, keepdims=True)
    with np.errstate(invalid="ignore", divide="ignore"):
        normals = np.where(np.isfinite(length) & (length > 0), normals / length, 0.0)
    centre = lifted(0, 0)
    facing = np.sign(np.nan_to_num((normals * centre).sum(axis=1)))
    return normals * np.where(facing > 0, -1.0, 1.0)[:, None]


class PhotometricRefiner:
    """Refines object motions of one clip against its start frame's object pixels (lifted once)."""

    def __init__(self, clip: ClipInput, depth: np.ndarray, start_mask: np.ndarray, start_from_camera: np.ndarray,
                 params: PhotometricParams):
        self.clip, self.depth, self.start_from_camera, self.params = clip, depth, start_from_camera, params
        region = np.asarray(start_mask, dtype=bool)
        if params.mask_erosion_px:
            eroded = cv2.erode(region.astype(np.uint8), disk(params.mask_erosion_px)) > 0
            region = eroded if eroded.sum() >= params.min_points else region
        v, u = np.nonzero(region)
        stride = max(1, int(np.ceil(len(u) / params.max_points)))
        uv = np.stack([u[::stride], v[::stride]], axis=1).astype(np.float64)
        z = sample_depth(depth[0], uv)
        uv, z = uv[np.isfinite(z)], z[np.isfinite(z)]
        grey = _grey(clip.frames[0])
        iu, iv = uv[:, 0].astype(int), uv[:, 1].astype(int)
        normals = surface_normals(depth[0], uv, clip.intrinsics) if params.shading else np.zeros((len(uv), 3))
        self.template = _Template(backproject(uv, z, clip.intrinsics), normals,
                                  [_blurred(grey, s)[iv, iu].astype(np.float64) for s in params.blur_px])
        points = self.template.points
        self.centre = points.mean(axis=0) if len(points) else np.zeros(3)
        # the object's radius: turns scaled by it compare with shifts in the degeneracy test
        self.radius = float(np.sqrt(((points - self.centre) ** 2).sum(axis=1).mean())) if len(points) else 0.0
        # the normal equations of the clip's light over the frames refined so far, frames' (e, b) eliminated: their
        # sum, and each frame's own (a frame fitted again, as across a gap the hand carries, replaces its own)
        self._light_normal, self._light_rhs = np.zeros((3, 3)), np.zeros(3)
        self._light_by_frame: dict[int, tuple[np.ndarray, np.ndarray]] = {}

    def refine(self, t: int, mask: np.ndarray, motion: np.ndarray) -> np.ndarray:
        """Frame t's object motion (start-camera coordinates, start pixels -> frame t) refined from `motion`, or
        `motion` itself where too few object pixels are in sight, where the refinement does not lower the
        photometric cost, or where it moves the fit by more than a refinement would."""
        p = self.params
        if len(self.template.points) < p.min_points or self.radius <= 0:
            return motion
        if t in self._light_by_frame:  # fitted again: its earlier evidence for the light is replaced
            old_normal, old_rhs = self._light_by_frame.pop(t)
            self._light_normal, self._light_rhs = self._light_normal - old_normal, self._light_rhs - old_rhs
        grey = _grey(self.clip.frames[t])
        mask = np.asarray(mask, dtype=bool)
        frames = [_FrameImage(_blurred(grey, s), self.depth[t], mask,
                              self.start_from_camera[t], self.clip.intrinsics, p) for s in p.blur_px]
        # the pixels compared are those in sight at the tracked fit, for every step: re-chosen at each, the
        # alignment could lower its cost by turning the hard pixels off the silhouette (a thin carrot's rim)
        points, shading_turn = self.template.points, motion[:3, :3]
        index = frames[-1].in_sight(points, motion)
        before = self._cost(frames[-1], -1, motion, shading_turn, index)
        if before is None:
            return motion
        refined = motion
        for level, frame in enumerate(frames):
            refined = self._gauss_newton(frame, level, refined, shading_turn, index)
        after = self._cost(frames[-1], -1, refined, shading_turn, index)
        turn = rotation_angle_deg(refined[:3, :3] @ motion[:3, :3].T)
        centre = self.centre[None]
        shift = np.linalg.norm(transform_points(refined, centre) - transform_points(motion, centre))
        kept = np.isin(index, frames[-1].in_sight(points, refined)).mean()
        if (after is None or after > before or turn > p.max_correction_deg or shift > p.max_correction_m
                or kept < p.min_kept_in_sight):
            refined = motion
        self._remember_light(t, frames[-1], refined)
        return refined

    def _residuals(self, frame: _FrameImage, level: int, motion: np.ndarray, shading_turn: np.ndarray,
                   index: np.ndarray):
        """(residuals, what `_gauss_newton` needs) of the start pixels `index` under `motion`, with the
        appearance terms solved for them: frame t's (e, b), and the light k, one for the clip (the room's light
        does not move), from this frame's pixels and those of the frames refined before it. One frame alone
        does not part them: a box shows three faces, three brightness ratios for five unknowns. The shading is
        predicted at the turn `shading_turn` (the tracked fit's), not at the motion being refined: the light is a
        nuisance here, and a flat-colour cylinder whose roll shows only as shading would otherwise be rolled to
        explain a brightness the light estimate gets wrong."""
        seen = frame.sample(self.template.points, motion, index)
        if seen is None:
            return None
        moved, camera, grey, gradient, index = seen
        template, normals = self.template.grey[level][index], self.template.normals[index]
        turned = normals @ shading_turn.T
        # r = grey (1 + e + k.n) + b - template (1 + k.R n) = lit @ k + exposure @ (e, b) + grey - template
        lit = grey[:, None] * normals - template[:, None] * turned
        exposure = np.column_stack([grey, np.ones(len(grey))])
        target = template - grey
        light = np.zeros(3)
        if self.params.shading:
            normal, rhs = _reduced_light_equations(lit, exposure, target)
            prior = self.params.light_prior * len(grey) * float(np.mean(template ** 2))
            light = np.linalg.solve(self._light_normal + normal + prior * np.eye(3), self._light_rhs + rhs)
        gain_offset, *_ = np.linalg.lstsq(exposure, target - lit @ light, rcond=None)
        residual = lit @ light + exposure @ gain_offset - target
        return residual, (moved, camera, gradient, lit, exposure, target, 1.0 + gain_offset[0] + normals @ light)

    def _remember_light(self, t: int, frame: _FrameImage, motion: np.ndarray) -> None:
        """Frame t's pixels at its refined motion (finest pass) as its evidence for the clip's light."""
        if not self.params.shading:
            return
        result = self._residuals(frame, -1, motion, motion[:3, :3], frame.in_sight(self.template.points, motion))
        if result is not None:
            _, (*_, lit, exposure, target, _) = result
            normal, rhs = _reduced_light_equations(lit, exposure, target)
            self._light_by_frame[t] = (normal, rhs)
            self._light_normal, self._light_rhs = self._light_normal + normal, self._light_rhs + rhs

    def _cost(self, frame: _FrameImage, level: int, motion: np.ndarray, shading_turn: np.ndarray,
              index: np.ndarray) -> float | None:
        """Mean robust (Huber) photometric cost of the start pixels `index` under `motion`, or None when too few
        land in the image."""
        result = self._residuals(frame, level, motion, shading_turn, index)
        if result is None:
            return None
        residual, h = np.abs(result[0]), self.params.huber_grey
        return float(np.where(residual <= h, 0.5 * residual ** 2, h * (residual - 0.5 * h)).mean())

    def _gauss_newton(self, frame: _FrameImage, level: int, motion: np.ndarray, shading_turn: np.ndarray,
                      index: np.ndarray) -> np.ndarray:
        """Gauss-Newton steps of the robust photometric cost, each along the directions the pixels constrain.

        A step is a twist about the moved object centre c, Y -> Y + w x (Y - c) + v for the moved point Y = M X,
        so with s_i = 1 + e + k . n_i the grey level's factor (the shading is held at `shading_turn`),
        dr_i / d(radius w, v) = [(Y_i - c) x d_i / radius, d_i],
        d_i = s_i R_t^T dpi/dP^T g_i, with g_i frame t's grey-level gradient, P = C_t^-1 Y the point in frame t's
        camera and R_t the rotation of C_t^-1."""
        p, k = self.params, self.clip.intrinsics
        for _ in range(p.iterations):
            result = self._residuals(frame, level, motion, shading_turn, index)
            if result is None:
                return motion
            residual, (moved, camera, gradient, *_, factor) = result
            weight = _huber_weight(residual, p.huber_grey)
            x, y, z = camera[:, 0], camera[:, 1], camera[:, 2]
            # d pixel / d camera point (2 x 3 per point), then through frame t's camera rotation
            du = np.stack([k.fx / z, np.zeros_like(z), -k.fx * x / z ** 2], axis=1)
            dv = np.stack([np.zeros_like(z), k.fy / z, -k.fy * y / z ** 2], axis=1)
            d_start = (factor[:, None] * (gradient[:, :1] * du + gradient[:, 1:] * dv)) @ frame.camera_rotation
            c = transform_points(motion, self.centre[None])[0]
            jacobian = np.concatenate([np.cross(moved - c, d_start) / self.radius, d_start], axis=1)
            weighted = jacobian * weight[:, None]
            update, angle, shift = constrained_step(weighted.T @ jacobian, weighted.T @ residual, c, self.radius,
                                                    p.min_constraint)
            motion = update @ motion
            # a hundredth of a degree and of a millimetre: far under what a pixel pins, and where the steps only
            # follow the exposure and light solved again at each (before: all ten steps on every pass, 10x the time)
            if angle < np.radians(0.01) and shift < 1e-5:
                break
        return motion


def _reduced_light_equations(lit: np.ndarray, exposure: np.ndarray, target: np.ndarray):
    """The normal equations of min |lit k + exposure x - target|^2 in k alone, x eliminated (Schur complement)."""
    inverse = np.linalg.pinv(exposure.T @ exposure)
    lit_rest = lit - exposure @ (inverse @ (exposure.T @ lit))
    target_rest = target - exposure @ (inverse @ (exposure.T @ target))
    return lit_rest.T @ lit_rest, lit_rest.T @ target_rest


def _huber_weight(residual: np.ndarray, threshold: float) -> np.ndarray:
    magnitude = np.abs(residual)
    return np.where(magnitude <= threshold, 1.0, threshold / np.maximum(magnitude, 1e-12))


class _FrameImage:
    """Frame t's blurred grey image, its gradients and what says a moved start pixel is in sight there."""

    def __init__(self, grey: np.ndarray, depth: np.ndarray, mask: np.ndarray, start_from_camera: np.ndarray,
                 intrinsics, params: PhotometricParams):
        self.grey, self.depth, self.mask, self.intrinsics, self.params = grey, depth, mask, intrinsics, params
        self.gradient = np.stack([cv2.Sobel(grey, cv2.CV_32F, 1, 0, ksize=3) / 8.0,
                                  cv2.Sobel(grey, cv2.CV_32F, 0, 1, ksize=3) / 8.0], axis=-1)
        self.camera_from_start = np.linalg.inv(start_from_camera)
        self.camera_rotation = self.camera_from_start[:3, :3]

    def _projected(self, points: np.ndarray, motion: np.ndarray):
        moved = transform_points(motion, points)
        camera = transform_points(self.camera_from_start, moved)
        with np.errstate(divide="ignore", invalid="ignore"):
            uv = project(camera, self.intrinsics)
        height, width = self.grey.shape
        inside = (camera[:, 2] > 0) & (uv[:, 0] >= 0) & (uv[:, 1] >= 0) & (uv[:, 0] <= width - 1) & \
                 (uv[:, 1] <= height - 1)
        return moved, camera, uv, inside

    def in_sight(self, points: np.ndarray, motion: np.ndarray) -> np.ndarray:
        """Indices of the start pixels that, moved by `motion`, land on frame t's object mask with frame t's depth
        their own."""
        _, camera, uv, inside = self._projected(points, motion)
        index = np.nonzero(inside)[0]
        iu, iv = np.round(uv[index, 0]).astype(int), np.round(uv[index, 1]).astype(int)
        seen_depth = sample_depth(self.depth, uv[index])
        with np.errstate(invalid="ignore"):
            seen = self.mask[iv, iu] & (np.abs(seen_depth - camera[index, 2])
                                        <= self.params.occlusion_m + 0.02 * camera[index, 2])
        return index[seen]

    def sample(self, points: np.ndarray, motion: np.ndarray, index: np.ndarray):
        """(moved points, their frame-t camera points, grey levels, gradients, their indices) of the start pixels
        `index` moved by `motion` that land in the image, or None when fewer than `min_points` do."""
        moved, camera, uv, inside = self._projected(points[index], motion)
        if inside.sum() < self.params.min_points:
            return None
        map_u = uv[inside, 0].astype(np.float32).reshape(-1, 1)
        map_v = uv[inside, 1].astype(np.float32).reshape(-1, 1)
        grey = cv2.remap(self.grey, map_u, map_v, cv2.INTER_LINEAR).ravel().astype(np.float64)
        gradient = cv2.remap(self.gradient, map_u, map_v, cv2.INTER_LINEAR).reshape(-1, 2).astype(np.float64)
        return moved[inside], camera[inside], grey, gradient, index[inside]
