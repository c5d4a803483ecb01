"""Manifests record each committed file's size and SHA-256 (and ETag on an object store); the catalog refresh and
every read verify them, so a file overwritten or truncated after its commit is reported by name, never served."""
import hashlib
import os
import time
from pathlib import Path

import pyarrow.parquet as pq
import pytest

import sample_rows

from egolake import catalog
from egolake.cli import main
from egolake.errors import LakeError
from egolake.lake import Lake


def _lake(tmp_path) -> tuple[Lake, Path, Path]:
    lake = Lake(tmp_path / "lake")
    with lake.attempt(stage="extract", dataset="ego4d", shard=0, part="p1", run_id="r1", videos={"v": "f"}) as att:
        victim = att.write("clips", sample_rows.clips(5, dataset="ego4d", seed=0, shard=0))
    with lake.attempt(stage="extract", dataset="ego4d", shard=1, part="p2", run_id="r1", videos={"w": "f"}) as att:
        sibling = att.write("clips", sample_rows.clips(4, dataset="ego4d", seed=1, shard=1))
    return lake, Path(lake.root) / victim, Path(lake.root) / sibling


def _later(path: Path) -> None:
    """What a rewrite does to the file's mtime, also on a file system with a coarse clock."""
    stamp = time.time() + 5
    os.utime(path, (stamp, stamp))


def test_manifest_lists_size_and_sha256_of_each_file(tmp_path):
    lake, victim, _ = _lake(tmp_path)
    entry = next(f for m in lake.manifests() for f in m["files"] if victim.as_posix().endswith(f["path"]))
    data = victim.read_bytes()
    assert (entry["size"], entry["sha256"]) == (len(data), hashlib.sha256(data).hexdigest())
    assert "etag" not in entry, "a local file has no ETag"
    assert lake.damaged() == []


def test_a_truncated_file_is_reported_by_name_and_not_served(tmp_path, capsys):
    lake, victim, sibling = _lake(tmp_path)
    size = victim.stat().st_size
    victim.write_bytes(victim.read_bytes()[: size // 2])
    assert main(["sql", "--lake", lake.root, "SELECT count(*) FROM clips"]) == 2
    err = capsys.readouterr().err
    assert f"committed file {victim} is {size // 2} bytes, its commit wrote {size} (extract ego4d shard 0 part p1" in err
    assert "is not served" in err and "egolake rerun-failed" in err
    with pytest.raises(LakeError, match=f"committed file {victim} is {size // 2} bytes"):
        lake.read_table("clips")
    assert lake.read_table("clips", shard=1).num_rows == 4, "the sibling shard reads as before"
    assert [uri for _, uri, _ in lake.damaged()] == [str(victim)]
    assert sibling.exists()


def test_a_file_rewritten_with_the_same_size_is_found_by_its_checksum(tmp_path, capsys):
    lake, victim, _ = _lake(tmp_path)
    data = bytearray(victim.read_bytes())
    data[len(data) // 2] ^= 0xFF  # one byte flipped in the middle: same size, other content
    victim.write_bytes(bytes(data))
    _later(victim)
    assert main(["sql", "--lake", lake.root, "SELECT count(*) FROM clips"]) == 2
    assert f"committed file {victim} was rewritten after its commit (SHA-256" in capsys.readouterr().err


def test_a_valid_parquet_written_over_a_committed_one_is_refused(tmp_path, capsys):
    lake, victim, _ = _lake(tmp_path)
    # what `COPY (SELECT * FROM clips) TO '<committed file>'` did before egolake sql refused writes
    pq.write_table(pq.read_table(victim).slice(0, 2), victim)
    with pytest.raises(LakeError, match=f"committed file {victim} is \\d+ bytes, its commit wrote"):
        catalog.refresh(lake)
    assert main(["shards", "--lake", lake.root]) == 2


def test_a_touched_but_unchanged_file_still_serves(tmp_path):
    lake, victim, _ = _lake(tmp_path)
    _later(victim)
    assert lake.damaged() == []
    assert lake.read_table("clips").num_rows == 9


def test_rerun_failed_lists_a_damaged_unit(tmp_path):
    from tasks.ingest.stage import rerun_items

    lake, victim, _ = _lake(tmp_path)
    assert rerun_items(lake) == []
    victim.write_bytes(b"")
    (item,) = rerun_items(lake)
    assert (item.stage, item.dataset, item.shard, item.part, item.videos, item.attempt) == (
        "extract", "ego4d", 0, "p1", {"v": "f"}, 1)


def test_a_deleted_file_is_reported_missing(tmp_path):
    lake, victim, _ = _lake(tmp_path)
    victim.unlink()
    with pytest.raises(LakeError, match=f"committed file {victim} is missing"):
        lake.check_intact()
