"""Stage 2a: metric depth for every frame of the window, (T, H, W) float32 metres, non-finite or 0 where unknown."""
from __future__ import annotations

import numpy as np

from tasks.errors import MissingInputError
from tasks.extract.clip import ClipInput


class SensorDepth:
    """The depth stream shipped beside the video (RGB-D recordings, the synthetic corpus)."""

    name = "sensor"

    def estimate(self, clip: ClipInput) -> np.ndarray:
        if clip.depth is None:
            raise MissingInputError(f"clip {clip.clip_id}: depth backend 'sensor' needs a depth stream; "
                                    "choose depth='depth-anything' for RGB-only datasets")
        return np.asarray(clip.depth, dtype=np.float32)
