"""A segmenter other than the oracle never sees the mask sidecars a dataset ships (object and hand labels): not in
stage 2, not as stage 1's motion evidence (the window refinement), not as the hands kept out of the background, as
on real Ego4D where there are none; removing them changes no row."""
import shutil

import numpy as np

from tasks.adapters import list_candidates
from tasks.camera.pinhole import Intrinsics
from tasks.errors import ExtractionError
from tasks.extract import ExtractConfig, build_backends
from tasks.extract.backends import LeadInParams
from tasks.extract.action import build_action
from tasks.ingest import unit
from tasks.ingest.unit import IngestConfig
from tasks.video.decode import VideoWindows


def test_only_the_oracle_segmenter_reads_the_object_masks(small_corpus, tmp_path, monkeypatch):
    root = tmp_path / "ego4d"
    shutil.copytree(small_corpus / "ego4d", root)
    found = list_candidates("ego4d", root)
    video = next(v for v in found.videos.values() if v.mask_dir is not None)
    clips = [c for c in found.clips if c["video_id"] == video.video_id]
    seen = {}
    refine = unit._refine_bounds

    def windows_seen(action, clip_in, clip, *rest):  # what stage 1 gets as evidence
        labelled = [c for c in (clip_in, clip_in.lead_in) if c is not None]
        seen.setdefault(name, []).append((any(c.masks is not None for c in labelled),
                                          any(c.hand_masks is not None for c in labelled)))
        return refine(action, clip_in, clip, *rest)

    monkeypatch.setattr(unit, "_refine_bounds", windows_seen)
    monkeypatch.setattr(unit, "extract", lambda clip_in, backends: _no_extraction())
    configs = {"oracle": ExtractConfig(camera_motion="colored-icp"),
               "motion": ExtractConfig(segmenter="motion", camera_motion="colored-icp"),  # with its lead-in frames
               "no lead-in": ExtractConfig(segmenter="motion", camera_motion="colored-icp",
                                           lead_in=LeadInParams(enabled=False))}
    for name, config in configs.items():
        unit.extract_video(video, clips, build_backends(config), build_action(config), IngestConfig(config),
                           lambda v: Intrinsics(100.0, 100.0, 79.5, 59.5), None)
    assert seen["oracle"] == [(True, True)] * len(clips)
    assert seen["motion"] == seen["no lead-in"] == [(False, False)] * len(clips)


def test_a_lead_in_frame_is_decoded_apart_and_kept_through_the_refinement(small_corpus, monkeypatch):
    """The frames half and a quarter of a second before a window leave the window's own frames as they were; the
    refined clip that stage 2 gets has the frames nearest those leads before its start frame."""
    found = list_candidates("ego4d", small_corpus / "ego4d")
    video = next(iter(found.videos.values()))
    clips = [c for c in found.clips if c["video_id"] == video.video_id]
    clip = next(c for c in clips if c["t_start"] >= 0.5)
    shared = unit.VideoClips(video, 15.0, Intrinsics(100.0, 100.0, 79.5, 59.5), object_masks=False,
                             hand_labels=False)
    with VideoWindows(video.path, video.fps) as windows:
        plain, led = (shared.clip_input(windows, clip, None, lead_in_s) for lead_in_s in ((), (0.5, 0.25)))
    assert plain.lead_in is None and np.array_equal(led.frames, plain.frames)
    assert np.array_equal(led.timestamps, plain.timestamps) and np.array_equal(led.depth, plain.depth)
    assert np.allclose(led.lead_in.timestamps, [round((clip["t_start"] - lead) * video.fps) / video.fps
                                                for lead in (0.5, 0.25)] + [plain.timestamps[0]])
    assert np.array_equal(led.lead_in.frames[-1], plain.frames[0]) and led.lead_in.depth.shape[0] == 3

    given = []
    monkeypatch.setattr(unit, "extract", lambda clip_in, backends: given.append(clip_in) or _no_extraction())
    config = ExtractConfig(segmenter="motion", camera_motion="colored-icp")
    unit.extract_video(video, clips, build_backends(config), build_action(config), IngestConfig(config),
                       lambda v: Intrinsics(100.0, 100.0, 79.5, 59.5), None)
    assert len(given) == len(clips)
    for clip_in in given:
        lead = clip_in.timestamps[0] - clip_in.lead_in.timestamps
        assert lead[-1] == 0 and np.all(np.abs(lead[:-1] - [0.5, 0.25]) <= 1 / 30 + 1e-9), lead


def _no_extraction():
    raise ExtractionError("not needed here")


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
    # every clip got through segmentation into the tracked fit (a row that failed before would compare nothing)
    assert with_sidecars and all(r["status"] == "ok" or r["error"].startswith("TooFewTrackedPointsError")
                                 for r in with_sidecars), [r["error"] for r in with_sidecars]
    assert without == with_sidecars
