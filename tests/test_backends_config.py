"""Extraction configuration from plain data (flow parameters, JSON files), the learned backends' sections included."""
import dataclasses
import json

import pytest

from tasks.errors import BackendError
from tasks.extract import ExtractConfig
from tasks.extract.backends import FACTORIES, LeadInParams
from tasks.extract.config_io import extract_config


def config_dict(config: ExtractConfig) -> dict:
    """The inverse of `extract_config`: plain data that it turns back into an equal config."""
    return dataclasses.asdict(config)


def test_every_backend_of_the_design_is_registered():
    assert set(FACTORIES["segmenter"]) == {"oracle", "motion", "grounded-sam"}
    assert set(FACTORIES["tracker"]) == {"klt", "cotracker"}
    assert set(FACTORIES["depth"]) == {"sensor", "depth-anything"}
    from tasks.extract.action import ACTION_FACTORIES

    assert set(ACTION_FACTORIES) == {"narration", "openai"}


def test_nested_sections_become_their_dataclasses_and_round_trip_through_json():
    config = extract_config({
        "segmenter": "grounded-sam", "tracker": "cotracker", "action": "openai",
        "grounded_sam": {"detector_weights": "/models/gdino", "sam_weights": "/models/sam"},
        "cotracker": {"weights": "/models/cotracker.pt2", "input_size": [384, 512]},
        "openai": {"base_url": "http://127.0.0.1:8000/v1", "model": "qwen2.5-vl"}})
    assert config.grounded_sam.sam_weights == "/models/sam" and config.grounded_sam.box_threshold == 0.3
    assert config.cotracker.input_size == (384, 512) and config.openai.model == "qwen2.5-vl"
    assert extract_config(json.loads(json.dumps(config_dict(config)))) == config
    assert extract_config(json.loads(json.dumps(config_dict(ExtractConfig())))) == ExtractConfig()
    assert config.fingerprint() != ExtractConfig().fingerprint()


def test_unknown_settings_are_named():
    with pytest.raises(BackendError, match=r"grounded_sam: unknown setting\(s\) weights"):
        extract_config({"grounded_sam": {"weights": "/x"}})
    with pytest.raises(BackendError, match=r"unknown setting\(s\) tracker_name"):
        extract_config({"tracker_name": "klt"})


def test_settings_of_the_wrong_type_are_named():
    with pytest.raises(BackendError, match=r"narration_bounds.split_at_neighbours: expected true or false, got 'no'"):
        extract_config({"narration_bounds": {"split_at_neighbours": "no"}})
    with pytest.raises(BackendError, match=r"pipeline.max_gap_frames: expected an integer, got 6.5"):
        extract_config({"pipeline": {"max_gap_frames": 6.5}})
    with pytest.raises(BackendError, match=r"klt.window_px: expected an integer, got '9'"):
        extract_config({"klt": {"window_px": "9"}})
    with pytest.raises(BackendError, match=r"pipeline.rotation_inlier_m: expected a number, got True"):
        extract_config({"pipeline": {"rotation_inlier_m": True}})
    config = extract_config({"pipeline": {"rotation_inlier_m": 1, "chain_start_mask": False}})
    assert config.pipeline.rotation_inlier_m == 1 and config.pipeline.chain_start_mask is False


def test_the_parameter_version_counts_the_surface_refinement_only_when_it_is_on():
    from tasks.extract.surface import SurfaceICPParams

    default = ExtractConfig().fingerprint()
    assert ExtractConfig(surface_icp=SurfaceICPParams(min_constraint=0.5)).fingerprint() == default
    on = ExtractConfig(surface_icp=SurfaceICPParams(enabled=True)).fingerprint()
    assert on != default != ExtractConfig(klt=dataclasses.replace(ExtractConfig().klt, window_px=11)).fingerprint()
    assert ExtractConfig(surface_icp=SurfaceICPParams(enabled=True, min_constraint=0.5)).fingerprint() != on


def test_the_parameter_version_counts_the_lead_in_only_where_the_motion_segmenter_reads_it():
    on, off = LeadInParams(enabled=True), LeadInParams(enabled=False)
    assert ExtractConfig(lead_in=on).lead_in_s == () and ExtractConfig(lead_in=on).fingerprint() == \
        ExtractConfig(lead_in=off).fingerprint()
    motion = ExtractConfig(segmenter="motion", lead_in=on)
    assert motion.lead_in_s == (0.5, 0.25)
    assert motion.fingerprint() != ExtractConfig(segmenter="motion", lead_in=off).fingerprint()
    assert extract_config({"segmenter": "motion", "lead_in": {"enabled": True, "seconds": [0.4]}}).lead_in_s == (0.4,)
