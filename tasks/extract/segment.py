"""Stage 2, segmentation: the manipulated object's mask on the start frame, (H, W) bool."""
from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from tasks.camera.pinhole import Intrinsics, backproject, project, sample_depth
from tasks.errors import MissingInputError
from tasks.extract.clip import ClipInput
from tasks.extract.rotate import RobustFit, robust_kabsch
from tasks.geometry import rigid, transform_points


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
    """The motion segmenter's knobs; what each is for and how its default was chosen: docs/extraction.md."""

    pair_fractions: tuple[float, ...] = (0.25, 0.5, 0.75, 1.0)  # frames compared with the start, window fractions
    residual_px: float = 2.0  # flow farther than this from the camera-induced flow is independent motion
    forward_backward_px: float = 1.0  # flow that does not return within this is unreliable (occlusions)
    min_reliable_fraction: float = 0.1  # a pair with less reliable flow (of pixels with depth) is skipped
    rigid_inlier_m: float = 0.015  # RANSAC inlier distance of the camera-induced (background) 3D motion
    fit_stride_px: int = 4  # pixels sampled for the rigid fit
    opening_px: int = 2  # removes speckle before picking a component
    depth_step_m: float = 0.03  # a component's pixels this near (opening_px) a bigger depth step do not count
    min_component_px: int = 30  # smaller components are noise (objects 20-60 px across are hundreds of pixels)
    max_reach_m: float = 1.5  # moving pixels farther from the eyes are the room: no hand reaches them
    exclude_hands: bool = True  # the clip's hand pixels are never the object (no margin)
    hand_contact_px: int = 3  # a moving component this close to the hand is preferred (0: no preference)
    hand_depth_scale_m: float = 0.15  # a hand-adjacent component d m behind the hand: area / (1 + (d / this)^2)
    border_discount: float = 0.1  # a component touching the edge of the view scores this times (1: off)
    depth_scale_m: float = 0.3  # centre rule: d m deeper than the nearest candidate: / (1 + (d / this)^2) (0: off)
    vacated_m: float = 0.004  # vacated: the predicted spot shows a surface this much farther ...
    vacated_fraction: float = 0.01  # ... or this share of the depth farther, whichever is more
    vacated_min_pairs: int = 2  # a pixel is vacated when it is in this many compared frames
    min_vacated_px: int = 8  # smaller footprints are noise
    max_moving_per_vacated: float = 4.0  # a moving component this many times its footprint is not the object alone
    static_m: float = 0.01  # static: the predicted spot's depth within this ...
    static_fraction: float = 0.02  # ... or this share of the depth, whichever is more ...
    static_grey: float = 20.0  # ... and its grey level within this
    min_static_pairs: int = 2  # a pixel is static when it is in this many compared frames and never vacated
    complete_object: bool = True  # clear the chosen region of static pixels and grow it by its own rigid motion
    completion_extent: float = 2.5  # completion candidates lie within this many times the region's own radius ...
    completion_radius_m: tuple[float, float] = (0.03, 0.25)  # ... clipped to these metres
    completion_rounds: int = 8  # the grown region is grown again, its radius with it, until it stops growing
    # after tracking, the completion again with the object's tracked motion over this many frames (0: off)
    tracked_completion_frames: int = 8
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
    def under(cls, k_from_start: np.ndarray, points: np.ndarray, gray_k: np.ndarray, depth_k: np.ndarray,
              intrinsics: Intrinsics) -> "_Seen":
        moved = transform_points(k_from_start, points)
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

    def vacated(self, p: MotionSegmenterParams) -> np.ndarray:
        """Frame k shows a farther surface there: what was at the point left."""
        return np.isfinite(self.depth) & _farther(self.depth, self.z, p)


def _farther(seen: np.ndarray, z: np.ndarray, p: MotionSegmenterParams) -> np.ndarray:
    """The depth `seen` lies behind z by more than `vacated_m` or `vacated_fraction` of z, whichever is more."""
    with np.errstate(invalid="ignore"):
        return (seen - z) > np.maximum(p.vacated_m, p.vacated_fraction * z)


def independent_motion(gray0: np.ndarray, gray_k: np.ndarray, depth0: np.ndarray, depth_k: np.ndarray,
                       intrinsics: Intrinsics, params: MotionSegmenterParams,
                       features0: Features | None = None) -> MotionEvidence:
    """Moving, reliable, vacated and static maps of the start frame for one frame pair.

    Dense flow 0 -> k (`checked_flow`, straight or through the image's homography) is checked forward-backward
    (occluded pixels fail). The camera-induced motion is the rigid 3D motion that explains most reliable flow: lift
    pixel p with its depth to X and its flow target with frame k's depth to X', RANSAC-fit X' = R X + t. A pixel
    moves independently when its flow target misses the projection of R X + t by more than `residual_px`; it is
    vacated when frame k's depth at that projection lies behind R X + t, static when frame k shows the same depth
    and grey level there. `features0`: the start frame's `sift_features`, where the caller compares it with
    several frames (computed here otherwise)."""
    height, width = gray0.shape
    known0 = np.isfinite(depth0) & (depth0 > 0)
    # frame k seen from the start camera's view: DIS's coarse-to-fine search reaches only so far, and a head turning
    # in the window slides (and turns, and foreshortens) the image farther; where it barely moved, the warp's
    # resampling only blurs: the flow the forward-backward check trusts more is kept
    target, reliable = max((checked_flow(gray0, gray_k, h, params.forward_backward_px)
                            for h in (np.eye(3), camera_homography(sift_features(gray0) if features0 is None
                                                                   else features0, sift_features(gray_k)))),
                           key=lambda flow: int((flow[1] & known0).sum()))
    reliable &= known0
    target_u, target_v = target[..., 0], target[..., 1]
    v, u = np.mgrid[0:height, 0:width].astype(np.float32)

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
    seen_static = _Seen.under(rigid(camera.rotation, camera.translation), backproject(uv0, z0, intrinsics), gray_k,
                              depth_k, intrinsics)
    predicted = seen_static.uv
    residual = np.linalg.norm(uv_k - predicted, axis=1).reshape(height, width)
    # The nearest surface around the predicted spot, so that a pixel-off prediction at a depth edge (the table's
    # rim, an object's silhouette) does not read as vacated; unknown depth stays unknown.
    known_k = np.isfinite(depth_k) & (depth_k > 0)
    nearest = cv2.erode(np.where(known_k, depth_k, np.inf).astype(np.float32), np.ones((5, 5), np.uint8))
    seen = np.where(np.isfinite(seen_static.depth),
                    sample_depth(np.where(np.isfinite(nearest), nearest, 0.0), predicted, np.inf), np.nan)
    behind = _farther(seen, seen_static.z, params)
    static = seen_static.agrees(gray0.reshape(-1).astype(np.float32), params).reshape(height, width)
    return MotionEvidence(reliable & (residual > params.residual_px), reliable, behind.reshape(height, width) & known0,
                          static & known0, camera, np.stack([target_u, target_v], axis=2))


def checked_flow(gray0: np.ndarray, gray_k: np.ndarray, homography: np.ndarray,
                 forward_backward_px: float) -> tuple[np.ndarray, np.ndarray]:
    """Dense flow 0 -> k through `homography` (start pixels -> frame k): frame k warped into the start view, DIS
    flow to it forward and back. (H, W, 2) where each start pixel lands in frame k, and (H, W) bool where the
    backward flow returns within `forward_backward_px` and the pixel lands inside frame k."""
    height, width = gray0.shape
    identity = np.allclose(homography, np.eye(3))
    warped_k = gray_k if identity else cv2.warpPerspective(gray_k, homography, (width, height),
                                                           flags=cv2.WARP_INVERSE_MAP | cv2.INTER_LINEAR)
    dis = cv2.DISOpticalFlow_create(cv2.DISOPTICAL_FLOW_PRESET_MEDIUM)
    forward = dis.calc(gray0, warped_k, None)
    backward = dis.calc(warped_k, gray0, None)
    v, u = np.mgrid[0:height, 0:width].astype(np.float32)
    warped_u, warped_v = u + forward[..., 0], v + forward[..., 1]
    backward_at_target = cv2.remap(backward, warped_u, warped_v, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT,
                                   borderValue=(np.nan, np.nan))
    with np.errstate(invalid="ignore"):
        reliable = np.linalg.norm(forward + backward_at_target, axis=2) < forward_backward_px
    if identity:
        return np.stack([warped_u, warped_v], axis=2), reliable
    inside = cv2.warpPerspective(np.ones_like(gray_k), homography, (width, height),
                                 flags=cv2.WARP_INVERSE_MAP | cv2.INTER_NEAREST)
    reliable &= cv2.remap(cv2.erode(inside, np.ones((5, 5), np.uint8)), warped_u, warped_v, cv2.INTER_NEAREST,
                          borderMode=cv2.BORDER_CONSTANT, borderValue=0) > 0
    target = cv2.perspectiveTransform(np.stack([warped_u, warped_v], axis=2).reshape(-1, 1, 2).astype(np.float64),
                                      homography)
    return target.reshape(height, width, 2).astype(np.float32), reliable


Features = tuple[np.ndarray, np.ndarray | None]  # (N, 2) keypoint positions, (N, 128) SIFT descriptors


def sift_features(gray: np.ndarray) -> Features:
    keys, descriptors = cv2.SIFT_create(nfeatures=2000).detectAndCompute(gray, None)
    return np.float64([key.pt for key in keys]).reshape(-1, 2), descriptors


def camera_homography(features0: Features, features_k: Features, min_matches: int = 12) -> np.ndarray:
    """(3, 3) start-frame pixels -> frame k: the homography of the most SIFT matches (Lowe's ratio test, RANSAC),
    the image's motion under the camera's turn; the identity where too few features match."""
    (points0, desc0), (points_k, desc_k) = features0, features_k
    if desc0 is None or desc_k is None or len(points0) < min_matches or len(points_k) < min_matches:
        return np.eye(3)
    pairs = cv2.BFMatcher(cv2.NORM_L2).knnMatch(desc0, desc_k, k=2)
    good = [m for m, n in (pair for pair in pairs if len(pair) == 2) if m.distance < 0.75 * n.distance]
    if len(good) < min_matches:
        return np.eye(3)
    a = points0[[m.queryIdx for m in good]]
    b = points_k[[m.trainIdx for m in good]]
    homography, inliers = cv2.findHomography(a, b, cv2.RANSAC, 3.0)
    if homography is None or inliers.sum() < min_matches:
        return np.eye(3)
    return homography


def disk(radius_px: int) -> np.ndarray:
    """The round structuring element of a dilation, erosion or opening by `radius_px` pixels."""
    return cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * radius_px + 1, 2 * radius_px + 1))


def _known_depth(depth0: np.ndarray) -> np.ndarray:
    """(H, W) depth with NaN where it is unknown (missing or not positive)."""
    return np.where(np.isfinite(depth0) & (depth0 > 0), depth0, np.nan)


def _cleaned(pixels: np.ndarray, hand: np.ndarray | None, radius_px: int, p: MotionSegmenterParams,
             close: bool = True) -> np.ndarray:
    """Hand pixels removed, speckle opened away (and small holes closed), (H, W) uint8."""
    out = pixels.astype(np.uint8)
    if hand is not None and p.exclude_hands:
        out[hand] = 0
    kernel = disk(radius_px)
    out = cv2.morphologyEx(out, cv2.MORPH_OPEN, kernel)
    if close:
        out = cv2.morphologyEx(out, cv2.MORPH_CLOSE, kernel)
    if hand is not None and p.exclude_hands:
        out[hand] = 0  # the closing may bridge over the hand
    return out


def view_edge(frames: np.ndarray) -> np.ndarray:
    """(H, W) bool: the pixels at the edge of the view, the image border and those next to where no frame shows
    anything (outside an undistorted fisheye's circle); what touches it reaches in from beyond the view (the arm)."""
    outside = frames[0].max(axis=2) == 0  # then only those pixels through the other frames: most never are black
    outside[outside] = frames[:, outside].max(axis=(0, 2)) == 0
    edge = cv2.dilate(outside.astype(np.uint8), disk(1)) > 0
    edge[0, :] = edge[-1, :] = edge[:, 0] = edge[:, -1] = True
    return edge


def distance_from_camera(depth0: np.ndarray, intrinsics: Intrinsics) -> np.ndarray:
    """(H, W) metres from the camera centre to each pixel's surface (NaN where the depth is unknown)."""
    height, width = depth0.shape
    v, u = np.mgrid[0:height, 0:width]
    rays = backproject(np.stack([u.ravel(), v.ravel()], axis=1).astype(np.float64), np.ones(u.size), intrinsics)
    return np.linalg.norm(rays, axis=1).reshape(height, width) * _known_depth(depth0)


def _at_edge(labels: np.ndarray, count: int, edge: np.ndarray) -> np.ndarray:
    """(count,) bool: which labels have a pixel on `edge`."""
    return np.bincount(labels[edge], minlength=count) > 0


def _hand_adjacent(labels: np.ndarray, stats: np.ndarray, at_edge: np.ndarray, hand: np.ndarray, depth0: np.ndarray,
                   p: MotionSegmenterParams) -> int:
    """The label of the best component touching the hand (grown by `hand_contact_px`), 0 if none."""
    near = cv2.dilate(hand.astype(np.uint8), disk(p.hand_contact_px)) > 0
    z0 = _known_depth(depth0)
    hand_z = float(np.nanmedian(z0[hand])) if np.isfinite(z0[hand]).any() else np.nan
    best, best_score = 0, 0.0
    for label in np.unique(labels[near]):
        area = stats[label, cv2.CC_STAT_AREA]
        if label == 0 or area < p.min_component_px or at_edge[label]:
            continue  # touching the hand and the edge of the view: the rest of a partly marked arm
        score = float(area)
        if p.hand_depth_scale_m > 0 and np.isfinite(hand_z):
            z = z0[labels == label]
            behind = max(0.0, float(np.nanmedian(z)) - hand_z) if np.isfinite(z).any() else np.inf
            score /= 1.0 + (behind / p.hand_depth_scale_m) ** 2
        if score > best_score:
            best, best_score = int(label), score
    return best


def _centre_weights(centroids: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
    """(count,) 1 / (1 + (2 d)^2) per component, d its centroid's distance from the image centre over the half
    diagonal. Egocentric framing: the manipulated object sits near the centre; a big region at the border is more
    likely the other hand or a passer-by."""
    height, width = shape
    centre, half_diagonal = np.array([(width - 1) / 2, (height - 1) / 2]), np.hypot(width, height) / 2
    return 1.0 / (1.0 + (2.0 * np.linalg.norm(centroids - centre, axis=1) / half_diagonal) ** 2)


def _central(labels: np.ndarray, count: int, stats: np.ndarray, centroids: np.ndarray, at_edge: np.ndarray,
             depth0: np.ndarray, p: MotionSegmenterParams) -> int:
    """The label of the best component by the centre rule (`border_discount`, `depth_scale_m`), 0 if none is big
    enough."""
    centred = _centre_weights(centroids, labels.shape)
    eligible = [label for label in range(1, count) if stats[label, cv2.CC_STAT_AREA] >= p.min_component_px]
    z0 = _known_depth(depth0)
    median_z = {}
    if p.depth_scale_m > 0:
        for label in eligible:
            z = z0[labels == label]
            median_z[label] = float(np.nanmedian(z)) if np.isfinite(z).any() else np.inf
    # the nearest of the candidates inside the view: the arm reaching in is nearer than anything it reaches for
    inside = [median_z[label] for label in median_z if not at_edge[label]]
    nearest_z = min(inside or median_z.values(), default=np.inf)
    best, best_score = 0, 0.0
    for label in eligible:
        score = stats[label, cv2.CC_STAT_AREA] * centred[label]
        if at_edge[label]:
            score *= p.border_discount  # an arm entering the view, the room swept in at the image's edge
        if label in median_z and np.isfinite(nearest_z):
            # The room behind the table seen moving through a flow error: deeper than the nearest candidate.
            score /= 1.0 + (max(0.0, median_z[label] - nearest_z) / p.depth_scale_m) ** 2
        if score > best_score:
            best, best_score = label, score
    return best


def depth_steps(depth0: np.ndarray, p: MotionSegmenterParams) -> np.ndarray:
    """(H, W) bool: pixels within `opening_px` of a depth step over `depth_step_m` (unknown depth counts as far)."""
    z = np.nan_to_num(_known_depth(depth0), nan=1e3).astype(np.float32)
    kernel = disk(p.opening_px)
    return (cv2.dilate(z, kernel) - cv2.erode(z, kernel)) > p.depth_step_m


def moving_component(moving: np.ndarray, hand: np.ndarray | None, depth0: np.ndarray, static: np.ndarray,
                     edge: np.ndarray, p: MotionSegmenterParams) -> np.ndarray:
    """(H, W) bool: the component of `moving` (uint8) most likely the object, by the hand rule, else the centre
    rule; empty when none qualifies."""
    count, labels, stats, centroids = cv2.connectedComponentsWithStats(moving, connectivity=8)
    # A component scores by its pixels that are not static, nor at a depth step: a flow halo is all static, and
    # dense flow smooths over depth edges (a strip along the table's rim), while an object has an inside.
    stats = stats.copy()
    stats[:, cv2.CC_STAT_AREA] = np.bincount(labels[~static & ~depth_steps(depth0, p)], minlength=count)
    at_edge = _at_edge(labels, count, edge) if p.border_discount < 1 else np.zeros(count, dtype=bool)
    if hand is not None and p.hand_contact_px > 0:
        best = _hand_adjacent(labels, stats, at_edge, hand, depth0, p)
        if best:
            return labels == best
    best = _central(labels, count, stats, centroids, at_edge, depth0, p)
    return labels == best if best else np.zeros_like(moving, dtype=bool)


def _taken_later(labels: np.ndarray, footprints: list[int],
                 pairs: tuple[tuple[int, MotionEvidence], ...]) -> list[int]:
    """The footprints at rest in an earlier compared frame that are vacated in a later one (most of their pixels
    static, then vacated): an object rests until its action starts, while what is vacated from the first compared
    frame on was moving all along (the hand reaching for it)."""
    later = []
    for k in footprints:
        pixels = labels == k
        rested = False
        for _, pair in pairs:
            if rested and pair.vacated[pixels].mean() > 0.5:
                later.append(k)
                break
            rested = rested or pair.static[pixels].mean() > 0.5
    return later


def with_footprint(mask: np.ndarray, vacated: np.ndarray, moving: np.ndarray, edge: np.ndarray,
                   p: MotionSegmenterParams, pairs: tuple[tuple[int, MotionEvidence], ...] = ()) -> np.ndarray:
    """The moving component `mask` judged by the footprints in `vacated` (uint8), the surest evidence: the mask
    joined by the footprint it overlaps (flow covers the whole object), or that footprint alone when the mask is
    mostly something else, or, when it overlaps none, the footprint of most pixels weighted as the centre rule
    weighs them; the mask when there is no footprint. A footprint joined to the edge of the view by what moves
    (`moving`, uint8) is where the arm was, reaching in from beyond: it counts only when nothing else moved.

    The window can open while the hand still reaches for the object (the hand in view at rest before): then the
    region found moved from the first compared frame on, while the object's footprint, at rest in the compared
    frames (`pairs`) before its action starts, is vacated only in later ones (`_taken_later`). Where such a
    footprint lies out of the completion's reach of the region (`completion_extent` times its radius) and no part
    of the region rested so, the region is the hand, and that footprint the object."""
    count, labels, stats, centroids = cv2.connectedComponentsWithStats(vacated, connectivity=8)
    areas = stats[:, cv2.CC_STAT_AREA]
    footprints = [k for k in range(1, count) if areas[k] >= p.min_vacated_px]
    if p.border_discount < 1 and footprints:
        reach_count, reach = cv2.connectedComponents(((vacated > 0) | (moving > 0)).astype(np.uint8), connectivity=8)
        reaching = np.isin(reach, np.nonzero(_at_edge(reach, reach_count, edge))[0]) & (reach > 0)
        inside = [k for k in footprints if not reaching[labels == k].any()]
        footprints = inside if inside or mask.any() else footprints
    if not footprints:
        return mask
    touching = np.intersect1d(np.unique(labels[mask]), footprints)
    footprint = np.isin(labels, touching)
    centred = _centre_weights(centroids, labels.shape)
    if len(touching) and mask.sum() <= p.max_moving_per_vacated * footprint.sum():
        region = mask | footprint
    elif len(touching):
        region = footprint  # the moving component is mostly something else (the arm, a flow halo)
    else:
        region = labels == max(footprints, key=lambda k: areas[k] * centred[k])  # by the centre rule's weight
    later = _taken_later(labels, footprints, pairs)
    if not later or any(region[labels == k].any() for k in later):
        return region  # it rested, then left: the object
    reach = p.completion_extent * np.sqrt(region.sum() / np.pi)
    outside = cv2.distanceTransform((~region).astype(np.uint8), cv2.DIST_L2, 5)
    if any(outside[labels == k].min() <= reach for k in later):
        return region  # a footprint the completion reaches from the region: the rest of the object
    # the region moved from the first compared frame on, while an object out of its reach rested, then left: the
    # region is the hand reaching for it
    return labels == max(later, key=lambda k: areas[k] * centred[k])


def patch_explains(seen: _Seen, grey0: np.ndarray, p: MotionSegmenterParams) -> np.ndarray:
    """(window shape) bool: depth agrees and the grey patches around each pixel correlate."""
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


def _core(region: np.ndarray, known: np.ndarray, static: np.ndarray, p: MotionSegmenterParams) -> np.ndarray:
    """(H*W,) bool: the region's pixels with depth, cleared of static ones unless that leaves under
    `min_core_fraction` of it (then the evidence cannot tell)."""
    core = region & known & ~static
    if core.sum() < max(1, p.min_core_fraction * (region & known).sum()):
        return region & known
    return core


def _candidates(points: np.ndarray, core: np.ndarray, known: np.ndarray, static: np.ndarray,
                hand: np.ndarray | None, p: MotionSegmenterParams) -> np.ndarray:
    """(H*W,) bool: non-static pixels with depth, off the hand, within `completion_extent` times the core's radius
    (95th percentile, clipped to `completion_radius_m`) of its median point."""
    centre = np.median(points[core], axis=0)
    spread = np.percentile(np.linalg.norm(points[core] - centre, axis=1), 95)
    radius = float(np.clip(p.completion_extent * spread, *p.completion_radius_m))
    candidate = known & ~static & (np.linalg.norm(points - centre, axis=1) < radius)
    return candidate & ~hand.ravel() if hand is not None else candidate


def _padded_window(pixels: np.ndarray, pad: int) -> tuple[slice, slice]:
    """The bounding window of (H, W) `pixels`, padded by `pad` within the image."""
    height, width = pixels.shape
    rows, cols = np.nonzero(pixels)
    return (slice(max(0, rows.min() - pad), min(height, rows.max() + pad + 1)),
            slice(max(0, cols.min() - pad), min(width, cols.max() + pad + 1)))


def _pair_votes(points: np.ndarray, core: np.ndarray, index: np.ndarray, grey0: np.ndarray, grey_k: np.ndarray,
                depth_k: np.ndarray, pair: MotionEvidence, intrinsics: Intrinsics,
                p: MotionSegmenterParams) -> tuple[np.ndarray, np.ndarray] | None:
    """One compared frame k's (object votes, camera votes) over the window (`index`: its flat pixel indices,
    `grey0`: its start-frame grey levels), or None when the core's flow is lost in the pair (occluded, turned
    away)."""
    fit = np.nonzero(core & pair.reliable.ravel())[0]
    target = pair.flow_target.reshape(-1, 2)[fit].astype(np.float64)
    z_k = sample_depth(depth_k, target)
    fit, target, z_k = fit[np.isfinite(z_k)], target[np.isfinite(z_k)], z_k[np.isfinite(z_k)]
    if len(fit) < 6:
        return None
    motion = robust_kabsch(points[fit], backproject(target, z_k, intrinsics), p.object_inlier_m)
    return _motion_votes(points[index], grey0, grey_k, depth_k, rigid(motion.rotation, motion.translation),
                         rigid(pair.camera.rotation, pair.camera.translation), intrinsics, p)


def _motion_votes(points: np.ndarray, grey0: np.ndarray, grey_k: np.ndarray, depth_k: np.ndarray,
                  by_object_motion: np.ndarray, by_camera_motion: np.ndarray, intrinsics: Intrinsics,
                  p: MotionSegmenterParams) -> tuple[np.ndarray, np.ndarray]:
    """(object votes, camera votes) over a window of start pixels (`points`: lifted, `grey0`: their grey levels)
    from frame k, where the object's motion and the camera's take them (4x4, start camera -> frame k's camera)."""
    by_object = _Seen.under(by_object_motion, points, grey_k, depth_k, intrinsics)
    by_camera = _Seen.under(by_camera_motion, points, grey_k, depth_k, intrinsics)
    apart = ((np.linalg.norm(by_object.uv - by_camera.uv, axis=1) > p.residual_px)
             | (np.abs(by_object.z - by_camera.z) > p.static_m)).reshape(grey0.shape)
    object_ok, camera_ok = (patch_explains(seen, grey0, p) for seen in (by_object, by_camera))
    # a flat patch cannot correlate, but where the camera's motion finds the surface gone and the object's finds it
    # at its depth and grey level, the object took it along (a table under a slide stays where it was)
    object_ok |= (by_object.agrees(grey0.ravel(), p) & by_camera.vacated(p)).reshape(grey0.shape)
    return (apart & object_ok & by_camera.depth_differs(p).reshape(grey0.shape),
            apart & camera_ok & ~object_ok)


def _touching_core(keep: np.ndarray, core: np.ndarray) -> np.ndarray:
    """(H, W) bool: the connected components of `keep` that hold a core pixel (`core`: (H*W,))."""
    _, labels = cv2.connectedComponents(keep.astype(np.uint8), connectivity=8)
    touching = np.unique(labels.ravel()[core])
    return np.isin(labels, touching[touching > 0])


class MotionSegmenter:
    """Classical segmentation by independent motion: the manipulated object is the biggest region near the image
    centre whose optical flow the camera's own (rigid, depth-predicted) motion does not explain."""

    name = "motion"

    def __init__(self, params: MotionSegmenterParams = MotionSegmenterParams()):
        self.params = params
        # (lead-in, what arrived) of the latest clip: its completion by the tracked motion asks again after stage 4
        self._arrival: tuple[ClipInput, np.ndarray | None] | None = None

    def evidence(self, clip: ClipInput, depth: np.ndarray) -> MotionEvidence:
        """Over the compared frames (those with enough reliable flow): `moving`, start-frame pixels that move
        independently in at least half of the pairs where their flow is reliable; `vacated`, those vacated in at
        least `vacated_min_pairs` pairs; `static`, those static in `min_static_pairs` and never vacated; `pairs`,
        each compared frame's own evidence."""
        p = self.params
        compared = sorted({max(1, round(f * (clip.num_frames - 1))) for f in p.pair_fractions})
        gray = {k: cv2.cvtColor(clip.frames[k], cv2.COLOR_RGB2GRAY) for k in [0, *compared]}
        votes, reliable_pairs, vacated_pairs, static_pairs = (np.zeros(gray[0].shape) for _ in range(4))
        known = np.isfinite(depth[0]) & (depth[0] > 0)
        pairs = []
        features0 = sift_features(gray[0])  # the start frame is compared with every one of them
        for k in compared:
            pair = independent_motion(gray[0], gray[k], depth[0], depth[k], clip.intrinsics, p, features0)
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
        hand = self.hand(clip)
        region = self.chosen(evidence, hand, depth[0], view_edge(clip.frames),
                             distance_from_camera(depth[0], clip.intrinsics))
        if not self.params.complete_object or not region.any():
            return region
        return self.completed(region, evidence, clip, depth, hand)

    def hand(self, clip: ClipInput) -> np.ndarray | None:
        """The start frame's hand: the clip's hand labels where it has them, else what arrived before the start
        (`arrived`), else None."""
        if clip.hand_masks is not None and np.any(clip.hand_masks[0]):
            return np.asarray(clip.hand_masks[0], dtype=bool)
        if clip.lead_in is not None and clip.lead_in.depth is not None:
            if self._arrival is None or self._arrival[0] is not clip.lead_in:
                self._arrival = (clip.lead_in, self.arrived(clip.lead_in))
            return self._arrival[1]
        return None

    def arrived(self, lead_in: ClipInput) -> np.ndarray | None:
        """Start-frame pixels whose surface was not there in an earlier frame (`lead_in`: earlier frames, then the
        start frame): that frame shows a farther surface where the camera's motion puts them (the table the arm now
        covers), or their flow is not the camera's; over every earlier frame whose flow to the start can fit the
        camera. The object rests until the action starts, so this is the arm that came to it, which the hand labels
        would have marked. None when no pair fits or nothing came."""
        p = self.params
        gray = [cv2.cvtColor(frame, cv2.COLOR_RGB2GRAY) for frame in lead_in.frames]
        depth = np.asarray(lead_in.depth, dtype=np.float32)
        known = np.isfinite(depth[-1]) & (depth[-1] > 0)
        came = np.zeros(known.shape, dtype=bool)
        start_features = sift_features(gray[-1])
        for k in range(lead_in.num_frames - 1):
            pair = independent_motion(gray[-1], gray[k], depth[-1], depth[k], lead_in.intrinsics, p, start_features)
            if pair.reliable.sum() >= p.min_reliable_fraction * known.sum():
                came |= (pair.vacated | pair.moving) & ~pair.static
        came = cv2.morphologyEx(came.astype(np.uint8), cv2.MORPH_OPEN, disk(p.opening_px)) > 0
        return came if came.sum() >= p.min_vacated_px else None

    def chosen(self, evidence: MotionEvidence, hand: np.ndarray | None, depth0: np.ndarray, edge: np.ndarray,
               distance0: np.ndarray | None = None) -> np.ndarray:
        """The footprint the object left, with the moving component it touches; else the moving component: with
        hand masks, the hand's pixels are excluded and the biggest component touching the hand (discounted by its
        depth behind the hand) wins; without (or when none touches the hand), the biggest region near the image
        centre, discounted by its depth behind the nearest candidate. By either rule a component at the edge of the
        view (`edge`) is discounted (the hand rule skips it), and moving pixels out of reach (`distance0`, metres from
        the camera per pixel; None: no limit) are no candidates. Components are sized by their pixels that are
        neither static nor at a depth step."""
        p = self.params
        moving = evidence.moving
        if distance0 is not None:
            with np.errstate(invalid="ignore"):
                moving = moving & ~(distance0 > p.max_reach_m)
        moving = _cleaned(moving, hand, p.opening_px, p)
        vacated = _cleaned(evidence.vacated, hand, 1, p, close=False)  # footprints of small objects are small
        return with_footprint(moving_component(moving, hand, depth0, evidence.static, edge, p), vacated, moving, edge,
                              p, evidence.pairs)

    def completed(self, region: np.ndarray, evidence: MotionEvidence, clip: ClipInput, depth: np.ndarray,
                  hand: np.ndarray | None) -> np.ndarray:
        """`region` without its static pixels (unless that leaves under `min_core_fraction` of it: then the
        evidence cannot tell), grown by the pixels the object's own rigid motion explains better than the camera's.

        Per compared frame k, the object's motion is the RANSAC Kabsch fit of the core's reliable flow lifted to 3D
        (as the camera's is of all reliable flow). Every start pixel near the core is moved by each motion, with its
        own depth, into frame k. A motion explains a pixel when frame k's depth there agrees and the grey levels
        around it correlate with the start frame's (`completion_patch_px` square, normalised correlation at least
        `min_correlation`, texture at least `min_texture_grey`): a single grey level would also match the table,
        which a slide or a put-down maps onto itself. It also explains a pixel whose own grey level and depth agree
        there while the camera's motion finds a farther surface (the surface left with the object): so a flat
        patch of the object counts, and the table, which stays, does not. A candidate votes for the object when the
        object's motion explains it while the camera's finds another depth; for the camera when only the camera's
        explains it; pairs where the two motions take it to the same spot do not vote.

        The grown region is grown again, its radius with it, until it stops growing (at most `completion_rounds`):
        an object much bigger than its moving part is reached."""
        grey = {k: cv2.cvtColor(clip.frames[k], cv2.COLOR_RGB2GRAY) for k in [0, *(k for k, _ in evidence.pairs)]}
        points = _lifted(depth[0], clip.intrinsics)

        def votes(core: np.ndarray, index: np.ndarray, grey0: np.ndarray):
            for k, pair in evidence.pairs:
                pair_votes = _pair_votes(points, core, index, grey0, grey[k], depth[k], pair, clip.intrinsics,
                                         self.params)
                if pair_votes is not None:
                    yield pair_votes
        return _grown(region, points, depth[0], grey[0], evidence.static.ravel(), hand, votes, self.params)

    def tracked_completion(self, region: np.ndarray, clip: ClipInput, depth: np.ndarray,
                           motions: list[tuple[int, np.ndarray, np.ndarray]]) -> np.ndarray:
        """`region` grown as `completed` grows it, its votes cast by frames the object was tracked in: `motions`
        holds (k, object motion, camera motion), each 4x4 from start-camera points to frame k's camera.

        Before tracking the object's motion is fitted to the flow of the region's own pixels, which is lost where
        the object moves fast or far (a bottle lifted 50-100 px between the compared frames) and is missing over
        what did not move in the first place; the tracked motion holds over the whole clip. Static pixels are not
        known here: they vote for the camera. At most `tracked_completion_frames` of them vote, spread evenly over
        the list."""
        count = min(self.params.tracked_completion_frames, len(motions))
        if count <= 0:
            return region
        motions = [motions[i] for i in np.unique(np.round(np.linspace(0, len(motions) - 1, count)).astype(int))]
        grey = {k: cv2.cvtColor(clip.frames[k], cv2.COLOR_RGB2GRAY) for k in [0, *(k for k, _, _ in motions)]}
        points = _lifted(depth[0], clip.intrinsics)

        def votes(core: np.ndarray, index: np.ndarray, grey0: np.ndarray):
            for k, by_object, by_camera in motions:
                yield _motion_votes(points[index], grey0, grey[k], depth[k], by_object, by_camera, clip.intrinsics,
                                    self.params)
        unknown = np.zeros(region.size, dtype=bool)
        return _grown(region, points, depth[0], grey[0], unknown, self.hand(clip), votes, self.params)


def _lifted(depth0: np.ndarray, intrinsics: Intrinsics) -> np.ndarray:
    """(H*W, 3) every start-frame pixel lifted by its depth (by 1 m where it has none: masked out by the callers)."""
    height, width = depth0.shape
    v, u = np.mgrid[0:height, 0:width]
    known = np.isfinite(depth0) & (depth0 > 0)
    return backproject(np.stack([u.ravel(), v.ravel()], axis=1).astype(np.float64),
                       np.where(known, depth0, 1.0).ravel(), intrinsics)


def _grown(region: np.ndarray, points: np.ndarray, depth0: np.ndarray, grey0: np.ndarray, static: np.ndarray,
           hand: np.ndarray | None, votes, p: MotionSegmenterParams) -> np.ndarray:
    """The completion's rounds (`MotionSegmenter.completed`): `votes(core, window indices, window grey levels)`
    yields each frame's (object votes, camera votes) over the window."""
    height, width = region.shape
    known = (np.isfinite(depth0) & (depth0 > 0)).ravel()
    for _ in range(p.completion_rounds):
        core = _core(region.ravel(), known, static, p)
        if not core.any():
            return region  # no depth on the region: nothing to lift, nothing to grow by
        candidate = _candidates(points, core, known, static, hand, p)
        # correlations are taken over whole patches: the window holds a patch around every candidate
        window = _padded_window((candidate | core).reshape(height, width), p.completion_patch_px)
        index = np.ravel_multi_index(np.mgrid[window].reshape(2, -1), (height, width))
        window_grey = grey0[window].astype(np.float32)
        object_votes, camera_votes = np.zeros(window_grey.shape), np.zeros(window_grey.shape)
        for for_object, for_camera in votes(core, index, window_grey):
            object_votes += for_object
            camera_votes += for_camera
        keep = np.zeros((height, width), dtype=bool)
        keep[window] = (object_votes >= 1) & (object_votes > camera_votes)
        keep &= candidate.reshape(height, width)
        keep |= core.reshape(height, width)
        grown = _touching_core(keep, core)
        grown = grown & ~hand if hand is not None else grown
        stopped = grown.sum() <= region.sum()
        region = grown
        if stopped:
            break
    return region
