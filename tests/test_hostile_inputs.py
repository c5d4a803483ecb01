"""Inputs written by someone hostile or careless: dataset ids that lead out of the source root, a narrations pickle
that runs code, SQL that writes into the lake, ledger files of the wrong shape. Each is refused with an error that
names the file, record and field, and what sits beside it (sibling videos, committed files) is untouched.
The `test_class<N>_*` cases at the end are one per class of issue 16 (1 crash before curation, 2 unsafe ids,
3 code in a pickle, 4 metadata against the stream, 5 writes behind the lake's back, 6 bad values and retries,
7 surprises: concurrent writers, a moved corpus, a mistyped lake); bench/fault_matrix.py runs them through the CLI."""
import hashlib
import json
import os
import pickle
import shutil
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pandas as pd
import pytest

import sample_rows

from egolake import catalog
from egolake.cli import main
from egolake.errors import InputError, UnsafePathError
from egolake.lake import Lake
from tasks.adapters import list_candidates
from tasks.adapters.base import safe_join
from tasks.adapters.hdepic import DataFrameUnpickler, read_narrations


def _copy_corpus(small_corpus, tmp_path, dataset) -> Path:
    root = tmp_path / "sources" / dataset
    shutil.copytree(small_corpus / dataset, root)
    return root


def _the_reject(found):
    """The one reject the hostile input causes (Ego4D's unused second narration pass is a reject of its own)."""
    (reject,) = [r for r in found.rejects if r.reason != "second_narration_pass"]
    return reject


# ---------------------------------------------------------------- ids that become paths

@pytest.mark.parametrize("names, problem", [
    (("..", "etc"), "'..' is not a file or folder name"),
    (("", "etc", "passwd"), "an empty path component (an absolute path"),
    (("a/b.mp4",), "'/' inside the name 'a/b.mp4'"),
    (("a\\b",), "'\\' inside the name"),
    (("a\0b",), "a NUL byte inside the name"),
    ((float("nan"),), "expected a name, got nan"),
])
def test_safe_join_refuses_names_that_are_not_one_plain_component(tmp_path, names, problem):
    with pytest.raises(UnsafePathError, match="ann.json, record r7, field 'video_uid': unsafe path") as err:
        safe_join(tmp_path, *names, file="ann.json", record="r7", field="video_uid")
    assert problem in err.value.problem


def test_safe_join_refuses_a_symlink_out_of_the_root(tmp_path):
    (tmp_path / "root").mkdir()
    (tmp_path / "outside").mkdir()
    (tmp_path / "root" / "link").symlink_to(tmp_path / "outside")
    root = tmp_path / "root"
    assert safe_join(root, "inside.mp4", file="f", record="r", field="x") == root / "inside.mp4"
    with pytest.raises(UnsafePathError, match=r"link/evil.mp4 resolves to .*/outside/evil.mp4, outside the source"):
        safe_join(root, "link", "evil.mp4", file="f", record="r", field="x")


def test_ego4d_video_uid_cannot_leave_the_source_root(small_corpus, tmp_path):
    root = _copy_corpus(small_corpus, tmp_path, "ego4d")
    before = list_candidates("ego4d", root)
    hostile = "../../../outside/evil"
    meta_path, narration_path = root / "v2" / "ego4d.json", root / "v2" / "annotations" / "narration.json"
    meta, narrations = json.loads(meta_path.read_text()), json.loads(narration_path.read_text())
    meta["videos"].append({**meta["videos"][0], "video_uid": hostile})
    narrations[hostile] = next(iter(narrations.values()))
    meta_path.write_text(json.dumps(meta))
    narration_path.write_text(json.dumps(narrations))
    # the file the id points at exists: only the check keeps egolake from reading it
    (tmp_path / "outside").mkdir()
    shutil.copy(next(iter(before.videos.values())).path, tmp_path / "outside" / "evil.mp4")

    found = list_candidates("ego4d", root)
    reject = _the_reject(found)
    assert (reject.reason, reject.file, reject.record, reject.field, reject.video_id) == (
        "unsafe_path", str(narration_path), hostile, "video_uid", hostile)
    assert "'/' inside the name '../../../outside/evil.mp4'" in reject.message
    assert hostile not in found.videos
    assert found.clips == before.clips  # the sibling video's clips are untouched


def test_egoexo4d_root_dir_cannot_leave_the_source_root(small_corpus, tmp_path):
    root = _copy_corpus(small_corpus, tmp_path, "egoexo4d")
    before = list_candidates("egoexo4d", root)
    takes_path = root / "takes.json"
    takes = json.loads(takes_path.read_text())
    take = takes[0]
    takes.append({**take, "take_uid": "evil-take", "take_name": "evil", "root_dir": "../outside"})
    takes_path.write_text(json.dumps(takes))
    for path in root.glob("annotations/atomic_descriptions_*.json"):
        doc = json.loads(path.read_text())
        if take["take_uid"] in doc["annotations"]:
            doc["annotations"]["evil-take"] = doc["annotations"][take["take_uid"]]
            path.write_text(json.dumps(doc))
    shutil.copytree(root / take["root_dir"], tmp_path / "sources" / "outside")  # what the id points at exists

    found = list_candidates("egoexo4d", root)
    reject = _the_reject(found)
    assert (reject.reason, reject.file, reject.record, reject.field, reject.video_id) == (
        "unsafe_path", str(takes_path), f"[{len(takes) - 1}] evil", "root_dir", "evil-take")
    assert "unsafe path '../outside': '..' is not a file or folder name" in reject.message
    assert "evil-take" not in found.videos
    assert found.clips == before.clips


def test_hdepic_participant_id_cannot_leave_the_source_root(small_corpus, tmp_path):
    root = _copy_corpus(small_corpus, tmp_path, "hdepic")
    before = list_candidates("hdepic", root)
    path = root / "narrations-and-action-segments" / "HD_EPIC_Narrations.pkl"
    frame = pd.read_pickle(path)  # our own synthetic file: trusted
    evil = frame[frame.video_id == frame.video_id[0]].copy()
    evil["video_id"], evil["participant_id"] = "P99-evil", "../../outside"
    evil["unique_narration_id"] = [f"P99-evil-{i}" for i in range(len(evil))]
    pd.concat([frame, evil], ignore_index=True).to_pickle(path)
    (tmp_path / "sources" / "outside").mkdir()
    shutil.copy(next(iter(before.videos.values())).path, tmp_path / "sources" / "outside" / "P99-evil.mp4")

    found = list_candidates("hdepic", root)
    reject = _the_reject(found)
    assert (reject.reason, reject.file, reject.record, reject.field, reject.video_id) == (
        "unsafe_path", str(path), "P99-evil", "participant_id", "P99-evil")
    assert "'/' inside the name '../../outside'" in reject.message
    assert "P99-evil" not in found.videos
    assert found.clips == before.clips


def test_nymeria_sequence_with_a_symlink_out_of_the_root_is_rejected(small_corpus, tmp_path):
    root = _copy_corpus(small_corpus, tmp_path, "nymeria")
    before = list_candidates("nymeria", root)
    (seq,) = (p for p in root.iterdir() if p.is_dir())
    # a second sequence whose annotations are inside but whose recording is a symlink to elsewhere
    hostile = root / f"{seq.name}_evil"
    shutil.copytree(seq / "narration", hostile / "narration")
    shutil.copy(seq / "metadata.json", hostile / "metadata.json")
    shutil.copytree(seq / "recording_head", tmp_path / "outside" / "recording_head")
    (hostile / "recording_head").symlink_to(tmp_path / "outside" / "recording_head", target_is_directory=True)

    found = list_candidates("nymeria", root)
    reject = _the_reject(found)
    video = hostile / "recording_head" / "data" / "data.mp4"
    assert (reject.reason, reject.file, reject.record, reject.video_id) == (
        "unsafe_path", str(video), hostile.name, hostile.name)
    assert f"resolves to {(tmp_path / 'outside').resolve()}" in reject.message
    assert "outside the source root" in reject.message
    assert hostile.name not in found.videos
    assert found.clips == before.clips


def test_extraction_refuses_a_side_car_frame_that_links_out(small_corpus, tmp_path):
    from tasks.camera.pinhole import Intrinsics
    from tasks.ingest.unit import VideoClips
    from tasks.video.decode import VideoWindows

    root = _copy_corpus(small_corpus, tmp_path, "ego4d")
    found = list_candidates("ego4d", root)
    video = next(iter(found.videos.values()))
    clip = next(c for c in found.clips if c["video_id"] == video.video_id)
    shared = VideoClips(video, 15.0, Intrinsics(100.0, 100.0, 80.0, 60.0))
    with VideoWindows(video.path, video.fps) as windows:
        assert shared.clip_input(windows, clip, None).depth is not None
    (tmp_path / "outside").mkdir()
    for frame in video.depth_dir.glob("*.png"):  # every depth frame a link to a file outside the root
        target = tmp_path / "outside" / frame.name
        shutil.move(frame, target)
        frame.symlink_to(target)
    with VideoWindows(video.path, video.fps) as windows:
        with pytest.raises(UnsafePathError, match="outside the source root"):
            shared.clip_input(windows, clip, None)


def test_a_lead_in_frame_the_video_lacks_is_left_out_and_a_missing_lead_in_depth_is_named(small_corpus, tmp_path):
    """The frames before a clip are evidence beside it: a recording that dropped the one half a second before leaves
    the lead-in without it and the clip as it was; its depth sidecar missing is bad input like any other, named."""
    from tasks.camera.pinhole import Intrinsics
    from tasks.ingest.unit import VideoClips
    from tasks.video.decode import VideoWindows

    root = _copy_corpus(small_corpus, tmp_path, "ego4d")
    found = list_candidates("ego4d", root)
    video = next(v for v in found.videos.values() if v.depth_dir is not None)
    clip = next(c for c in found.clips if c["video_id"] == video.video_id and c["t_start"] >= 0.5)
    dropped_k = round((clip["t_start"] - 0.5) * video.fps)

    class DroppedFrame:  # the recording lost frame `dropped_k`
        def __init__(self, inner):
            self.inner = inner

        def window(self, t_start, t_end, stride=1, record=None):
            if t_start * video.fps <= dropped_k <= t_end * video.fps and t_end < clip["t_start"]:
                raise InputError(video.path, record, None, f"no frames in [{t_start:.3f}, {t_end:.3f}] s")
            return self.inner.window(t_start, t_end, stride, record)

    shared = VideoClips(video, 15.0, Intrinsics(100.0, 100.0, 80.0, 60.0), object_masks=False, hand_labels=False)
    with VideoWindows(video.path, video.fps) as windows:
        plain = shared.clip_input(windows, clip, None)
        led = shared.clip_input(DroppedFrame(windows), clip, None, (0.5, 0.25))
    assert np.array_equal(led.frames, plain.frames) and np.array_equal(led.depth, plain.depth)
    kept_k = round((clip["t_start"] - 0.25) * video.fps)
    assert np.allclose(led.lead_in.timestamps, [kept_k / video.fps, plain.timestamps[0]])

    missing = video.depth_dir / f"{kept_k:06d}.png"
    missing.unlink()
    with VideoWindows(video.path, video.fps) as windows:
        with pytest.raises(InputError, match="missing or unreadable side-car image") as error:
            shared.clip_input(windows, clip, None, (0.5, 0.25))
    assert error.value.file == str(missing) and error.value.record == f"clip {clip['annotation_uid']}"


# ---------------------------------------------------------------- metadata that disagrees with the video

def test_nymeria_fps_that_disagrees_with_the_stream_is_rejected_with_both_values(small_corpus, tmp_path):
    from tasks.adapters.base import probe_video

    root = _copy_corpus(small_corpus, tmp_path, "nymeria")
    (seq,) = (p for p in root.iterdir() if p.is_dir())
    stream_fps = probe_video(seq / "recording_head" / "data" / "data.mp4").fps
    meta = json.loads((seq / "metadata.json").read_text())
    meta["sensor"]["rgb_camera_fps"] = stream_fps * 2
    (seq / "metadata.json").write_text(json.dumps(meta))

    found = list_candidates("nymeria", root)
    reject = _the_reject(found)
    assert (reject.reason, reject.file, reject.record, reject.field) == (
        "metadata_mismatch", str(seq / "metadata.json"), seq.name, "sensor.rgb_camera_fps")
    assert f"says {stream_fps * 2:g} fps" in reject.message and f"runs at {stream_fps:g} fps" in reject.message
    assert not found.videos and not found.clips


def test_ego4d_frame_size_that_disagrees_with_the_stream_is_rejected(small_corpus, tmp_path):
    root = _copy_corpus(small_corpus, tmp_path, "ego4d")
    before = list_candidates("ego4d", root)
    meta_path = root / "v2" / "ego4d.json"
    meta = json.loads(meta_path.read_text())
    lying = meta["videos"][0]
    actual = before.videos[lying["video_uid"]]
    lying["video_metadata"].update(display_resolution_width=actual.width * 2, display_resolution_height=actual.height * 2)
    meta_path.write_text(json.dumps(meta))

    found = list_candidates("ego4d", root)
    reject = _the_reject(found)
    assert (reject.reason, reject.record, reject.field) == (
        "metadata_mismatch", lying["video_uid"], "video_metadata.display_resolution_width/height")
    assert f"says {actual.width * 2}x{actual.height * 2}, the video" in reject.message
    assert f"is {actual.width}x{actual.height}" in reject.message
    assert set(found.videos) == set(before.videos) - {lying["video_uid"]}  # the other videos are listed as before


def _stub_colmap(monkeypatch, tmp_path):
    from tasks.camera import colmap
    from tasks.camera.pinhole import Intrinsics

    monkeypatch.setenv("EGOLAKE_CACHE", str(tmp_path / "cache"))
    monkeypatch.setattr(colmap, "sample_frames", lambda path: [])
    monkeypatch.setattr(colmap, "estimate_from_frames",
                        lambda frames: (Intrinsics(100.0, 100.0, 80.0, 60.0), {"params": [100.0, 80.0, 60.0, 0.0]}))
    return colmap


def test_colmap_cache_is_written_inside_its_folder_only(monkeypatch, tmp_path):
    colmap = _stub_colmap(monkeypatch, tmp_path)
    video = SimpleNamespace(dataset="ego4d", video_id="../../../outside/evil", fingerprint="f0",
                            path=tmp_path / "v.mp4")
    with pytest.raises(UnsafePathError, match="record ../../../outside/evil, field 'video_id': unsafe path"):
        colmap.estimate_video_intrinsics(video)
    assert [p for p in tmp_path.rglob("*")] == []  # nothing written, in the cache or elsewhere

    # a cache entry that is a symlink out of the cache folder is neither read nor written through
    good = SimpleNamespace(dataset="ego4d", video_id="vid1", fingerprint="f0", path=tmp_path / "v.mp4")
    entry = tmp_path / "cache" / "colmap" / f"ego4d-vid1-f0-v{colmap.ESTIMATOR_VERSION}.json"
    entry.parent.mkdir(parents=True)
    (tmp_path / "elsewhere.json").write_text("{}")
    entry.symlink_to(tmp_path / "elsewhere.json")
    with pytest.raises(UnsafePathError, match="outside the source root"):
        colmap.estimate_video_intrinsics(good)
    assert (tmp_path / "elsewhere.json").read_text() == "{}"

    entry.unlink()
    assert colmap.estimate_video_intrinsics(good).fx == 100.0
    assert entry.is_file()


# ---------------------------------------------------------------- the HD-EPIC narrations pickle

class _RunsCode:
    """Unpickling this calls `call(argument)`: what a malicious pickle does."""

    def __init__(self, call, argument):
        self.call, self.argument = call, argument

    def __reduce__(self):
        return self.call, (self.argument,)


def _write_hostile_pickle(path: Path, payload) -> None:
    frame = pd.read_pickle(path)
    frame.at[0, "narration"] = payload  # a DataFrame as expected, one cell carrying the payload
    with open(path, "wb") as fh:
        pickle.dump(frame, fh, protocol=5)


@pytest.mark.parametrize("call, refused", [(eval, "builtins.eval"), (os.system, f"{os.system.__module__}.system")])
def test_hdepic_pickle_that_runs_code_is_refused_and_runs_nothing(small_corpus, tmp_path, call, refused):
    root = _copy_corpus(small_corpus, tmp_path, "hdepic")
    path = root / "narrations-and-action-segments" / "HD_EPIC_Narrations.pkl"
    marker = tmp_path / "ran"
    code = f"open({str(marker)!r}, 'w').write('ran')" if call is eval else f"touch {marker}"
    _write_hostile_pickle(path, _RunsCode(call, code))

    with pytest.raises(InputError, match=f"HD_EPIC_Narrations.pkl: refusing to unpickle {refused}: only the pandas"):
        list_candidates("hdepic", root)
    assert not marker.exists()

    # through ingest's planning step: a failed attempt in the ledger, with the error (the command exits non-zero)
    from tasks.ingest.stage import plan_dataset

    lake = Lake(tmp_path / "lake")
    with pytest.raises(InputError):
        plan_dataset(lake, "hdepic", root, 4, run_id="r1")
    (attempt,) = lake.latest_attempts().values()
    assert attempt["status"] == "failed" and attempt["error_type"] == "InputError"
    assert f"refusing to unpickle {refused}" in attempt["error_message"] and str(path) in attempt["error_message"]
    assert not marker.exists()


def test_hdepic_pickle_that_is_not_a_dataframe_is_named(tmp_path):
    path = tmp_path / "HD_EPIC_Narrations.pkl"
    path.write_bytes(pickle.dumps({"video_id": ["P01-1"]}))
    with pytest.raises(InputError, match="HD_EPIC_Narrations.pkl: expected a pickled pandas DataFrame, found a dict"):
        read_narrations(path)
    path.write_bytes(b"\x80\x05garbage")
    with pytest.raises(InputError, match="HD_EPIC_Narrations.pkl: unreadable pickle"):
        read_narrations(path)


@pytest.mark.parametrize("protocol", [4, 5])
def test_dataframe_pickles_of_every_common_column_type_load(tmp_path, protocol):
    frame = pd.DataFrame({
        "text": ["a", "b", None], "number": [1.5, np.nan, 2.0], "count": [1, 2, 3], "flag": [True, False, True],
        "labels": [["take"], [], [np.int64(3)]], "pairs": [[("take", "cup")], [], []],
        "when": pd.to_datetime(["2024-01-01", "2024-01-02", None]),
        "when_utc": pd.to_datetime(["2024-01-01", "2024-01-02", "2024-01-03"]).tz_localize("UTC"),
        "took": pd.to_timedelta([1, 2, 3], unit="s"), "kind": pd.Categorical(["x", "y", "x"]),
    }, index=pd.Index([10, 20, 30]))
    path = tmp_path / "frame.pkl"
    frame.to_pickle(path, protocol=protocol)
    pd.testing.assert_frame_equal(read_narrations(path), frame)


def test_numpy_1_and_2_module_paths_resolve_to_the_installed_numpy(tmp_path):
    import io

    unpickler = DataFrameUnpickler(io.BytesIO(b""), tmp_path / "x.pkl")
    for module in ("numpy.core.multiarray", "numpy._core.multiarray"):
        assert unpickler.find_class(module, "_reconstruct") is np.ndarray.__reduce__(np.zeros(1))[0]
    with pytest.raises(InputError, match="refusing to unpickle numpy.core.multiarray.frombuffer"):
        unpickler.find_class("numpy.core.multiarray", "frombuffer")


# ---------------------------------------------------------------- egolake sql and the ledger

def _committed_lake(tmp_path) -> tuple[Lake, Path]:
    lake = Lake(tmp_path / "lake")
    run_id = lake.start_run("test")
    with lake.attempt(stage="extract", dataset="ego4d", shard=0, run_id=run_id) as att:
        rel = att.write("clips", sample_rows.clips(5, dataset="ego4d", seed=0, shard=0))
    lake.finish_run(run_id, "succeeded", 1, 0, 5)
    catalog.refresh(lake)  # writes the empty tables' schema files once, before the tests take their digests
    return lake, Path(lake.root) / rel


def _digest(folder: Path) -> dict[str, str]:
    return {str(p.relative_to(folder)): hashlib.sha1(p.read_bytes()).hexdigest()
            for p in sorted(folder.rglob("*")) if p.is_file() and p.suffix in (".parquet", ".json")}


@pytest.mark.parametrize("statement, kind", [
    ("COPY (SELECT * FROM clips) TO '{committed}'", "COPY"),
    ("COPY (SELECT 1 AS files) TO '{lake}/_ledger/attempts/stage=extract/x.json'", "COPY"),
    ("ATTACH '{other}' (READ_WRITE)", "ATTACH"),
    ("SELECT 1; COPY (SELECT 1) TO '{other}.csv'", "COPY"),
    ("EXPORT DATABASE '{lake}/export'", "EXPORT"),
    ("SET enable_external_access = true", "SET"),
])
def test_sql_runs_queries_only(tmp_path, capsys, statement, kind):
    lake, committed = _committed_lake(tmp_path)
    sql = statement.format(committed=committed, lake=lake.root, other=tmp_path / "other.db")
    before = _digest(Path(lake.root))
    assert main(["sql", "--lake", lake.root, sql]) == 2
    assert f"({kind}) is not a query: egolake sql runs read-only statements" in capsys.readouterr().err
    assert _digest(Path(lake.root)) == before
    assert not (tmp_path / "other.db").exists() and not (tmp_path / "other.db.csv").exists()


def test_sql_reads_the_lake_and_nothing_else(tmp_path, capsys):
    lake, _ = _committed_lake(tmp_path)
    assert main(["sql", "--lake", lake.root, "--format", "csv",
                 "WITH c AS (SELECT * FROM clips) SELECT count(*) AS n FROM c"]) == 0
    assert capsys.readouterr().out.splitlines() == ['"n"', "5"]
    (tmp_path / "private.csv").write_text("secret\n1\n")
    assert main(["sql", "--lake", lake.root, f"SELECT * FROM read_csv('{tmp_path / 'private.csv'}')"]) == 2
    assert "file system operations are disabled by configuration" in capsys.readouterr().err


def test_sql_allow_write_writes_outside_the_lake_only(tmp_path, capsys, monkeypatch):
    lake, committed = _committed_lake(tmp_path)
    before = _digest(Path(lake.root))
    monkeypatch.chdir(tmp_path)
    for sql in (f"COPY (SELECT * FROM clips) TO '{committed}'",
                'COPY clips TO "lake/bronze/clips/dataset=ego4d/extra.parquet"',  # an identifier, relative to here
                f"ATTACH '{lake.root}/catalog.duckdb' AS c2 (READ_WRITE)"):
        assert main(["sql", "--lake", lake.root, "--allow-write", sql]) == 2
        assert f"inside the lake {lake.root}: egolake sql never writes into the lake" in capsys.readouterr().err
    assert _digest(Path(lake.root)) == before

    out = tmp_path / "export" / "clips.parquet"
    out.parent.mkdir()
    assert main(["sql", "--lake", lake.root, "--allow-write", f"COPY (SELECT * FROM clips) TO '{out}'"]) == 0
    assert pd.read_parquet(out).shape[0] == 5
    assert main(["sql", "--lake", lake.root, "--out", str(committed), "SELECT 1"]) == 2
    assert "is inside the lake" in capsys.readouterr().err
    assert _digest(Path(lake.root)) == before


def test_sql_on_an_object_store_lake_is_confined_to_it(tmp_path, capsys, monkeypatch):
    monkeypatch.setenv("EGOLAKE_CACHE", str(tmp_path / "cache"))
    url = f"memory://hostile-{tmp_path.name}/lake"
    lake = Lake(url)
    with lake.attempt(stage="extract", dataset="ego4d", shard=0, run_id="r1") as att:
        att.write("clips", sample_rows.clips(5, dataset="ego4d", seed=0, shard=0))
    assert main(["sql", "--lake", url, "--format", "csv", "SELECT count(*) AS n FROM clips"]) == 0
    assert capsys.readouterr().out.splitlines() == ['"n"', "5"]
    assert main(["sql", "--lake", url, "--allow-write", f"COPY (SELECT 1) TO '{url}/bronze/x.parquet'"]) == 2
    assert "inside the lake" in capsys.readouterr().err
    assert not lake.fs.exists(f"{lake.root}/bronze/x.parquet")


@pytest.mark.parametrize("record, problem", [
    ({"a": 1}, "missing 'run_id'"),
    ([1, 2], "expected a JSON object, found list"),
    ("FILES", "missing 'files'"),
    ("STATUS", "missing 'status'"),
    ("OUTSIDE", "files[0].path '../../secret.parquet' is not a relative path to a Parquet file"),
])
def test_malformed_manifest_is_reported_and_skipped(tmp_path, capsys, caplog, record, problem):
    lake, committed = _committed_lake(tmp_path)
    (good,) = lake.manifests()
    good = {k: v for k, v in good.items() if k != "manifest"}
    if record == "FILES":
        record = {k: v for k, v in good.items() if k != "files"}
    elif record == "STATUS":
        record = {k: v for k, v in good.items() if k != "status"}
    elif record == "OUTSIDE":
        record = {**good, "attempt": 2, "files": [{"table": "clips", "path": "../../secret.parquet", "rows": 1}]}
    bad = Path(lake.root) / "_ledger" / "attempts" / "stage=extract" / "dataset=ego4d" / "shard=0" / "x.a000009.ab.json"
    bad.write_text(json.dumps(record))
    before = _digest(Path(lake.root))

    assert main(["sql", "--lake", lake.root, "--format", "csv", "SELECT count(*) AS n FROM clips"]) == 0
    assert capsys.readouterr().out.splitlines() == ['"n"', "5"]
    assert main(["shards", "--lake", lake.root]) == 0
    assert main(["gc", "--lake", lake.root, "--grace-hours", "0"]) == 0
    assert "deleted 0 superseded and 0 orphaned" in capsys.readouterr().out
    warnings = [r.getMessage() for r in caplog.records if r.name == "egolake.lake"]
    assert warnings and all(f"skipped ledger file {bad}: {problem}" in w for w in warnings)
    assert _digest(Path(lake.root)) == before


def test_malformed_run_record_is_reported_and_skipped(tmp_path, capsys, caplog):
    lake, _ = _committed_lake(tmp_path)
    bad = Path(lake.root) / "_ledger" / "runs" / "x.json"
    bad.write_text(json.dumps({"run_id": "x", "flow": "ingest", "status": "running", "started_at": 17}))
    assert main(["runs", "--lake", lake.root]) == 0
    assert "test" in capsys.readouterr().out
    assert any(f"skipped ledger file {bad}: 'started_at' is 17" in r.getMessage() for r in caplog.records)


# ---------------------------------------------------------------- what is retried

def test_only_transient_io_is_retried():
    import errno

    import numpy as np

    from egolake.errors import is_transient

    class EndpointConnectionError(Exception):  # botocore's, matched by name
        pass

    def caused_by(cause):
        try:
            raise RuntimeError("task failed") from cause
        except RuntimeError as exc:
            return exc

    retried = [ConnectionResetError(), TimeoutError(), OSError(errno.EIO, "I/O error"), EndpointConnectionError(),
               caused_by(ConnectionRefusedError())]
    not_retried = [OverflowError("cannot convert float infinity to integer"), np.linalg.LinAlgError("SVD"),
                   FileNotFoundError(2, "No such file", "instances.json"), KeyError("files"),
                   InputError("a.json", "r1", "t", "bad"), None]
    assert [is_transient(e) for e in retried] == [True] * len(retried)
    assert [is_transient(e) for e in not_retried] == [False] * len(not_retried)


def test_infinite_timestamps_and_non_finite_slam_poses_are_named(tmp_path):
    from tasks.adapters import aria
    from tasks.adapters.base import as_float

    with pytest.raises(InputError, match=r"n.json, record r3, field 'timestamp_sec': expected a finite number"):
        as_float(json.loads('{"t": 1e999}')["t"], "n.json", "r3", "timestamp_sec")
    csv = tmp_path / "closed_loop_trajectory.csv"
    columns = aria.POSE_COLUMNS
    rows = [[0, 0, 0, 0, 0, 0, 0, 1], [1000, 0, float("nan"), 0, 0, 0, 0, 1]]
    pd.DataFrame(rows, columns=list(columns)).to_csv(csv, index=False)
    with pytest.raises(InputError, match=rf"{csv}, record row 1, field '{columns[2]}': nan is not a finite number"):
        aria.world_from_camera(csv, np.array([500_000]), np.eye(4))


def test_annotation_json_of_the_wrong_shape_or_encoding_is_named(small_corpus, tmp_path):
    root = _copy_corpus(small_corpus, tmp_path, "ego4d")
    narration = root / "v2" / "annotations" / "narration.json"
    narration.write_text(json.dumps([{"narration_text": "#C C picks the cup"}]))
    with pytest.raises(InputError, match=rf"{narration}: expected a JSON object at the top level, got list"):
        list_candidates("ego4d", root)
    narration.write_bytes('{"v1": "caf\u00e9"}'.encode("latin-1"))
    with pytest.raises(InputError, match=rf"{narration}, record byte 11: not UTF-8 text: invalid continuation byte"):
        list_candidates("ego4d", root)


def test_a_timestamp_outside_its_video_is_one_reject_not_a_failed_unit(small_corpus, tmp_path):
    root = _copy_corpus(small_corpus, tmp_path, "ego4d")
    before = list_candidates("ego4d", root)
    narration = root / "v2" / "annotations" / "narration.json"
    narrations = json.loads(narration.read_text())
    video_uid, passes = next(iter(narrations.items()))
    pass_name = next(name for name, p in passes.items() if (p or {}).get("narrations"))
    entries = passes[pass_name]["narrations"]
    template = next(e for e in entries if e["narration_text"].lower().startswith("#c"))
    entries += [{**template, "annotation_uid": "early", "timestamp_sec": -5.0},
                {**template, "annotation_uid": "late", "timestamp_sec": 1e6}]
    narration.write_text(json.dumps(narrations))

    found = list_candidates("ego4d", root)
    out_of_range = [r for r in found.rejects if r.reason == "timestamp_out_of_range"]
    assert [(r.annotation_uid, r.field, r.record) for r in out_of_range] == [
        ("early", "timestamp_sec", f"{video_uid}.{pass_name}.narrations[{len(entries) - 2}]"),
        ("late", "timestamp_sec", f"{video_uid}.{pass_name}.narrations[{len(entries) - 1}]")]
    duration = found.videos[video_uid].duration
    assert duration > 1 and f"1e+06 s is outside the video (0-{duration:g} s)" in out_of_range[1].message
    assert found.clips == before.clips  # the valid siblings are all there, the unit will not fail for them


# ---------------------------------------------------------------- one case per class of issue 16, end to end
# Each runs the stage functions (or the CLI) on a copy of the small synthetic corpus and checks the error text,
# the ledger or rejects row, and that the siblings (other videos, units, datasets) are untouched.

KILLED_BEFORE_CURATION = """
import os, signal, sys
from egolake.lake import Lake
from tasks.ingest.stage import plan_dataset
from tasks.ingest.unit import IngestConfig, extract_unit
lake = Lake(sys.argv[1])
run = lake.start_run("ingest", {"sources": {"nymeria": sys.argv[2]}})
plan = plan_dataset(lake, "nymeria", sys.argv[2], 2, run)
for unit in plan.units:
    extract_unit(lake, unit, plan.clips_of(unit), plan.videos_of(unit), IngestConfig(), run)
os.kill(os.getpid(), signal.SIGKILL)  # dies between extraction and curation, as a killed ingest did
"""


def test_class1_a_run_killed_before_curation_is_abandoned_and_its_shards_curated_next(
        prefect_api, small_corpus, tmp_path, capsys):
    import subprocess
    import sys

    from tasks.curate.stage import pending_curation, pending_normalization

    root = _copy_corpus(small_corpus, tmp_path, "nymeria")
    lake = Lake(tmp_path / "lake")
    proc = subprocess.run([sys.executable, "-c", KILLED_BEFORE_CURATION, lake.root, str(root)], timeout=600)
    assert proc.returncode == -9
    (run,) = lake.runs().to_pylist()
    assert run["status"] == "abandoned", "the killed run does not stay `running`"
    extracted = lake.committed("extract")
    assert extracted and pending_curation(lake) == sorted({(m["dataset"], m["shard"]) for m in extracted.values()})
    assert lake.read_table("episodes").num_rows == 0

    assert main(["rerun-failed", "--lake", lake.root, "--camera-motion", "slam"]) == 0
    assert lake.committed("extract") == extracted, "nothing re-extracted: the committed siblings are untouched"
    assert lake.read_table("episodes").num_rows == lake.read_table("trajectories").num_rows > 0
    assert pending_curation(lake) == [] and pending_normalization(lake) == []
    assert [k[1] for k in lake.committed("normstats")] == ["nymeria"]


def test_class2_an_unsafe_id_is_a_committed_reject_and_its_siblings_are_planned(small_corpus, tmp_path):
    from tasks.ingest.stage import plan_dataset

    root = _copy_corpus(small_corpus, tmp_path, "ego4d")
    before = list_candidates("ego4d", root)
    narration_path = root / "v2" / "annotations" / "narration.json"
    narrations = json.loads(narration_path.read_text())
    narrations["../../outside/evil"] = next(iter(narrations.values()))
    narration_path.write_text(json.dumps(narrations))
    meta_path = root / "v2" / "ego4d.json"
    meta = json.loads(meta_path.read_text())
    meta["videos"].append({**meta["videos"][0], "video_uid": "../../outside/evil"})
    meta_path.write_text(json.dumps(meta))

    lake = Lake(tmp_path / "lake")
    plan = plan_dataset(lake, "ego4d", root, 2, run_id="r1")
    (row,) = [r for r in lake.read_table("rejects").to_pylist() if r["reason"] != "second_narration_pass"]
    assert (row["reason"], row["file"], row["record"], row["field"]) == (
        "unsafe_path", str(narration_path), "../../outside/evil", "video_uid")
    assert "unsafe path" in row["message"]
    assert plan.clips == before.clips and {v for u in plan.units for v in u.videos} == set(before.videos)


def test_class5_a_committed_file_overwritten_behind_egolake_is_refused_and_rerun(tmp_path, capsys):
    from tasks.ingest.stage import rerun_items

    lake, committed = _committed_lake(tmp_path)
    with lake.attempt(stage="extract", dataset="ego4d", shard=1, run_id="r2") as att:
        att.write("clips", sample_rows.clips(3, dataset="ego4d", seed=1, shard=1))
    table = pd.read_parquet(committed)
    pd.concat([table, table]).to_parquet(committed)  # duplicate clip ids, as `COPY ... TO` it once did
    assert main(["sql", "--lake", lake.root, "SELECT count(*) FROM clips"]) == 2
    err = capsys.readouterr().err
    assert f"committed file {committed} is " in err and "bytes, its commit wrote" in err
    (item,) = rerun_items(lake)
    assert (item.stage, item.dataset, item.shard) == ("extract", "ego4d", 0), "rerun-failed redoes that unit"
    assert lake.read_table("clips", shard=1).num_rows == 3, "the sibling shard reads as before"


def test_class6_a_non_finite_pose_fails_its_unit_once_naming_the_file_and_siblings_commit(small_corpus, tmp_path):
    from egolake.errors import is_transient
    from tasks.adapters import aria
    from tasks.ingest.stage import plan_dataset
    from tasks.ingest.unit import IngestConfig, extract_unit

    lake = Lake(tmp_path / "lake")
    roots = {name: _copy_corpus(small_corpus, tmp_path, name) for name in ("hdepic", "nymeria")}
    (csv,) = roots["hdepic"].rglob("closed_loop_trajectory.csv")
    poses = pd.read_csv(csv)
    poses[aria.POSE_COLUMNS[2]] = float("nan")
    poses.to_csv(csv, index=False)
    errors = {}
    for name, root in roots.items():
        plan = plan_dataset(lake, name, root, 2, run_id="r1")
        for unit in plan.units:
            try:
                extract_unit(lake, unit, plan.clips_of(unit), plan.videos_of(unit), IngestConfig(), "r1")
            except InputError as exc:
                errors[name] = exc
    assert set(errors) == {"hdepic"} and not is_transient(errors["hdepic"]), "bad input is not retried"
    (failed,) = [m for m in lake.manifests("extract") if m["status"] == "failed"]
    assert (failed["dataset"], failed["error_type"], failed["attempt"]) == ("hdepic", "InputError", 1)
    assert f"{csv}, record row 0, field '{aria.POSE_COLUMNS[2]}': nan is not a finite number" in failed["error_message"]
    assert lake.read_table("clips", dataset="nymeria").num_rows == len(list_candidates("nymeria", roots["nymeria"]).clips)


CONCURRENT_EXTRACT = """
import sys
from egolake.lake import Lake
from tasks.ingest.stage import plan_dataset
from tasks.ingest.unit import IngestConfig, extract_unit
lake = Lake(sys.argv[1])
plan = plan_dataset(lake, "nymeria", sys.argv[2], 2, sys.argv[3])
for unit in plan.units:
    print(extract_unit(lake, unit, plan.clips_of(unit), plan.videos_of(unit), IngestConfig(), sys.argv[3]), flush=True)
"""


def test_class7_two_processes_on_one_unit_do_its_work_once(small_corpus, tmp_path):
    import subprocess
    import sys
    import time

    from tasks.ingest.plan import plan_units

    root = _copy_corpus(small_corpus, tmp_path, "nymeria")
    lake = Lake(tmp_path / "lake")
    fingerprints = {v: s.fingerprint for v, s in list_candidates("nymeria", root).videos.items()}
    units = plan_units(Lake(tmp_path / "scratch"), "nymeria", fingerprints, 2)
    # a stalled writer holds the units until both processes have planned them: they meet at the lease
    held = [lake.lease("extract", u.dataset, u.shard, u.part) for u in units]
    procs = [subprocess.Popen([sys.executable, "-c", CONCURRENT_EXTRACT, lake.root, str(root), run],
                              stdout=subprocess.PIPE, text=True) for run in ("ra", "rb")]
    deadline = time.time() + 300
    while len(lake.manifests("plan")) < 2:
        assert time.time() < deadline and all(p.poll() is None for p in procs)
        time.sleep(0.2)
    for lease in held:
        lease.release()
    outputs = [p.communicate(timeout=600)[0] for p in procs]
    assert [p.returncode for p in procs] == [0, 0], outputs
    skipped = [line for out in outputs for line in out.splitlines() if "'skipped': 'r" in line]
    assert len(skipped) == len(units), "the second process waited for the unit, then left it to the first"
    extract = lake.manifests("extract")
    assert sorted((m["shard"], m["part"]) for m in extract) == sorted((u.shard, u.part) for u in units)
    numbers = [(m["stage"], m["shard"], m["attempt"]) for m in lake.manifests()]
    assert len(numbers) == len(set(numbers)), "attempt numbers are unique"
    clips = lake.read_table("clips").column("clip_id").to_pylist()
    assert len(clips) == len(set(clips)) == len(list_candidates("nymeria", root).clips)


def test_class7_a_moved_corpus_is_named_until_re_pointed(tmp_path, capsys):
    from export_helpers import small_lake

    lake, clips, episodes = small_lake(tmp_path / "corpus")
    video = Path(clips[0]["video_uri"])
    lake.record_source("ego4d", str(video.parent))
    out = ["show", episodes[0]["episode_id"], "--lake", lake.root]
    assert main([*out, "--out", str(tmp_path / "before.png")]) == 0
    shutil.move(video.parent, tmp_path / "moved")
    assert main([*out, "--out", str(tmp_path / "after.png")]) == 2
    assert f"source 'ego4d' at {video.parent}: {video} is missing" in capsys.readouterr().err
    assert main(["sources", "set", "ego4d", str(tmp_path / "moved"), "--lake", lake.root]) == 0
    assert main([*out, "--out", str(tmp_path / "after.png")]) == 0
    assert (tmp_path / "after.png").read_bytes() == (tmp_path / "before.png").read_bytes()


def test_class7_a_mistyped_lake_is_named_and_not_created(tmp_path, capsys):
    typo = tmp_path / "lkae"
    for command in (["sql", "SELECT 1"], ["shards"], ["sources"], ["export", "--out", str(tmp_path / "x")]):
        assert main([*command, "--lake", str(typo)]) == 2
        assert f"no lake at {typo} (no _ledger folder)" in capsys.readouterr().err
    assert not typo.exists()
