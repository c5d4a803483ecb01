"""Stage 2, segmentation: the manipulated object's mask on the start frame, (H, W) bool."""
from __future__ import annotations

import numpy as np

from tasks.extract.clip import ClipInput
from tasks.extract.errors import MissingInputError


class OracleSegmenter:
    """The start-frame mask shipped with the clip (synthetic data)."""

    name = "oracle"

    def segment(self, clip: ClipInput, depth: np.ndarray) -> np.ndarray:
        if clip.masks is None:
            raise MissingInputError(f"clip {clip.clip_id}: segmenter 'oracle' needs object masks; "
                                    "choose segmenter='motion' or 'grounded-sam' for real videos")
        return np.asarray(clip.masks[0], dtype=bool)
