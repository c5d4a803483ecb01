"""A segmenter other than the oracle never sees the mask sidecars a dataset ships (object and hand labels): not in
stage 2, not as stage 1's motion evidence (the window refinement), not as the hands kept out of the background, as
on real Ego4D where there are none; removing them changes no row."""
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
    assert seen["motion"] == [(False, False)] * len(clips)


def test_without_the_mask_sidecars_the_motion_segmenter_gives_the_same_rows(small_corpus, tmp_path):
    """The issue's check of a mask-free path: the same video extracted by the motion segmenter with its mask folder
    there and after it is deleted, row for row."""
    root = tmp_path / "ego4d"
    shutil.copytree(small_corpus / "ego4d", root)
    config = ExtractConfig(segmenter="motion", camera_motion="colored-icp")

    def extracted():
        found = list_candidates("ego4d", root)
        video = next(v for v in found.videos.values() if v.video_id == video_id)
        clips = [c for c in found.clips if c["video_id"] == video_id]
        _, rows = unit.extract_video(video, clips, build_backends(config), build_action(config), IngestConfig(config),
                                     lambda v: Intrinsics(300.0, 300.0, 159.5, 119.5), None)
        return video.mask_dir, rows

    video_id = next(v.video_id for v in list_candidates("ego4d", root).videos.values() if v.mask_dir is not None)
    mask_dir, with_sidecars = extracted()
    shutil.rmtree(root / mask_dir)
    no_dir, without = extracted()
    assert mask_dir is not None and no_dir is None
    assert with_sidecars and any(r["status"] == "ok" for r in with_sidecars), [r["error"] for r in with_sidecars]
    assert without == with_sidecars
