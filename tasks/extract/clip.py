"""The per-clip input of extraction: decoded frames of the action window and what the dataset ships beside them."""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from tasks.camera.pinhole import Intrinsics


@dataclass
class ClipInput:
    """One action window. Frame 0 is the action's start frame: every output is expressed in its camera frame.

    frames: (T, H, W, 3) uint8 RGB. timestamps: (T,) seconds. depth: (T, H, W) float32 metres, 0 or non-finite where
    unknown (needed by the `sensor` depth backend). masks: (T, H, W) bool masks of the manipulated object (needed by
    the `oracle` segmenter). world_from_camera: (T, 4, 4) camera poses, OpenCV camera axes (needed by `slam`).
    hand_masks: (T, H, W) bool pixels of the wearer's hands where the data marks them (the synthetic corpus, or a
    hand segmenter); optional: they are kept out of the static background used for camera-motion removal.
    lead_in: frames from before the start, then the start frame itself, with the same per-frame arrays:
    what the start frame shows that was not there a moment earlier is the wearer's arm, which came to the object
    (the motion segmenter's hand evidence where no hand labels are read; `trim_clip` keeps it).
    """

    clip_id: str
    object_name: str
    frames: np.ndarray
    timestamps: np.ndarray
    intrinsics: Intrinsics
    depth: np.ndarray | None = None
    masks: np.ndarray | None = None
    world_from_camera: np.ndarray | None = None
    dataset: str = ""
    hand_masks: np.ndarray | None = None
    lead_in: ClipInput | None = None

    def __post_init__(self):
        frames = np.asarray(self.frames)
        if frames.ndim != 4 or frames.shape[-1] != 3 or frames.dtype != np.uint8:
            raise ValueError(f"clip {self.clip_id}: frames must be (T, H, W, 3) uint8, got {frames.shape} {frames.dtype}")
        num_frames, height, width = frames.shape[:3]
        if num_frames < 2:
            raise ValueError(f"clip {self.clip_id}: needs at least 2 frames, got {num_frames}")
        self.frames = frames
        self.timestamps = np.asarray(self.timestamps, dtype=np.float64)
        expected = {"timestamps": (num_frames,), "depth": (num_frames, height, width),
                    "masks": (num_frames, height, width), "world_from_camera": (num_frames, 4, 4),
                    "hand_masks": (num_frames, height, width)}
        for name, shape in expected.items():
            value = getattr(self, name)
            if value is not None and np.shape(value) != shape:
                raise ValueError(f"clip {self.clip_id}: {name} must have shape {shape}, got {np.shape(value)}")

    @property
    def num_frames(self) -> int:
        return self.frames.shape[0]

    @property
    def image_size(self) -> tuple[int, int]:
        """(height, width)."""
        return self.frames.shape[1], self.frames.shape[2]


def per_frame(clip: ClipInput, part) -> dict[str, np.ndarray]:
    """Every per-frame array of `clip` (frames, depth, masks, poses, ...) at `part` (a slice or indices)."""
    return {f.name: getattr(clip, f.name)[part] for f in dataclasses.fields(clip)
            if isinstance(getattr(clip, f.name), np.ndarray) and len(getattr(clip, f.name)) == clip.num_frames}


def stacked(clip: ClipInput, parts: list[dict[str, np.ndarray]]) -> ClipInput:
    """`clip` with the frames of `parts` (as `per_frame` gives them, in time order) one after another, every
    per-frame array alike, and no lead-in of its own: how a lead-in is put together."""
    return dataclasses.replace(clip, **{name: np.concatenate([part[name] for part in parts]) for name in parts[-1]},
                               lead_in=None)
