"""Extraction accuracy through the real ingest path (adapter, decode, undistortion, the four stages, the lake),
joined to the synthetic corpus's ground truth: the figures bench/extract_accuracy.py reports, on one small corpus
at a resolution where objects cover enough pixels to track (at 160-320 px they do not)."""
import numpy as np
import pytest

from egolake.lake import Lake
from tasks.adapters import list_candidates
from tasks.extract.backends import ExtractConfig
from tasks.ingest.plan import plan_units
from tasks.ingest.unit import IngestConfig, extract_unit
from tasks.synth import FailureRates, generate
from tasks.synth.truth import CorpusTruth, trajectory_errors

DATASET = "nymeria"


@pytest.fixture(scope="module")
def corpus(tmp_path_factory):
    """Three clean actions (seed 5: a book, a bottle, scissors) at 640 px."""
    root = tmp_path_factory.mktemp("accuracy")
    clean = FailureRates(static_object_narration=0.0, abrupt_camera_motion=0.0, textureless_view=0.0,
                         malformed_annotation=0.0, corrupt_video=0.0)
    generate(DATASET, root, clips=3, seed=5, rates=clean, actions_per_video=3, fisheye_size=640,
             pinhole_size=(640, 480), trajectory_hz=200.0, progress=False)
    return root


def _extract(root, config: IngestConfig, name: str):
    candidates = list_candidates(DATASET, root / DATASET)
    lake = Lake(str(root / name))
    for unit in plan_units(lake, DATASET, {v: s.fingerprint for v, s in candidates.videos.items()}, 1):
        extract_unit(lake, unit, candidates.clips, candidates.videos, config, run_id="accuracy")
    return CorpusTruth(root, DATASET), lake.read_table("trajectories").to_pylist()


def _pooled(truth, ok):
    errors = [trajectory_errors(truth.reexpress(r), r["positions"], r["quaternions"]) for r in ok]
    return (np.concatenate([e["position_m"][1:] for e in errors]),
            np.concatenate([e["rotation_deg"][1:] for e in errors]))


@pytest.fixture(scope="module")
def extracted(corpus):
    """The default offline configuration (oracle masks, sensor depth, KLT, camera motion 'auto' = the MPS
    trajectory here)."""
    return _extract(corpus, IngestConfig(), "lake")


def test_default_configuration_meets_the_accuracy_targets_on_clean_actions(extracted):
    truth, rows = extracted
    assert len(rows) == 3 and all(truth.is_clean(r["clip_id"]) for r in rows)
    ok = [r for r in rows if r["status"] == "ok"]
    assert len(ok) >= 2, [r["error"] for r in rows]
    position, rotation = _pooled(truth, ok)
    # DESIGN targets: median position <= 1 cm, median rotation <= 3 degrees (measured: 1.0 mm, 0.4 degrees)
    assert np.median(position) <= 0.01 and np.median(rotation) <= 3.0, (np.median(position), np.median(rotation))


def test_a_clip_that_cannot_be_extracted_names_its_frames(extracted):
    truth, rows = extracted
    failed = [r for r in rows if r["status"] == "failed"]
    assert all(r["positions"] is None and r["error"] for r in failed)
    for r in failed:  # the bottle: the hand hides it longer than the gap the chain may bridge
        assert "TooFewTrackedPointsError" in r["error"] and "frames" in r["error"], r["error"]


def test_the_motion_segmenter_meets_its_target_without_masks(corpus):
    """No sidecar read (test_mask_free): the `motion` segmenter finds each object by its own motion and keeps out of
    its region what arrived before the start (its lead-in frames): the arm, which then moves with the object;
    without them (`lead_in.enabled` off) it takes the arm that moves the book, 17.5 cm off. Target: median
    position <= 2 cm. The book extracts; the bottle fails as with the oracle's masks (hidden by the hand), the
    scissors because no frame pair keeps enough reliable flow to fit the camera: no evidence of motion, so no mask
    rather than a guess."""
    config = ExtractConfig(segmenter="motion", camera_motion="auto")
    truth, rows = _extract(corpus, IngestConfig(extract=config), "lake-motion")
    ok = [r for r in rows if r["status"] == "ok"]
    assert len(ok) >= 1, [r["error"] for r in rows]
    position, rotation = _pooled(truth, ok)
    assert np.median(position) <= 0.02, (np.median(position), np.median(rotation))
    for r in rows:
        if r["status"] == "failed":
            assert r["error"].split(":")[0] in ("EmptyMaskError", "TooFewTrackedPointsError"), r["error"]
