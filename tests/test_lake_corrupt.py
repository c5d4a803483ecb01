"""A corrupt Parquet file in the lake gives an error that names the file, through the lake and the catalog."""
import pytest

import sample_rows

from egolake import catalog
from egolake.errors import LakeError


def test_corrupt_committed_file_is_named(lake):
    with lake.attempt(stage="curate", dataset="hdepic", shard=2, run_id="r") as att:
        rel = att.write("episodes", sample_rows.episodes(20, dataset="hdepic", seed=0))
    path = f"{lake.root}/{rel}"
    with open(path, "r+b") as fh:
        fh.seek(0)
        fh.write(b"\x00" * 64)
        fh.truncate(200)
    with pytest.raises(LakeError, match=rel.replace(".", r"\.")):
        lake.read_table("episodes")
    # the catalog checks every committed file against its manifest entry before it builds its views
    with pytest.raises(LakeError, match=f"committed file .*{rel.replace('.', chr(92) + '.')} is 200 bytes, its commit"):
        catalog.connect(lake)


def test_corrupt_manifest_is_named(lake):
    with lake.attempt(stage="curate", dataset="hdepic", shard=2, run_id="r"):
        pass
    (record,) = lake.manifests()
    with open(record["manifest"], "w") as fh:
        fh.write("{not json")
    with pytest.raises(LakeError, match="corrupt ledger manifest .*hdepic/shard=2/0.a000001"):
        lake.manifests()
