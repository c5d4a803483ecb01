"""`depth-anything` depth backend: transformers DepthAnything (V1/V2 share the class) from a local weights folder.

Only metric checkpoints qualify (the original uses Depth-Anything-V2 metric indoor, max depth 20 m): a relative
model predicts affine-invariant disparity, which cannot be lifted to metric 3D points."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from tasks.errors import BackendError
from tasks.extract.clip import ClipInput


@dataclass(frozen=True)
class DepthAnythingParams:
    weights: str = ""  # a local folder with config.json, the weights and preprocessor_config.json
    device: str = "cpu"
    batch_size: int = 8


class DepthAnythingDepth:
    name = "depth-anything"

    def __init__(self, params: DepthAnythingParams):
        import torch
        from transformers import AutoImageProcessor, DepthAnythingForDepthEstimation

        if not params.weights:
            raise BackendError("depth backend 'depth-anything' needs depth_anything.weights, a local model folder")
        try:
            self.processor = AutoImageProcessor.from_pretrained(params.weights, local_files_only=True)
            self.model = DepthAnythingForDepthEstimation.from_pretrained(params.weights, local_files_only=True)
        except (OSError, ValueError) as exc:
            raise BackendError(f"depth-anything: cannot load weights from {params.weights}: {exc}") from exc
        if self.model.config.depth_estimation_type != "metric":
            raise BackendError(f"depth-anything: {params.weights} is a relative-depth model; a metric one is needed")
        self.model.to(params.device).eval()
        self.params, self.torch = params, torch

    def estimate(self, clip: ClipInput) -> np.ndarray:
        torch = self.torch
        height, width = clip.image_size
        out = np.empty((clip.num_frames, height, width), np.float32)
        for start in range(0, clip.num_frames, self.params.batch_size):
            batch = list(clip.frames[start:start + self.params.batch_size])
            inputs = self.processor(images=batch, return_tensors="pt").to(self.params.device)
            with torch.no_grad():
                predicted = self.model(**inputs).predicted_depth  # (B, h, w) metres at the network's resolution
            resized = torch.nn.functional.interpolate(predicted[:, None], size=(height, width), mode="bicubic",
                                                      align_corners=False)[:, 0]
            out[start:start + len(batch)] = resized.clamp(min=0).cpu().numpy()
        return out
