"""The shard commit protocol: visibility, supersession, failures, parts, attempt numbering, garbage collection."""
import os
import time

import pytest

import sample_rows
from egolake.lake import Lake


def _commit(lake, shard=0, n=10, seed=0, part="0", run_id="run-1", dataset="ego4d"):
    with lake.attempt(stage="curate", dataset=dataset, shard=shard, part=part, run_id=run_id, rows_in=n) as att:
        att.write("episodes", sample_rows.episodes(n, dataset=dataset, seed=seed, start=shard * 1000))
    return att


def test_commit_is_visible_with_ledger_record(lake):
    att = _commit(lake, n=7)
    table = lake.read_table("episodes")
    assert table.num_rows == 7
    assert table.schema.equals(sample_rows.episodes(1, dataset="x", seed=0).schema)
    (record,) = lake.manifests()
    assert record["status"] == "succeeded"
    assert (record["stage"], record["dataset"], record["shard"], record["attempt"]) == ("curate", "ego4d", 0, 1)
    assert record["rows_in"] == 7 and record["rows_out"] == 7
    assert [f["path"] for f in record["files"]] == [f["path"] for f in att.files]
    assert att.files[0]["path"].startswith("gold/episodes/dataset=ego4d/shard=0/0.a000001.")


def test_second_attempt_supersedes_never_duplicates(lake):
    _commit(lake, n=10, seed=1, run_id="run-1")
    _commit(lake, n=10, seed=2, run_id="run-2")
    table = lake.read_table("episodes")
    assert table.num_rows == 10
    assert len(set(table.column("episode_id").to_pylist())) == 10
    expected = sample_rows.episodes(10, dataset="ego4d", seed=2)
    assert table.column("bgts").to_pylist() == expected.column("bgts").to_pylist()
    assert sorted(m["attempt"] for m in lake.manifests()) == [1, 2]


def test_failed_attempt_keeps_previous_commit_and_records_error(lake):
    _commit(lake, n=5)
    with pytest.raises(RuntimeError, match="decoder exploded"):
        with lake.attempt(stage="curate", dataset="ego4d", shard=0, run_id="run-2") as att:
            att.write("episodes", sample_rows.episodes(3, dataset="ego4d", seed=9))
            raise RuntimeError("decoder exploded")
    assert lake.read_table("episodes").num_rows == 5
    latest = lake.latest_attempts("curate")[("curate", "ego4d", 0, "0")]
    assert latest["status"] == "failed" and latest["attempt"] == 2
    assert latest["error_type"] == "RuntimeError" and latest["error_message"] == "decoder exploded"
    assert latest["files"] == [] and latest["rows_out"] == 0
    parquet = [p for p in lake.fs.find(lake.root) if p.endswith(".parquet") and "/gold/" in p]
    assert len(parquet) == 1, "the failed attempt's data file must be removed"


def test_parts_of_one_shard_add_up_and_attempts_increase_across_parts(lake):
    _commit(lake, n=4, part="0")
    _commit(lake, n=6, part="inc-b", seed=3)
    _commit(lake, n=6, part="inc-b", seed=4)
    assert lake.read_table("episodes").num_rows == 10
    attempts = sorted((m["part"], m["attempt"]) for m in lake.manifests())
    assert attempts == [("0", 1), ("inc-b", 2), ("inc-b", 3)]


def test_read_table_filters_dataset(lake):
    _commit(lake, n=3, dataset="ego4d")
    _commit(lake, n=4, dataset="hdepic")
    assert lake.read_table("episodes", dataset="hdepic").num_rows == 4
    assert set(lake.read_table("episodes").column("dataset").to_pylist()) == {"ego4d", "hdepic"}


def test_gc_removes_superseded_and_old_orphans_only(lake):
    first = _commit(lake, n=3, seed=1)
    _commit(lake, n=3, seed=2)
    orphan_old = f"{lake.root}/gold/episodes/dataset=ego4d/shard=0/0.a000009.dead.0.parquet"
    orphan_new = f"{lake.root}/gold/episodes/dataset=ego4d/shard=0/0.a000010.live.0.parquet"
    for path in (orphan_old, orphan_new):
        with open(path, "wb") as fh:
            fh.write(b"partial")
    past = time.time() - 7200
    os.utime(orphan_old, (past, past))
    assert lake.gc(orphan_grace_s=3600) == {"superseded": 1, "orphaned": 1}
    assert not os.path.exists(f"{lake.root}/{first.files[0]['path']}")
    assert not os.path.exists(orphan_old) and os.path.exists(orphan_new)
    assert lake.read_table("episodes").num_rows == 3


def test_runs_are_recorded(lake):
    run_id = lake.start_run("ingest", {"sources": ["ego4d"]})
    assert lake.runs().to_pylist()[0]["status"] == "running"
    lake.finish_run(run_id, "failed", shards_total=3, shards_failed=1, rows_out=20)
    (run,) = lake.runs().to_pylist()
    assert (run["status"], run["shards_total"], run["shards_failed"], run["rows_out"]) == ("failed", 3, 1, 20)
    assert run["finished_at"] >= run["started_at"]


def test_unsafe_keys_are_rejected(lake):
    from egolake.errors import LakeError

    with pytest.raises(LakeError, match="part '../x'"):
        with lake.attempt(stage="curate", dataset="ego4d", shard=0, part="../x", run_id="r"):
            pass


def test_lake_reopens_same_state(tmp_path):
    lake = Lake(tmp_path / "l")
    _commit(lake, n=4)
    assert Lake(str(tmp_path / "l")).read_table("episodes").num_rows == 4
