"""The stage interfaces, the configuration that names one backend per stage, and the registry that builds them.

Build the backends once per worker (learned ones load weights) and pass them to `extract` for every clip."""
from __future__ import annotations

import hashlib
import json
from dataclasses import asdict, dataclass, field
from typing import Callable, Protocol

import numpy as np

from tasks.errors import BackendError
from tasks.extract.action import NarrationBoundsParams, OpenAIBoundsParams
from tasks.extract.camera_motion import CameraMotion, ColoredICPCameraMotion, ColoredICPParams, SlamCameraMotion
from tasks.extract.clip import ClipInput
from tasks.extract.cotracker import CoTrackerParams
from tasks.extract.depth import SensorDepth
from tasks.extract.depth_anything import DepthAnythingParams
from tasks.extract.grounded_sam import GroundedSamParams
from tasks.extract.photometric import PhotometricParams
from tasks.extract.segment import MotionSegmenter, MotionSegmenterParams, OracleSegmenter
from tasks.extract.surface import SurfaceBridgeParams, SurfaceICPParams
from tasks.extract.track import KLTParams, KLTTracker, Tracks


class DepthEstimator(Protocol):
    name: str

    def estimate(self, clip: ClipInput) -> np.ndarray:
        """(T, H, W) float32 metric depth."""


class Segmenter(Protocol):
    name: str

    def segment(self, clip: ClipInput, depth: np.ndarray) -> np.ndarray:
        """(H, W) bool mask of the manipulated object on the start frame."""


class PointTracker(Protocol):
    name: str

    def track(self, frames: np.ndarray, points: np.ndarray) -> Tracks:
        """Follow start-frame points (N, 2) through frames (T, H, W, 3)."""


class CameraMotionEstimator(Protocol):
    name: str
    reads_tracks: bool  # False: the motion comes from elsewhere (dataset poses) and no background is tracked

    def estimate(self, clip: ClipInput, depth: np.ndarray, background: np.ndarray | None,
                 tracks: Tracks | None) -> CameraMotion:
        """start_from_camera per frame; `background` (T, H, W) bool marks static pixels, `tracks` background tracks
        (both None where `reads_tracks` is False)."""


@dataclass(frozen=True)
class PipelineParams:
    """The four stages' shared knobs; what each is for and how its default was chosen: docs/extraction.md."""

    max_object_points: int = 800  # the original's cap on tracked object points
    # About half the KLT window (9 px): closer points share most of their window, so their tracks' errors are
    # largely shared and a denser grid costs tracking time for little evidence (docs/extraction.md).
    object_point_spacing_px: int = 4
    max_background_points: int = 400
    mask_erosion_px: int = 2  # object points keep off the silhouette, where depth mixes object and table
    background_margin_px: int = 8  # background points and clouds keep this far from the object
    min_mask_pixels: int = 12  # small objects in egocentric views: a 512 px Aria frame shows an apple in ~50 px
    # with per-frame masks (oracle), a clip whose object comes into sight after its first frame starts where it is
    # seen (at least min_mask_pixels), unless that is later than this share of the window
    max_first_sight_fraction: float = 0.5
    min_object_points: int = 6  # 3 make a rigid fit; twice that leaves RANSAC a choice
    min_sampled_points: int = 40  # erode small masks less until this many start points (or as many as there are)
    min_kept_fraction: float = 0.5  # the original drops a clip when a frame keeps under half the start points
    reseed_fraction: float = 0.5  # chained fit: a new point set when the tracked one falls under this share
    chain_start_mask: bool = True  # start-mask segmenters chain over predicted masks; False: min_kept_fraction
    predicted_mask_tolerance_m: float = 0.01  # predicted mask: frame t's depth within this (+ 2%) of the surface
    max_gap_frames: int = 6  # 0.4 s at the ingest's 15 fps: a hand closing over the object during the grasp
    mask_slack_px: int = 0  # a point farther outside frame t's object mask has left the object
    min_background_points: int = 10
    rotation_inlier_m: float = 0.01  # RANSAC inlier distance of the rigid object fit
    min_inlier_fraction: float = 0.3  # of the points still used; RANSAC consensus of 30% within 1 cm is rigid


@dataclass(frozen=True)
class HandLabelParams:
    """Whether a segmenter other than the oracle still reads the hand labels of a dataset's mask sidecars (the
    synthetic corpus ships them, real datasets do not): they keep the hand out of the motion segmenter's region,
    of stage 1's evidence and of the tracked background (docs/extraction.md)."""

    enabled: bool = False  # off: the path other than the oracle's reads no sidecar at all, as on real data


@dataclass(frozen=True)
class LeadInParams:
    """Whether a clip carries a frame from before its start (`ClipInput.lead_in`): without hand labels, the motion
    segmenter keeps out of its region what the start frame shows that the earlier frame did not (the arm that came
    to the object, which then moves with it). On real data too: it reads only the video (docs/extraction.md)."""

    enabled: bool = True  # only the motion segmenter reads it (ExtractConfig.lead_in_s)
    # how long before the start: the reach to an object takes longer; the nearer frame for when the head turns too
    # fast for the flow to follow it over the longer lead
    seconds: tuple[float, ...] = (0.5, 0.25)


@dataclass(frozen=True)
class ExtractConfig:
    """One backend name per stage plus every knob. The defaults run offline on a CPU without weights."""

    segmenter: str = "oracle"
    depth: str = "sensor"
    tracker: str = "klt"
    camera_motion: str = "colored-icp"
    pipeline: PipelineParams = field(default_factory=PipelineParams)
    klt: KLTParams = field(default_factory=KLTParams)
    colored_icp: ColoredICPParams = field(default_factory=ColoredICPParams)
    surface_icp: SurfaceICPParams = field(default_factory=SurfaceICPParams)  # stage 4's refinement on the object
    surface_bridge: SurfaceBridgeParams = field(default_factory=SurfaceBridgeParams)  # stage 4 where tracks are lost
    photometric: PhotometricParams = field(default_factory=PhotometricParams)  # stage 4 refined by the object's pixels
    motion: MotionSegmenterParams = field(default_factory=MotionSegmenterParams)
    hand_labels: HandLabelParams = field(default_factory=HandLabelParams)  # the sidecars' hands without the oracle
    lead_in: LeadInParams = field(default_factory=LeadInParams)  # a frame before the start: where the arm came from
    depth_anything: DepthAnythingParams = field(default_factory=DepthAnythingParams)
    grounded_sam: GroundedSamParams = field(default_factory=GroundedSamParams)
    cotracker: CoTrackerParams = field(default_factory=CoTrackerParams)
    # stage 1 (temporal bounds), built apart with tasks.extract.action.build_action: it runs before decoding
    action: str = "narration"
    narration_bounds: NarrationBoundsParams = field(default_factory=NarrationBoundsParams)
    openai: OpenAIBoundsParams = field(default_factory=OpenAIBoundsParams)

    @property
    def reads_object_masks(self) -> bool:
        """Only the oracle segmenter reads the object masks of a dataset's mask sidecars (the synthetic corpus's
        `_masks/`): with any other no stage sees them, stage 1's motion evidence included, as on real Ego4D."""
        return self.segmenter == "oracle"

    @property
    def reads_hand_labels(self) -> bool:
        """The sidecars' hand labels: with the oracle, and otherwise only when `hand_labels` asks for them."""
        return self.reads_object_masks or self.hand_labels.enabled

    @property
    def lead_in_s(self) -> tuple[float, ...]:
        """How long before its start a clip's lead-in frames are taken (none: no lead-in). Only the motion segmenter
        reads them: for another they would be decoded (and their depth estimated) for nothing."""
        return tuple(self.lead_in.seconds) if self.lead_in.enabled and self.segmenter == "motion" else ()

    def fingerprint(self) -> str:
        """Stable hash of every setting that can change the rows: the ledger's parameter version, by which every
        extracted unit with another is redone. A section with an `enabled` switch counts only when it is on: off, it
        changes nothing, so adding one (the surface refinement) does not make a lake's extracted units stale."""
        settings = {name: value for name, value in asdict(self).items()
                    if getattr(getattr(self, name), "enabled", True)}
        if not self.lead_in_s:
            settings.pop("lead_in", None)  # on, it changes nothing where no segmenter reads it
        return hashlib.sha256(json.dumps(settings, sort_keys=True).encode()).hexdigest()[:16]


def _depth_anything(config: ExtractConfig):
    from tasks.extract.depth_anything import DepthAnythingDepth  # imports torch: only when chosen

    return DepthAnythingDepth(config.depth_anything)


def _grounded_sam(config: ExtractConfig):
    from tasks.extract.grounded_sam import GroundedSamSegmenter  # imports torch: only when chosen

    return GroundedSamSegmenter(config.grounded_sam)


def _cotracker(config: ExtractConfig):
    from tasks.extract.cotracker import CoTrackerTracker  # imports torch: only when chosen

    return CoTrackerTracker(config.cotracker)


FACTORIES: dict[str, dict[str, Callable[[ExtractConfig], object]]] = {
    "depth": {"sensor": lambda config: SensorDepth(),
              "depth-anything": lambda config: _depth_anything(config)},
    "segmenter": {"oracle": lambda config: OracleSegmenter(),
                  "motion": lambda config: MotionSegmenter(config.motion),
                  "grounded-sam": _grounded_sam},
    "tracker": {"klt": lambda config: KLTTracker(config.klt),
                "cotracker": _cotracker},
    "camera_motion": {"colored-icp": lambda config: ColoredICPCameraMotion(config.colored_icp),
                      "slam": lambda config: SlamCameraMotion()},
}


@dataclass(frozen=True)
class Backends:
    config: ExtractConfig
    depth: DepthEstimator
    segmenter: Segmenter
    tracker: PointTracker
    camera_motion: CameraMotionEstimator

    def names(self) -> dict[str, str]:
        return {"depth": self.config.depth, "segmenter": self.config.segmenter, "tracker": self.config.tracker,
                "camera_motion": self.config.camera_motion, "rotation": "kabsch-ransac"}


def build_backends(config: ExtractConfig = ExtractConfig()) -> Backends:
    built = {}
    for stage, factories in FACTORIES.items():
        name = getattr(config, stage)
        if name not in factories:
            raise BackendError(f"unknown {stage} backend {name!r}; known: {', '.join(sorted(factories))}")
        built[stage] = factories[name](config)
    return Backends(config=config, **built)
