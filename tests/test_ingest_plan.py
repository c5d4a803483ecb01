"""Incremental planning: new videos form new parts, changed videos reprocess their part, unchanged do nothing."""
import numpy as np
import pytest

from egolake.ids import shard_of
from tasks.ingest.plan import failed_units, part_key, plan_units


def _run(lake, units, fail=()):
    for u in units:
        try:
            with lake.attempt(stage="extract", dataset=u.dataset, shard=u.shard, part=u.part, run_id="r",
                              videos=u.videos):
                if u.shard in fail:
                    raise OSError("corrupt video")
        except OSError:
            pass


def test_first_run_then_increment_then_change(lake):
    videos = {f"v{i}": "fp1" for i in range(12)}
    first = plan_units(lake, "ego4d", videos, num_shards=4)
    assert {v for u in first for v in u.videos} == set(videos)
    assert all(shard_of(v, 4) == u.shard for u in first for v in u.videos)
    assert all(u.reason == "new" for u in first)
    _run(lake, first)
    assert plan_units(lake, "ego4d", videos, num_shards=4) == [], "an unchanged source does no work"

    grown = {**videos, "v100": "fp1", "v101": "fp1"}
    increment = plan_units(lake, "ego4d", grown, num_shards=4)
    assert {v for u in increment for v in u.videos} == {"v100", "v101"}
    assert all(u.part not in {f.part for f in first if f.shard == u.shard} for u in increment)
    assert increment == plan_units(lake, "ego4d", grown, num_shards=4), "deterministic part keys"
    _run(lake, increment)

    changed = {**grown, "v3": "fp2"}
    (unit,) = plan_units(lake, "ego4d", changed, num_shards=4)
    original = next(u for u in first if "v3" in u.videos)
    assert (unit.shard, unit.part, unit.reason) == (original.shard, original.part, "changed")
    assert set(unit.videos) == set(original.videos) and unit.videos["v3"] == "fp2"


def test_failed_units_wait_for_rerun_unless_input_changes(lake):
    videos = {f"v{i}": "fp1" for i in range(8)}
    units = plan_units(lake, "hdepic", videos, num_shards=2)
    _run(lake, units, fail={1})
    assert plan_units(lake, "hdepic", videos, num_shards=2) == []
    (failed,) = failed_units(lake)
    assert failed["shard"] == 1 and failed["status"] == "failed"
    repaired_video = next(v for v in failed["videos"])
    (replanned,) = plan_units(lake, "hdepic", {**videos, repaired_video: "fp2"}, num_shards=2)
    assert (replanned.shard, replanned.part, replanned.reason) == (1, failed["part"], "failed")
    assert failed_units(lake, dataset="ego4d") == [] and failed_units(lake, run_id="other") == []


def test_part_key_is_order_independent():
    assert part_key(["b", "a"]) == part_key(["a", "b"]) != part_key(["a"])


def test_changed_units_keep_all_their_videos_and_units_get_their_clips_in_listing_order(lake):
    from tasks.ingest.stage import DatasetPlan

    videos = {f"v{i}": "fp1" for i in range(40)}
    _run(lake, plan_units(lake, "ego4d", videos, num_shards=4))
    changed = {**videos, "v1": "fp2", "v2": "fp2", "v30": "fp2"}
    units = plan_units(lake, "ego4d", changed, num_shards=4)
    assert {u.reason for u in units} == {"changed"}
    assert {v for u in units for v in u.videos} == {v for v in videos if shard_of(v, 4) in {u.shard for u in units}}

    clips = [{"clip_id": f"c{k}", "video_id": f"v{(k * 7) % 40}"} for k in range(120)]
    plan = DatasetPlan("ego4d", "/corpus", units, clips, {})
    for u in units:
        assert plan.clips_of(u) == [c for c in clips if c["video_id"] in u.videos]


@pytest.mark.parametrize("damage", ["truncated", "garbled"])
def test_an_unreadable_video_fails_alone_and_the_other_videos_of_its_unit_commit(tmp_path, lake, damage):
    """Truncated before its index (listing cannot read it) or garbled in the middle (found at decoding), the broken
    video of a unit of two fails in a part of its own and the unit commits the other; rerun-failed, after the
    repair, redoes that part alone."""
    from egolake.errors import InputError
    from tasks.extract.backends import ExtractConfig
    from tasks.ingest.plan import failed_units
    from tasks.ingest.stage import plan_dataset, replan_failed, rerun_items
    from tasks.ingest.unit import IngestConfig, extract_unit
    from tasks.synth import FailureRates, generate

    corpus = generate("hdepic", tmp_path / "corpus", clips=2, seed=11, actions_per_video=1, fisheye_size=160,
                      trajectory_hz=100.0, rates=FailureRates(*[0.0] * 5), progress=False)  # no injected failure
    broken, good = sorted(corpus.root.rglob("*.mp4"))
    backup = bytearray(broken.read_bytes())
    if damage == "truncated":
        broken.write_bytes(backup[:2000])
    else:
        start, span = int(len(backup) * 0.4), int(len(backup) * 0.15)
        broken.write_bytes(backup[:start] + np.random.default_rng(0).bytes(span) + backup[start + span:])
    config = IngestConfig(extract=ExtractConfig(camera_motion="slam"))
    run = lake.start_run("ingest", {"sources": {"hdepic": str(corpus.root)}})
    plan = plan_dataset(lake, "hdepic", corpus.root, 1, run_id=run)  # one shard: both videos in it
    assert bool(plan.videos[broken.stem].unreadable) == (damage == "truncated")
    (unit,) = plan.units
    assert sorted(unit.videos) == sorted([broken.stem, good.stem])
    with pytest.raises(InputError, match=str(broken)):
        extract_unit(lake, unit, plan.clips, plan.videos, config, run_id=run)
    lake.finish_run(run, "failed", 1, 1, 1)
    (failed,) = failed_units(lake)
    assert list(failed["videos"]) == [broken.stem] and failed["part"] == part_key([broken.stem])
    assert str(broken) in failed["error_message"] and failed["error_type"] == "InputError"
    assert lake.read_table("clips").column("video_id").to_pylist() == [good.stem]
    assert plan_units(lake, "hdepic", {v: s.fingerprint for v, s in plan.videos.items()}, 1) == [], \
        "the committed video is not planned again, the failed one waits for rerun-failed"

    broken.write_bytes(backup)  # repaired: the rerun redoes its part alone
    rerun = lake.start_run("rerun-failed", {})
    (again,) = replan_failed(lake, rerun_items(lake), rerun).values()
    (redo,) = again.units
    assert (redo.part, list(redo.videos)) == (failed["part"], [broken.stem])
    assert extract_unit(lake, redo, again.clips, again.videos, config, run_id=rerun)["clips"] == 1
    clips = lake.read_table("clips").column("clip_id").to_pylist()
    assert len(clips) == len(set(clips)) == 2 and failed_units(lake) == []
