"""A segmenter other than the oracle never sees the object masks a dataset ships: not in stage 2, not as stage 1's
motion evidence (the window refinement), as on real Ego4D where there are none."""
import shutil

from tasks.adapters import list_candidates
from tasks.camera.pinhole import Intrinsics
from tasks.errors import ExtractionError
from tasks.extract import ExtractConfig, build_backends
from tasks.extract.action import build_action
from tasks.ingest import unit
from tasks.ingest.unit import IngestConfig


def test_only_the_oracle_segmenter_reads_the_object_masks(small_corpus, tmp_path, monkeypatch):
    root = tmp_path / "ego4d"
    shutil.copytree(small_corpus / "ego4d", root)
    found = list_candidates("ego4d", root)
    video = next(v for v in found.videos.values() if v.mask_dir is not None)
    clips = [c for c in found.clips if c["video_id"] == video.video_id]
    seen = {}
    refine = unit._refine_bounds

    def windows_seen(action, clip_in, clip, neighbours):  # what stage 1 gets as evidence
        seen.setdefault(segmenter, []).append((clip_in.masks is not None, clip_in.hand_masks is not None))
        return refine(action, clip_in, clip, neighbours)

    def no_extraction(clip_in, backends):
        raise ExtractionError("not needed here")

    monkeypatch.setattr(unit, "_refine_bounds", windows_seen)
    monkeypatch.setattr(unit, "extract", no_extraction)
    for segmenter in ("oracle", "motion"):
        config = ExtractConfig(segmenter=segmenter, camera_motion="colored-icp")
        unit.extract_video(video, clips, build_backends(config), build_action(config), IngestConfig(config),
                           lambda v: Intrinsics(100.0, 100.0, 79.5, 59.5), None)
    assert seen["oracle"] == [(True, True)] * len(clips)
    assert seen["motion"] == [(False, True)] * len(clips)  # the hand labels stay: they are not the object's
