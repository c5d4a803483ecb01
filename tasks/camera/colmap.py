"""Ego4D ships no intrinsics: estimate them per video with COLMAP (pycolmap), as the paper does, from frames
sampled over the video; a video where COLMAP finds no initial image pair is dropped (`no_initial_pair`).

COLMAP puts pixel centres at half-integers (the image spans 0..w), egolake at integers (as OpenCV): its principal
point is moved by half a pixel on reading (`intrinsics_from_colmap`), so a centred one is (w - 1) / 2. Matching
and its two-view RANSAC run on one thread with a fixed seed, as the mapping does: COLMAP's threads otherwise give
another focal length from run to run.

Estimates are cached per video fingerprint under EGOLAKE_CACHE (default ~/.cache/egolake), so a video is
calibrated once however many of its clips or reruns need it. The cache file's name holds the video id, so it is
built with `safe_join`: an id that is not one plain name, or a cache entry that is a symlink leading out of the
cache folder, is refused instead of read or written.
"""
from __future__ import annotations

import json
import os
import tempfile
from pathlib import Path

import av
import cv2
import numpy as np

from egolake.errors import InputError
from tasks.adapters.base import safe_join
from tasks.camera.pinhole import Intrinsics
from tasks.errors import NoInitialPairError

SAMPLED_FRAMES = 24
MIN_REGISTERED, MIN_REGISTERED_FRACTION = 8, 0.5
CAMERA_MODEL = "SIMPLE_RADIAL"  # f, cx, cy, k: consumer action cameras are mildly distorted
# in the cache file's name: a change of the estimation (options, sampling) must not serve estimates or failures of
# the old one (2: multiple_models, which registers videos whose first initial pair was a dead end)
ESTIMATOR_VERSION = 2


def intrinsics_from_colmap(params) -> Intrinsics:
    """Our intrinsics from COLMAP's SIMPLE_RADIAL params (f, cx, cy, k) in its pixel-corner convention."""
    f, cx, cy, _ = (float(v) for v in params)
    return Intrinsics(f, f, cx - 0.5, cy - 0.5)


def _cache_dir() -> Path:
    return Path(os.environ.get("EGOLAKE_CACHE", Path.home() / ".cache" / "egolake")) / "colmap"


def sample_frames(path: Path, count: int = SAMPLED_FRAMES) -> list[np.ndarray]:
    """Evenly spaced frames over the whole video, decoded in one pass (COLMAP needs baseline between views)."""
    with av.open(str(path)) as container:
        stream = container.streams.video[0]
        total = stream.frames or 0
        frames = [f.to_ndarray(format="rgb24") for f in container.decode(stream)] if not total else None
        if frames is not None:
            picks = np.linspace(0, len(frames) - 1, min(count, len(frames))).round().astype(int)
            return [frames[i] for i in picks]
        picks = set(np.linspace(0, total - 1, min(count, total)).round().astype(int).tolist())
        container.seek(0)
        return [f.to_ndarray(format="rgb24") for i, f in enumerate(container.decode(stream)) if i in picks]


def estimate_from_frames(frames: list[np.ndarray], seed: int = 0) -> tuple[Intrinsics, dict]:
    import pycolmap

    pycolmap.logging.minloglevel = 2  # COLMAP logs every registration step at INFO: errors only
    with tempfile.TemporaryDirectory(prefix="egolake-colmap-") as tmp:
        tmp = Path(tmp)
        images = tmp / "images"
        images.mkdir()
        for i, frame in enumerate(frames):
            cv2.imwrite(str(images / f"{i:04d}.png"), cv2.cvtColor(frame, cv2.COLOR_RGB2BGR))
        database = tmp / "database.db"
        extraction = pycolmap.FeatureExtractionOptions()
        extraction.use_gpu = False
        extraction.num_threads = 1
        pycolmap.extract_features(database, images, camera_mode=pycolmap.CameraMode.SINGLE,
                                  reader_options=pycolmap.ImageReaderOptions(camera_model=CAMERA_MODEL),
                                  extraction_options=extraction, device=pycolmap.Device.cpu)
        matching = pycolmap.FeatureMatchingOptions()
        matching.num_threads = 1
        verification = pycolmap.TwoViewGeometryOptions()
        verification.ransac.random_seed = seed
        pycolmap.match_exhaustive(database, matching_options=matching, verification_options=verification,
                                  device=pycolmap.Device.cpu)
        options = pycolmap.IncrementalPipelineOptions()
        options.random_seed = seed
        options.num_threads = 1  # deterministic
        # COLMAP's first initial pair can be a dead end: its two-view bundle adjustment moves the shared focal
        # length far off (865 px for a true 294 on one synthetic video) and no third frame registers. With
        # multiple_models off COLMAP stops there, however small that model is, and the video was dropped (2-4 of
        # 24 frames); on, it starts again from another initial pair until all frames but one are registered or
        # its trials run out, and the largest model is kept below (the MIN_REGISTERED rule unchanged). A video
        # whose first model registers 23 or 24 frames gets exactly the estimate it got before.
        options.multiple_models = True
        (tmp / "sparse").mkdir()
        reconstructions = pycolmap.incremental_mapping(database, images, tmp / "sparse", options)
        if not reconstructions:
            raise NoInitialPairError(f"COLMAP found no initial image pair in {len(frames)} sampled frames")
        best = max(reconstructions.values(), key=lambda r: r.num_reg_images())
        if best.num_reg_images() < max(MIN_REGISTERED, MIN_REGISTERED_FRACTION * len(frames)):
            # a model from a handful of views (too little parallax) has an unconstrained focal length
            raise NoInitialPairError(f"COLMAP registered only {best.num_reg_images()} of {len(frames)} sampled frames")
        camera = next(iter(best.cameras.values()))
        info = {"model": CAMERA_MODEL, "params": [float(v) for v in camera.params],
                "registered": int(best.num_reg_images()), "sampled": len(frames), "points": int(best.num_points3D()),
                "models": len(reconstructions)}
        return intrinsics_from_colmap(info["params"]), info


def estimate_video_intrinsics(video) -> Intrinsics:
    """Intrinsics of a `VideoSource` without a camera, cached by the video's fingerprint."""
    cache = safe_join(_cache_dir(), f"{video.dataset}-{video.video_id}-{video.fingerprint}-v{ESTIMATOR_VERSION}.json",
                      file=video.path, record=video.video_id, field="video_id")
    if cache.exists():
        info = json.loads(cache.read_text())
        if "error" in info:
            raise NoInitialPairError(info["error"])
        return intrinsics_from_colmap(info["params"])
    try:
        intrinsics, info = estimate_from_frames(sample_frames(video.path))
    except av.error.FFmpegError as exc:  # a video corrupt past its header: the unit's error names it
        raise InputError(video.path, video.video_id, None, f"video decoding failed while sampling frames for "
                                                           f"COLMAP: {exc}") from exc
    except NoInitialPairError as exc:
        info = {"error": str(exc).removeprefix("no_initial_pair: ")}
        raise
    finally:
        if "info" in locals():
            cache.parent.mkdir(parents=True, exist_ok=True)
            tmp = cache.with_suffix(".tmp")
            tmp.write_text(json.dumps(info))
            os.replace(tmp, cache)
    return intrinsics
