"""Stage 2, segmentation: the manipulated object's mask on the start frame, (H, W) bool."""
from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from tasks.extract.clip import ClipInput, Intrinsics
from tasks.extract.errors import MissingInputError
from tasks.extract.geometry import backproject, project, sample_depth
from tasks.extract.rotate import RobustFit, robust_kabsch


class OracleSegmenter:
    """The start-frame mask shipped with the clip (synthetic data)."""

    name = "oracle"

    def segment(self, clip: ClipInput, depth: np.ndarray) -> np.ndarray:
        if clip.masks is None:
            raise MissingInputError(f"clip {clip.clip_id}: segmenter 'oracle' needs object masks; "
                                    "choose segmenter='motion' or 'grounded-sam' for real videos")
        return np.asarray(clip.masks[0], dtype=bool)


@dataclass(frozen=True)
class MotionSegmenterParams:
    # Frames compared with the start frame, as fractions of the window: a pick starts slowly, so one near pair
    # alone may show no object motion, and one far pair alone may lose the flow on a turned object.
    pair_fractions: tuple[float, ...] = (0.25, 0.5, 0.75, 1.0)
    residual_px: float = 2.0  # flow farther than this from the camera-induced flow is independent motion
    forward_backward_px: float = 1.0  # flow that does not return within this is unreliable (occlusions)
    min_reliable_fraction: float = 0.1  # a pair with less reliable flow (of pixels with depth) is skipped
    rigid_inlier_m: float = 0.015  # RANSAC inlier distance of the camera-induced (background) 3D motion
    fit_stride_px: int = 4  # pixels sampled for the rigid fit
    opening_px: int = 2  # removes speckle before picking a component
    min_area_fraction: float = 0.002  # components smaller than this share of the image are noise
    # Where the clip marks the wearer's hands (ClipInput.hand_masks), their pixels are never the object (no margin:
    # a grown hand would erase the small objects it holds).
    exclude_hands: bool = True
    # The manipulated object moves because the hand holds it: a moving component within this many pixels of the
    # start-frame hand mask is preferred over any other (0: no preference). Held objects are small in a 512 px
    # egocentric frame (tens to hundreds of pixels), so these components need only `min_hand_component_px`.
    hand_contact_px: int = 3
    min_hand_component_px: int = 30
    # Among hand-adjacent components, one farther than the hand by d metres (median depth) scores
    # area / (1 + (d / scale)^2): the room behind the hand seen through a flow error (0: no depth term).
    hand_depth_scale_m: float = 0.15
    # Without a hand-adjacent component (no hand masks, or none touches the hand), the centre rule: a component
    # touching the image border (an arm entering the frame) scores `border_discount` times as much (1: off), and
    # one d metres deeper than the nearest candidate is divided by 1 + (d / depth_scale_m)^2 (0: off).
    border_discount: float = 0.1
    depth_scale_m: float = 0.3
    # A start-frame pixel is vacated when, in frame k, the camera-predicted spot shows a surface farther than it was
    # by more than max(vacated_m, vacated_fraction x depth): the object left its footprint (the table shows). Flow
    # errors and halos around the moving arm leave the depth as it was, so vacated pixels are the object's. Counted
    # when it holds in `vacated_min_pairs` of the compared frames; components under `min_vacated_px` are noise.
    vacated_m: float = 0.004
    vacated_fraction: float = 0.01
    vacated_min_pairs: int = 2
    min_vacated_px: int = 8
    max_moving_per_vacated: float = 4.0  # a moving component this many times its footprint is not the object alone
    # A start-frame pixel is static in frame k when the camera-predicted spot shows the same surface: depth within
    # max(static_m, static_fraction x depth) and grey level within `static_grey`. One static in
    # `min_static_pairs` compared frames and never vacated is not moving, whatever its flow says: the flow halo
    # around the moving arm, the table seen between a pot's slats.
    static_m: float = 0.01
    static_fraction: float = 0.02
    static_grey: float = 20.0
    min_static_pairs: int = 2
    # The chosen region is then cleared of static pixels and grown to the whole object by its own rigid motion
    # (`complete_object`): the object's motion 0 -> k is fitted to the region's flow; a pixel near it joins when
    # that motion explains what frame k shows there (depth agrees, the grey patch around it correlates) while the
    # camera's does not (the depth differs), in more pairs than the reverse. Candidates lie within
    # `completion_extent` times the region's own radius (95th percentile, metres) of its median point, clipped to
    # `completion_radius_m`. Flow often covers only part of an object (its texture, the hand in front).
    complete_object: bool = True
    completion_extent: float = 2.5
    completion_radius_m: tuple[float, float] = (0.03, 0.25)
    object_inlier_m: float = 0.01  # RANSAC inlier distance of the object's rigid motion
    min_core_fraction: float = 0.1  # clearing static pixels may not leave less of the region than this
    completion_patch_px: int = 5
    min_correlation: float = 0.7
    min_texture_grey: float = 2.0  # a flatter patch cannot be told from another: it does not vote


@dataclass(frozen=True)
class MotionEvidence:
    """Per start-frame pixel, over one or more frame pairs."""

    moving: np.ndarray  # (H, W) bool: flow the camera's motion does not explain
    reliable: np.ndarray  # (H, W) bool (one pair), or (H, W) count of pairs with reliable flow (merged)
    vacated: np.ndarray  # (H, W) bool (one pair), or count of pairs where the pixel was vacated (merged)
    static: np.ndarray  # (H, W) bool: the camera's motion explains the pixel's depth and grey level
    camera: RobustFit | None = None  # one pair: the camera's motion, start-camera points -> frame k's camera
    flow_target: np.ndarray | None = None  # one pair: (H, W, 2) where each start pixel's flow lands in frame k
    pairs: tuple[tuple[int, "MotionEvidence"], ...] = ()  # merged: (k, evidence) of each compared frame k


def _grey_at(gray: np.ndarray, uv: np.ndarray) -> np.ndarray:
    """Bilinear grey level at sub-pixel positions (N, 2), NaN outside the image."""
    count = len(uv)
    rows = np.pad(uv.astype(np.float32), ((0, -count % 1024), (0, 0))).reshape(-1, 1024, 2)  # remap's size limit
    return cv2.remap(gray.astype(np.float32), rows[..., 0], rows[..., 1], cv2.INTER_LINEAR,
                     borderMode=cv2.BORDER_CONSTANT, borderValue=np.nan).ravel()[:count]


@dataclass(frozen=True)
class _Seen:
    """Start-frame points moved by a rigid motion into frame k: their depth, and what frame k shows there."""

    z: np.ndarray  # (N,) depth of the moved points
    uv: np.ndarray  # (N, 2) their projection
    depth: np.ndarray  # (N,) frame k's depth at the projection (NaN: unknown, outside)
    grey: np.ndarray  # (N,) frame k's grey level at the projection

    @classmethod
    def under(cls, motion: RobustFit, points: np.ndarray, gray_k: np.ndarray, depth_k: np.ndarray,
              intrinsics: Intrinsics) -> "_Seen":
        moved = motion.apply(points)
        uv = project(moved, intrinsics)
        return cls(moved[:, 2], uv, sample_depth(depth_k, uv, np.inf), _grey_at(gray_k, uv))

    def depth_agrees(self, p: MotionSegmenterParams) -> np.ndarray:
        with np.errstate(invalid="ignore"):
            return np.abs(self.depth - self.z) < np.maximum(p.static_m, p.static_fraction * self.z)

    def agrees(self, grey0: np.ndarray, p: MotionSegmenterParams) -> np.ndarray:
        """Frame k shows the same surface there: depth and grey level agree."""
        with np.errstate(invalid="ignore"):
            return self.depth_agrees(p) & (np.abs(self.grey - grey0) < p.static_grey)

    def depth_differs(self, p: MotionSegmenterParams) -> np.ndarray:
        return np.isfinite(self.depth) & ~self.depth_agrees(p)


def independent_motion(gray0: np.ndarray, gray_k: np.ndarray, depth0: np.ndarray, depth_k: np.ndarray,
                       intrinsics: Intrinsics, params: MotionSegmenterParams) -> MotionEvidence:
    """Moving, reliable, vacated and static maps of the start frame for one frame pair.

    Dense flow 0 -> k is checked forward-backward (occluded pixels fail). The camera-induced motion is the rigid
    3D motion that explains most reliable flow: lift pixel p with its depth to X and its flow target with frame k's
    depth to X', RANSAC-fit X' = R X + t. A pixel moves independently when its flow target misses the projection of
    R X + t by more than `residual_px`; it is vacated when frame k's depth at that projection lies behind R X + t,
    static when frame k shows the same depth and grey level there."""
    dis = cv2.DISOpticalFlow_create(cv2.DISOPTICAL_FLOW_PRESET_MEDIUM)
    forward = dis.calc(gray0, gray_k, None)
    backward = dis.calc(gray_k, gray0, None)
    height, width = gray0.shape
    v, u = np.mgrid[0:height, 0:width].astype(np.float32)
    target_u, target_v = u + forward[..., 0], v + forward[..., 1]
    backward_at_target = cv2.remap(backward, target_u, target_v, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT,
                                   borderValue=(np.nan, np.nan))
    known0 = np.isfinite(depth0) & (depth0 > 0)
    with np.errstate(invalid="ignore"):
        reliable = (np.linalg.norm(forward + backward_at_target, axis=2) < params.forward_backward_px) & known0

    uv0 = np.stack([u.ravel(), v.ravel()], axis=1).astype(np.float64)
    uv_k = np.stack([target_u.ravel(), target_v.ravel()], axis=1).astype(np.float64)
    z0 = np.where(known0, depth0, 1.0).reshape(-1).astype(np.float64)  # placeholder depth, masked out below
    grid = np.zeros_like(reliable)
    grid[::params.fit_stride_px, ::params.fit_stride_px] = True
    fit = np.nonzero((reliable & grid).ravel())[0]
    z_k = sample_depth(depth_k, uv_k[fit])
    fit, z_k = fit[np.isfinite(z_k)], z_k[np.isfinite(z_k)]
    if len(fit) < 6:
        nothing = np.zeros_like(reliable)
        return MotionEvidence(nothing, nothing, nothing, nothing)
    camera = robust_kabsch(backproject(uv0[fit], z0[fit], intrinsics), backproject(uv_k[fit], z_k, intrinsics),
                           params.rigid_inlier_m)
    seen_static = _Seen.under(camera, backproject(uv0, z0, intrinsics), gray_k, depth_k, intrinsics)
    predicted = seen_static.uv
    residual = np.linalg.norm(uv_k - predicted, axis=1).reshape(height, width)
    # The nearest surface around the predicted spot, so that a pixel-off prediction at a depth edge (the table's
    # rim, an object's silhouette) does not read as vacated; unknown depth stays unknown.
    known_k = np.isfinite(depth_k) & (depth_k > 0)
    nearest = cv2.erode(np.where(known_k, depth_k, np.inf).astype(np.float32), np.ones((5, 5), np.uint8))
    seen = np.where(np.isfinite(seen_static.depth),
                    sample_depth(np.where(np.isfinite(nearest), nearest, 0.0), predicted, np.inf), np.nan)
    with np.errstate(invalid="ignore"):
        behind = (seen - seen_static.z) > np.maximum(params.vacated_m, params.vacated_fraction * seen_static.z)
    static = seen_static.agrees(gray0.reshape(-1).astype(np.float32), params).reshape(height, width)
    return MotionEvidence(reliable & (residual > params.residual_px), reliable, behind.reshape(height, width) & known0,
                          static & known0, camera, np.stack([target_u, target_v], axis=2))


class MotionSegmenter:
    """Classical segmentation by independent motion: the manipulated object is the biggest region near the image
    centre whose optical flow the camera's own (rigid, depth-predicted) motion does not explain."""

    name = "motion"

    def __init__(self, params: MotionSegmenterParams = MotionSegmenterParams()):
        self.params = params

    def evidence(self, clip: ClipInput, depth: np.ndarray) -> MotionEvidence:
        """Over the compared frames (those with enough reliable flow): `moving`, start-frame pixels that move
        independently in at least half of the pairs where their flow is reliable; `vacated`, those vacated in at
        least `vacated_min_pairs` pairs; `static`, those static in `min_static_pairs` and never vacated; `pairs`,
        each compared frame's own evidence."""
        p = self.params
        gray = [cv2.cvtColor(frame, cv2.COLOR_RGB2GRAY) for frame in clip.frames]
        votes, reliable_pairs, vacated_pairs, static_pairs = (np.zeros(gray[0].shape) for _ in range(4))
        known = np.isfinite(depth[0]) & (depth[0] > 0)
        pairs = []
        for k in sorted({max(1, round(f * (clip.num_frames - 1))) for f in p.pair_fractions}):
            pair = independent_motion(gray[0], gray[k], depth[0], depth[k], clip.intrinsics, p)
            if pair.reliable.sum() < p.min_reliable_fraction * known.sum():
                continue  # too little flow survives the check to fit the camera: the pair would mislead
            votes += pair.moving
            reliable_pairs += pair.reliable
            vacated_pairs += pair.vacated
            static_pairs += pair.static
            pairs.append((k, pair))
        static = (static_pairs >= p.min_static_pairs) & (vacated_pairs == 0)
        return MotionEvidence((votes > 0) & (votes >= 0.5 * reliable_pairs), reliable_pairs,
                              vacated_pairs >= p.vacated_min_pairs, static, pairs=tuple(pairs))

    def segment(self, clip: ClipInput, depth: np.ndarray) -> np.ndarray:
        """The region most likely the manipulated object (`chosen`), cleared of static pixels and grown to the
        whole object by its own motion (`completed`)."""
        evidence = self.evidence(clip, depth)
        hand = None
        if clip.hand_masks is not None and np.any(clip.hand_masks[0]):
            hand = np.asarray(clip.hand_masks[0], dtype=bool)
        region = self.chosen(evidence, hand, depth[0])
        if not self.params.complete_object or not region.any():
            return region
        return self.completed(region, evidence, clip, depth, hand)

    def chosen(self, evidence: MotionEvidence, hand: np.ndarray | None, depth0: np.ndarray) -> np.ndarray:
        """The footprint the object left, with the moving component it touches; else the moving component: with
        hand masks, the hand's pixels are excluded and the biggest component touching the hand (discounted by its
        depth behind the hand) wins; without (or when none touches the hand), the biggest region near the image
        centre, discounted at the image border and by its depth behind the nearest candidate. Components are sized
        by their pixels that are not static."""
        p = self.params
        moving = self._cleaned(evidence.moving, hand, p.opening_px)
        vacated = self._cleaned(evidence.vacated, hand, 1, close=False)  # footprints of small objects are small
        count, labels, stats, _ = cv2.connectedComponentsWithStats(vacated, connectivity=8)
        areas = stats[:, cv2.CC_STAT_AREA]
        footprints = [k for k in range(1, count) if areas[k] >= p.min_vacated_px]
        mask = self._moving_component(moving, hand, depth0, evidence.static)
        if not footprints:
            return mask
        # The footprint the object left is the surest evidence: the moving component when it overlaps it (flow
        # covers the whole object), joined by the footprint; else the biggest footprint alone.
        touching = np.intersect1d(np.unique(labels[mask]), footprints)
        footprint = np.isin(labels, touching)
        if len(touching) and mask.sum() <= p.max_moving_per_vacated * footprint.sum():
            return mask | footprint
        if len(touching):
            return footprint  # the moving component is mostly something else (the arm, a flow halo)
        return labels == max(footprints, key=lambda k: areas[k])

    def completed(self, region: np.ndarray, evidence: MotionEvidence, clip: ClipInput, depth: np.ndarray,
                  hand: np.ndarray | None) -> np.ndarray:
        """`region` without its static pixels (unless that leaves under `min_core_fraction` of it: then the
        evidence cannot tell), grown by the pixels the object's own rigid motion explains better than the camera's.

        Per compared frame k, the object's motion is the RANSAC Kabsch fit of the core's reliable flow lifted to 3D
        (as the camera's is of all reliable flow). Every start pixel near the core is moved by each motion, with its
        own depth, into frame k. A motion explains a pixel when frame k's depth there agrees and the grey levels
        around it correlate with the start frame's (`completion_patch_px` square, normalised correlation at least
        `min_correlation`, texture at least `min_texture_grey`): a single grey level would also match the table,
        which a slide or a put-down maps onto itself. A candidate votes for the object when the object's motion
        explains it while the camera's finds another depth; for the camera when only the camera's explains it;
        pairs where the two motions take it to the same spot do not vote."""
        p = self.params
        height, width = region.shape
        known = (np.isfinite(depth[0]) & (depth[0] > 0)).ravel()
        v, u = np.mgrid[0:height, 0:width]
        points = backproject(np.stack([u.ravel(), v.ravel()], axis=1).astype(np.float64),
                             np.where(known, depth[0].ravel(), 1.0), clip.intrinsics)
        core = region.ravel() & known & ~evidence.static.ravel()
        if core.sum() < max(1, p.min_core_fraction * (region.ravel() & known).sum()):
            core = region.ravel() & known
        if not core.any():
            return region  # no depth on the region: nothing to lift, nothing to grow by
        centre = np.median(points[core], axis=0)
        spread = np.percentile(np.linalg.norm(points[core] - centre, axis=1), 95)
        radius = float(np.clip(p.completion_extent * spread, *p.completion_radius_m))
        candidate = known & ~evidence.static.ravel() & (np.linalg.norm(points - centre, axis=1) < radius)
        if hand is not None:
            candidate &= ~hand.ravel()
        # The candidates' bounding window, padded by a patch: correlations are taken over whole patches
        rows, cols = np.nonzero((candidate | core).reshape(height, width))
        pad = p.completion_patch_px
        top, left = max(0, rows.min() - pad), max(0, cols.min() - pad)
        bottom, right = min(height, rows.max() + pad + 1), min(width, cols.max() + pad + 1)
        window = (slice(top, bottom), slice(left, right))
        index = np.ravel_multi_index(np.mgrid[window].reshape(2, -1), (height, width))
        shape = (bottom - top, right - left)
        grey0 = cv2.cvtColor(clip.frames[0], cv2.COLOR_RGB2GRAY)[window].astype(np.float32)
        object_votes, camera_votes = np.zeros(shape), np.zeros(shape)
        for k, pair in evidence.pairs:
            grey_k = cv2.cvtColor(clip.frames[k], cv2.COLOR_RGB2GRAY)
            fit = np.nonzero(core & pair.reliable.ravel())[0]
            target = pair.flow_target.reshape(-1, 2)[fit].astype(np.float64)
            z_k = sample_depth(depth[k], target)
            fit, target, z_k = fit[np.isfinite(z_k)], target[np.isfinite(z_k)], z_k[np.isfinite(z_k)]
            if len(fit) < 6:
                continue  # the object's flow is lost in this pair (occluded, turned away)
            motion = robust_kabsch(points[fit], backproject(target, z_k, clip.intrinsics), p.object_inlier_m)
            by_object = _Seen.under(motion, points[index], grey_k, depth[k], clip.intrinsics)
            by_camera = _Seen.under(pair.camera, points[index], grey_k, depth[k], clip.intrinsics)
            apart = ((np.linalg.norm(by_object.uv - by_camera.uv, axis=1) > p.residual_px)
                     | (np.abs(by_object.z - by_camera.z) > p.static_m)).reshape(shape)
            object_ok, camera_ok = (self._explains(seen, grey0) for seen in (by_object, by_camera))
            object_votes += apart & object_ok & by_camera.depth_differs(p).reshape(shape)
            camera_votes += apart & camera_ok & ~object_ok
        keep = np.zeros((height, width), dtype=bool)
        keep[window] = (object_votes >= 1) & (object_votes > camera_votes)
        keep &= candidate.reshape(height, width)
        keep |= core.reshape(height, width)
        count, labels = cv2.connectedComponents(keep.astype(np.uint8), connectivity=8)
        touching = np.unique(labels.ravel()[core])
        out = np.isin(labels, touching[touching > 0])
        return out & ~hand if hand is not None else out

    def _explains(self, seen: "_Seen", grey0: np.ndarray) -> np.ndarray:
        """(window shape) bool: depth agrees and the grey patches around each pixel correlate."""
        p = self.params
        predicted = seen.grey.reshape(grey0.shape)
        valid = np.isfinite(predicted).astype(np.float32)
        a, b = grey0 * valid, np.where(valid > 0, predicted, 0.0).astype(np.float32)
        size = (p.completion_patch_px, p.completion_patch_px)

        def box(x):
            return cv2.boxFilter(x, -1, size, normalize=False, borderType=cv2.BORDER_CONSTANT)

        n, sum_a, sum_b = box(valid), box(a), box(b)
        with np.errstate(invalid="ignore", divide="ignore"):
            var_a = box(a * a) - sum_a ** 2 / n
            var_b = box(b * b) - sum_b ** 2 / n
            correlation = (box(a * b) - sum_a * sum_b / n) / np.sqrt(var_a * var_b)
            textured = np.sqrt(var_a / n) >= p.min_texture_grey
        whole = n >= 0.8 * size[0] * size[1]
        return seen.depth_agrees(p).reshape(grey0.shape) & whole & textured & (correlation >= p.min_correlation)

    def _cleaned(self, pixels: np.ndarray, hand: np.ndarray | None, radius_px: int, close: bool = True) -> np.ndarray:
        """Hand pixels removed, speckle opened away (and small holes closed), (H, W) uint8."""
        p = self.params
        out = pixels.astype(np.uint8)
        if hand is not None and p.exclude_hands:
            out[hand] = 0
        kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * radius_px + 1, 2 * radius_px + 1))
        out = cv2.morphologyEx(out, cv2.MORPH_OPEN, kernel)
        if close:
            out = cv2.morphologyEx(out, cv2.MORPH_CLOSE, kernel)
        if hand is not None and p.exclude_hands:
            out[hand] = 0  # the closing may bridge over the hand
        return out

    def _moving_component(self, moving: np.ndarray, hand: np.ndarray | None, depth0: np.ndarray,
                          static: np.ndarray) -> np.ndarray:
        p = self.params
        count, labels, stats, centroids = cv2.connectedComponentsWithStats(moving, connectivity=8)
        # A component scores by its pixels that are not static: a flow halo is all static, an object is not.
        stats = stats.copy()
        stats[:, cv2.CC_STAT_AREA] = np.bincount(labels[~static], minlength=count)
        if hand is not None and p.hand_contact_px > 0:
            best = self._hand_adjacent(labels, count, stats, hand, depth0)
            if best:
                return labels == best
        height, width = moving.shape
        centre, half_diagonal = np.array([(width - 1) / 2, (height - 1) / 2]), np.hypot(width, height) / 2
        eligible = [label for label in range(1, count)
                    if stats[label, cv2.CC_STAT_AREA] >= p.min_area_fraction * height * width]
        z0 = np.where(np.isfinite(depth0) & (depth0 > 0), depth0, np.nan)
        median_z = {}
        if p.depth_scale_m > 0:
            for label in eligible:
                z = z0[labels == label]
                median_z[label] = float(np.nanmedian(z)) if np.isfinite(z).any() else np.inf
        nearest_z = min(median_z.values(), default=np.inf)
        best, best_score = 0, 0.0
        for label in eligible:
            area = stats[label, cv2.CC_STAT_AREA]
            # Egocentric framing: the manipulated object sits near the centre; a big region at the border is
            # more likely the other hand or a passer-by.
            distance = np.linalg.norm(centroids[label] - centre) / half_diagonal
            score = area / (1.0 + (2.0 * distance) ** 2)
            x, y, w, h = stats[label, :4]
            if p.border_discount < 1 and (x == 0 or y == 0 or x + w == width or y + h == height):
                score *= p.border_discount  # an arm entering the frame, the room swept in at the image's edge
            if label in median_z and np.isfinite(nearest_z):
                # The room behind the table seen moving through a flow error: deeper than the nearest candidate.
                score /= 1.0 + ((median_z[label] - nearest_z) / p.depth_scale_m) ** 2
            if score > best_score:
                best, best_score = label, score
        return labels == best if best else np.zeros_like(moving, dtype=bool)

    def _hand_adjacent(self, labels: np.ndarray, count: int, stats: np.ndarray, hand: np.ndarray,
                       depth0: np.ndarray) -> int:
        """The label of the best component touching the hand (grown by `hand_contact_px`), 0 if none."""
        p = self.params
        near = cv2.dilate(hand.astype(np.uint8), cv2.getStructuringElement(
            cv2.MORPH_ELLIPSE, (2 * p.hand_contact_px + 1, 2 * p.hand_contact_px + 1))) > 0
        z0 = np.where(np.isfinite(depth0) & (depth0 > 0), depth0, np.nan)
        hand_z = float(np.nanmedian(z0[hand])) if np.isfinite(z0[hand]).any() else np.nan
        best, best_score = 0, 0.0
        for label in np.unique(labels[near]):
            area = stats[label, cv2.CC_STAT_AREA]
            if label == 0 or area < p.min_hand_component_px:
                continue
            score = float(area)
            if p.hand_depth_scale_m > 0 and np.isfinite(hand_z):
                z = z0[labels == label]
                behind = max(0.0, float(np.nanmedian(z)) - hand_z) if np.isfinite(z).any() else np.inf
                score /= 1.0 + (behind / p.hand_depth_scale_m) ** 2
            if score > best_score:
                best, best_score = int(label), score
        return best
