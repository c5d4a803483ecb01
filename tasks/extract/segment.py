"""Stage 2, segmentation: the manipulated object's mask on the start frame, (H, W) bool."""
from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from tasks.extract.clip import ClipInput, Intrinsics
from tasks.extract.errors import MissingInputError
from tasks.extract.geometry import backproject, project, sample_depth
from tasks.extract.rotate import robust_kabsch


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


@dataclass(frozen=True)
class MotionEvidence:
    """Per start-frame pixel, over one or more frame pairs."""

    moving: np.ndarray  # (H, W) bool: flow the camera's motion does not explain
    reliable: np.ndarray  # (H, W) bool (one pair), or (H, W) count of pairs with reliable flow (merged)
    vacated: np.ndarray  # (H, W) bool (one pair), or count of pairs where the pixel was vacated (merged)


def independent_motion(gray0: np.ndarray, gray_k: np.ndarray, depth0: np.ndarray, depth_k: np.ndarray,
                       intrinsics: Intrinsics, params: MotionSegmenterParams) -> MotionEvidence:
    """Moving, reliable and vacated maps of the start frame for one frame pair.

    Dense flow 0 -> k is checked forward-backward (occluded pixels fail). The camera-induced motion is the rigid
    3D motion that explains most reliable flow: lift pixel p with its depth to X and its flow target with frame k's
    depth to X', RANSAC-fit X' = R X + t. A pixel moves independently when its flow target misses the projection of
    R X + t by more than `residual_px`; it is vacated when frame k's depth at that projection lies behind R X + t."""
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
        return MotionEvidence(nothing, nothing, nothing)
    camera = robust_kabsch(backproject(uv0[fit], z0[fit], intrinsics), backproject(uv_k[fit], z_k, intrinsics),
                           params.rigid_inlier_m)
    expected = camera.apply(backproject(uv0, z0, intrinsics))
    predicted = project(expected, intrinsics)
    residual = np.linalg.norm(uv_k - predicted, axis=1).reshape(height, width)
    # The nearest surface around the predicted spot, so that a pixel-off prediction at a depth edge (the table's
    # rim, an object's silhouette) does not read as vacated; unknown depth stays unknown.
    known_k = np.isfinite(depth_k) & (depth_k > 0)
    nearest = cv2.erode(np.where(known_k, depth_k, np.inf).astype(np.float32), np.ones((5, 5), np.uint8))
    seen = np.where(np.isfinite(sample_depth(depth_k, predicted, np.inf)),
                    sample_depth(np.where(np.isfinite(nearest), nearest, 0.0), predicted, np.inf), np.nan)
    with np.errstate(invalid="ignore"):
        behind = (seen - expected[:, 2]) > np.maximum(params.vacated_m, params.vacated_fraction * expected[:, 2])
    return MotionEvidence(reliable & (residual > params.residual_px), reliable, behind.reshape(height, width) & known0)


class MotionSegmenter:
    """Classical segmentation by independent motion: the manipulated object is the biggest region near the image
    centre whose optical flow the camera's own (rigid, depth-predicted) motion does not explain."""

    name = "motion"

    def __init__(self, params: MotionSegmenterParams = MotionSegmenterParams()):
        self.params = params

    def evidence(self, clip: ClipInput, depth: np.ndarray) -> MotionEvidence:
        """Over the compared frames (those with enough reliable flow): `moving`, start-frame pixels that move
        independently in at least half of the pairs where their flow is reliable; `vacated`, those vacated in at
        least `vacated_min_pairs` pairs."""
        p = self.params
        gray = [cv2.cvtColor(frame, cv2.COLOR_RGB2GRAY) for frame in clip.frames]
        votes, reliable_pairs, vacated_pairs = (np.zeros(gray[0].shape) for _ in range(3))
        known = np.isfinite(depth[0]) & (depth[0] > 0)
        for k in sorted({max(1, round(f * (clip.num_frames - 1))) for f in p.pair_fractions}):
            pair = independent_motion(gray[0], gray[k], depth[0], depth[k], clip.intrinsics, p)
            if pair.reliable.sum() < p.min_reliable_fraction * known.sum():
                continue  # too little flow survives the check to fit the camera: the pair would mislead
            votes += pair.moving
            reliable_pairs += pair.reliable
            vacated_pairs += pair.vacated
        return MotionEvidence((votes > 0) & (votes >= 0.5 * reliable_pairs), reliable_pairs,
                              vacated_pairs >= p.vacated_min_pairs)

    def segment(self, clip: ClipInput, depth: np.ndarray) -> np.ndarray:
        """The moving component most likely the manipulated object: with hand masks, the hand's pixels are excluded
        and the biggest component touching the hand (discounted by its depth behind the hand) wins; without (or
        when none touches the hand), the biggest region near the image centre, discounted at the image border and
        by its depth behind the nearest candidate."""
        p = self.params
        evidence = self.evidence(clip, depth)
        hand = None
        if clip.hand_masks is not None and np.any(clip.hand_masks[0]):
            hand = np.asarray(clip.hand_masks[0], dtype=bool)
        moving = self._cleaned(evidence.moving, hand, p.opening_px)
        vacated = self._cleaned(evidence.vacated, hand, 1, close=False)  # footprints of small objects are small
        count, labels, stats, _ = cv2.connectedComponentsWithStats(vacated, connectivity=8)
        areas = stats[:, cv2.CC_STAT_AREA]
        footprints = [k for k in range(1, count) if areas[k] >= p.min_vacated_px]
        mask = self._moving_component(moving, hand, depth[0])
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

    def _moving_component(self, moving: np.ndarray, hand: np.ndarray | None, depth0: np.ndarray) -> np.ndarray:
        p = self.params
        count, labels, stats, centroids = cv2.connectedComponentsWithStats(moving, connectivity=8)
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
