"""`grounded-sam` with tiny randomly-initialized Grounding DINO (Swin + BERT text backbone, hand-written vocab) and
SAM saved with save_pretrained to a temp folder: the real local loading path runs, nothing downloads."""
import dataclasses
import os

os.environ.setdefault("HF_HUB_OFFLINE", "1")

import numpy as np  # noqa: E402
import pytest  # noqa: E402

from tasks.errors import BackendError, EmptyMaskError  # noqa: E402
from tasks.extract import ExtractConfig, build_backends  # noqa: E402
from tasks.extract.grounded_sam import GroundedSamParams, grounding_prompt  # noqa: E402
from toy_scene import make_clip  # noqa: E402

VOCAB = ["[PAD]", "[UNK]", "[CLS]", "[SEP]", "[MASK]", ".", "a", "the", "cup", "box", "knife", "bowl", "carrot",
         "onion", "pot", "cutting", "board"]


@pytest.fixture(scope="module")
def tiny_weights(tmp_path_factory):
    import torch
    from transformers import (BertConfig, BertTokenizer, GroundingDinoConfig, GroundingDinoForObjectDetection,
                              GroundingDinoImageProcessor, GroundingDinoProcessor, SamConfig, SamImageProcessor,
                              SamMaskDecoderConfig, SamModel, SamProcessor, SamPromptEncoderConfig, SamVisionConfig,
                              SwinConfig)

    torch.manual_seed(0)
    detector = tmp_path_factory.mktemp("grounding-dino-tiny")
    vocab = detector / "vocab.txt"
    vocab.write_text("\n".join(VOCAB) + "\n")
    tokenizer = BertTokenizer(str(vocab))
    text = BertConfig(vocab_size=len(VOCAB), hidden_size=16, num_hidden_layers=1, num_attention_heads=2,
                      intermediate_size=32, max_position_embeddings=64)
    swin = SwinConfig(image_size=64, patch_size=4, embed_dim=8, depths=[1, 1], num_heads=[1, 1], window_size=4,
                      out_features=["stage1", "stage2"])
    config = GroundingDinoConfig(backbone_config=swin, text_config=text, d_model=32, num_queries=10,
                                 encoder_layers=1, decoder_layers=1, encoder_ffn_dim=32, decoder_ffn_dim=32,
                                 encoder_attention_heads=2, decoder_attention_heads=2, num_feature_levels=2,
                                 encoder_n_points=2, decoder_n_points=2, max_text_len=16)
    GroundingDinoForObjectDetection(config).save_pretrained(detector)
    GroundingDinoProcessor(image_processor=GroundingDinoImageProcessor(size={"shortest_edge": 64, "longest_edge": 64}),
                           tokenizer=tokenizer).save_pretrained(detector)

    sam = tmp_path_factory.mktemp("sam-tiny")
    vision = SamVisionConfig(hidden_size=16, output_channels=16, num_hidden_layers=2, num_attention_heads=2,
                             image_size=64, patch_size=8, mlp_dim=32, global_attn_indexes=[1], window_size=4,
                             num_pos_feats=8)
    prompt = SamPromptEncoderConfig(hidden_size=16, image_size=64, patch_size=8, mask_input_channels=4)
    decoder = SamMaskDecoderConfig(hidden_size=16, num_hidden_layers=1, num_attention_heads=2, mlp_dim=32,
                                   iou_head_hidden_dim=16)
    SamModel(SamConfig(vision_config=vision, prompt_encoder_config=prompt, mask_decoder_config=decoder)
             ).save_pretrained(sam)
    SamProcessor(image_processor=SamImageProcessor(size={"longest_edge": 64}, pad_size={"height": 64, "width": 64},
                                                   mask_size={"longest_edge": 16},
                                                   mask_pad_size={"height": 16, "width": 16})).save_pretrained(sam)
    return detector, sam


def _config(weights, **overrides) -> ExtractConfig:
    detector, sam = weights
    return dataclasses.replace(ExtractConfig(segmenter="grounded-sam"), grounded_sam=GroundedSamParams(
        detector_weights=str(detector), sam_weights=str(sam), **overrides))


@pytest.fixture(scope="module")
def clip():
    clip = make_clip(num_frames=2, size=(60, 80), seed=3).clip
    return dataclasses.replace(clip, object_name="Cup")


def test_grounded_sam_prompts_with_the_object_and_segments_from_the_best_box(tiny_weights, clip, monkeypatch):
    segmenter = build_backends(_config(tiny_weights, box_threshold=0.0)).segmenter
    assert segmenter.name == "grounded-sam"
    prompts, sam_boxes = [], []
    processor_call = type(segmenter.detector_processor).__call__

    def spy_processor(self, *args, **kwargs):
        prompts.append(kwargs.get("text"))
        return processor_call(self, *args, **kwargs)

    monkeypatch.setattr(type(segmenter.detector_processor), "__call__", spy_processor)
    mask_from_box = segmenter.mask_from_box
    monkeypatch.setattr(segmenter, "mask_from_box",
                        lambda image, box: sam_boxes.append(box) or mask_from_box(image, box))

    mask = segmenter.segment(clip, depth=np.ones((2, 60, 80), np.float32))
    assert prompts == ["cup."]
    assert mask.shape == (60, 80) and mask.dtype == bool
    boxes, scores = segmenter.detect(clip.frames[0], "cup")
    assert len(boxes) == 10 and np.all(np.diff(scores) <= 0)  # every query passes threshold 0, best first
    assert np.allclose(sam_boxes[0], np.clip(boxes[0], 0, [79, 59, 79, 59]))
    # the same call twice gives the same mask (eval mode, no randomness)
    assert np.array_equal(segmenter.segment(clip, None), mask)


def test_no_box_above_the_threshold_is_an_empty_mask_error(tiny_weights, clip):
    segmenter = build_backends(_config(tiny_weights, box_threshold=1.01)).segmenter
    with pytest.raises(EmptyMaskError, match="no 'Cup' box scoring >= 1.01"):
        segmenter.segment(clip, None)


def test_grounded_sam_needs_both_local_weight_folders(tiny_weights, tmp_path):
    detector, sam = tiny_weights
    with pytest.raises(BackendError, match="needs grounded_sam.detector_weights"):
        build_backends(ExtractConfig(segmenter="grounded-sam"))
    with pytest.raises(BackendError, match="cannot load SAM"):
        build_backends(dataclasses.replace(ExtractConfig(segmenter="grounded-sam"), grounded_sam=GroundedSamParams(
            detector_weights=str(detector), sam_weights=str(tmp_path))))
    with pytest.raises(BackendError, match="cannot load Grounding DINO"):
        build_backends(dataclasses.replace(ExtractConfig(segmenter="grounded-sam"), grounded_sam=GroundedSamParams(
            detector_weights=str(tmp_path), sam_weights=str(sam))))


def test_grounding_prompt_follows_the_period_convention():
    assert grounding_prompt("Cutting_Board ") == "cutting board."
    assert grounding_prompt("cup.") == "cup."
