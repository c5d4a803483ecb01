"""Learned backends with tiny randomly-initialized models of the same transformers classes: nothing downloads."""
import dataclasses

import numpy as np
import pytest

from tasks.errors import BackendError
from tasks.extract import ExtractConfig, build_backends
from tasks.extract.depth_anything import DepthAnythingParams
from toy_scene import make_clip


@pytest.fixture(scope="module")
def tiny_depth_anything(tmp_path_factory):
    from transformers import DepthAnythingConfig, DepthAnythingForDepthEstimation, Dinov2Config, DPTImageProcessor

    folder = tmp_path_factory.mktemp("depth-anything-tiny")
    backbone = Dinov2Config(hidden_size=16, num_hidden_layers=2, num_attention_heads=2, intermediate_size=32,
                            patch_size=14, image_size=56, out_features=["stage1", "stage2"], reshape_hidden_states=False)
    config = DepthAnythingConfig(backbone_config=backbone, reassemble_hidden_size=16, reassemble_factors=[2, 1],
                                 neck_hidden_sizes=[8, 16], fusion_hidden_size=8, head_hidden_size=4,
                                 depth_estimation_type="metric", max_depth=20.0)
    DepthAnythingForDepthEstimation(config).save_pretrained(folder)
    DPTImageProcessor(size={"height": 56, "width": 56}, keep_aspect_ratio=False, ensure_multiple_of=14,
                      do_pad=False).save_pretrained(folder)
    return folder


def test_depth_anything_gives_metric_depth_of_the_frame_size(tiny_depth_anything):
    clip = make_clip(num_frames=3, size=(60, 80), seed=3).clip
    config = dataclasses.replace(ExtractConfig(depth="depth-anything"),
                                 depth_anything=DepthAnythingParams(weights=str(tiny_depth_anything), batch_size=2))
    depth = build_backends(config).depth.estimate(clip)
    assert depth.shape == (3, 60, 80) and depth.dtype == np.float32
    assert np.isfinite(depth).all() and (depth >= 0).all() and (depth <= 20.0 + 1e-3).all()


def test_depth_anything_without_weights_is_a_backend_error(tmp_path):
    with pytest.raises(BackendError, match="needs depth_anything.weights"):
        build_backends(ExtractConfig(depth="depth-anything"))
    with pytest.raises(BackendError, match="cannot load weights"):
        build_backends(dataclasses.replace(ExtractConfig(depth="depth-anything"),
                                           depth_anything=DepthAnythingParams(weights=str(tmp_path))))
