"""`cotracker` point tracker: a CoTracker model loaded from a local file, behind a small interface.

CoTracker is not part of transformers, so the backend talks to any module with CoTracker's own predictor signature

    tracks, visibility = module(video, queries)
    video:      (1, T, 3, H, W) float32, RGB in [0, 255]
    queries:    (1, N, 3) float32, rows [t, x, y]: query frame index and pixel position (x right, y down)
    tracks:     (1, T, N, 2) float, pixel positions per frame
    visibility: (1, T, N) bool, or float probability (thresholded at `visibility_threshold`)

loaded from a TorchScript file (`weights` = a `.pt` written by `torch.jit.save`; the default), a `torch.export`
archive (`weights` ending in `.pt2`, written by `torch.export.save`), or by an entrypoint `package.module:callable`
called as `callable(checkpoint=weights)` (e.g. `cotracker.predictor:CoTrackerPredictor` of the CoTracker package with
its `.pth` checkpoint). docs/backends.md shows how to export real CoTracker weights to this interface.
"""
from __future__ import annotations

import importlib
import warnings
from dataclasses import dataclass

import numpy as np

from tasks.errors import BackendError
from tasks.extract.track import Tracks


@dataclass(frozen=True)
class CoTrackerParams:
    weights: str = ""  # a local TorchScript .pt or torch.export .pt2 file, or the checkpoint handed to `entrypoint`
    entrypoint: str = ""  # '' = load `weights` itself; else 'package.module:callable', run as callable(checkpoint=...)
    device: str = "cpu"
    input_size: tuple[int, int] | None = None  # (H, W) the model runs at, e.g. (384, 512); None = the frames' size
    visibility_threshold: float = 0.5  # for models that return visibility probabilities
    sticky_loss: bool = True  # a point lost once stays lost (the KLT convention the pipeline's checks assume)


class CoTrackerTracker:
    name = "cotracker"

    def __init__(self, params: CoTrackerParams):
        import torch

        if not params.weights:
            raise BackendError("tracker 'cotracker' needs cotracker.weights, a local TorchScript file or checkpoint")
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")  # torch 2.10 deprecates torch.jit; its files still load
                if params.entrypoint:
                    module_name, _, attr = params.entrypoint.partition(":")
                    factory = getattr(importlib.import_module(module_name), attr)
                    self.model = factory(checkpoint=params.weights)
                    self.model = self.model.to(params.device).eval() if hasattr(self.model, "eval") else self.model
                elif params.weights.endswith(".pt2"):
                    self.model = torch.export.load(params.weights).module()  # no eval(): an exported graph is fixed
                    if params.device != "cpu":
                        self.model = self.model.to(params.device)
                else:
                    self.model = torch.jit.load(params.weights, map_location=params.device).eval()
        except Exception as exc:  # noqa: BLE001 - loaders raise many types (RuntimeError, pickle, zip, import errors)
            raise BackendError(f"cotracker: cannot load {params.weights}"
                               f"{' via ' + params.entrypoint if params.entrypoint else ''}: {exc}") from exc
        self.params, self.torch = params, torch

    def track(self, frames: np.ndarray, points: np.ndarray) -> Tracks:
        torch, p = self.torch, self.params
        num_frames, height, width = frames.shape[:3]
        count = len(points)
        uv = np.zeros((num_frames, count, 2))
        visible = np.zeros((num_frames, count), dtype=bool)
        uv[0], visible[0] = points, True
        if count == 0:
            return Tracks(uv, visible)
        video = torch.from_numpy(np.ascontiguousarray(frames)).permute(0, 3, 1, 2).float()[None]  # (1, T, 3, H, W)
        scale = np.ones(2)
        if p.input_size is not None and tuple(p.input_size) != (height, width):
            model_h, model_w = p.input_size
            video = torch.nn.functional.interpolate(video[0], size=(model_h, model_w), mode="bilinear",
                                                    align_corners=False)[None]
            scale = np.array([model_w / width, model_h / height])
        # Pixel centres: (0, 0) is the centre of the top-left pixel in both frames of reference.
        model_points = (np.asarray(points, np.float64) + 0.5) * scale - 0.5
        queries = torch.zeros((1, count, 3), dtype=torch.float32)
        queries[0, :, 1:] = torch.from_numpy(model_points).float()
        with torch.no_grad():
            out_tracks, out_visibility = self.model(video.to(p.device), queries.to(p.device))
        out_tracks = out_tracks.detach().float().cpu().numpy()
        out_visibility = out_visibility.detach().cpu().numpy()
        expected = (1, num_frames, count)
        if out_tracks.shape != (*expected, 2) or out_visibility.shape != expected:
            raise BackendError(f"cotracker: model returned tracks {out_tracks.shape} and visibility "
                               f"{out_visibility.shape}, expected {(*expected, 2)} and {expected}")
        uv = (out_tracks[0].astype(np.float64) + 0.5) / scale - 0.5
        if out_visibility.dtype == bool:
            seen = out_visibility[0]
        else:
            seen = out_visibility[0].astype(np.float64) >= p.visibility_threshold
        inside = (uv[..., 0] >= 0) & (uv[..., 1] >= 0) & (uv[..., 0] <= width - 1) & (uv[..., 1] <= height - 1)
        visible = seen & inside & np.isfinite(uv).all(axis=2)
        visible[0] = True
        uv[0] = points  # the query positions themselves, exactly
        if p.sticky_loss:
            visible = np.logical_and.accumulate(visible, axis=0)
        return Tracks(uv, visible)
