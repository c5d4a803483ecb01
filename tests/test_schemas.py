"""Every write validates against schemas/: violations name the table and the column and commit nothing."""
import pyarrow as pa
import pytest

import sample_rows
from egolake.errors import SchemaError
from schemas import SCHEMA_VERSION, TABLES, from_rows, validate


def _episodes():
    return sample_rows.episodes(4, dataset="ego4d", seed=0)


def _row(table: str, **values) -> dict:
    """A row of `table` with every column a key: the given values, None elsewhere."""
    return {**dict.fromkeys(TABLES[table].names), **values}


def test_contract_column_names():
    assert TABLES["clips"].names[:16] == [
        "clip_id", "dataset", "video_id", "video_uri", "annotation_uid", "narration", "verb", "object",
        "instruction", "t_narration", "t_start", "t_end", "fps", "width", "height", "intrinsics",
    ]
    assert {"clip_id", "dataset", "status", "error", "timestamps", "positions", "quaternions", "object_track_2d",
            "background_track_2d", "diagnostics", "extractor_version", "backends"} <= set(TABLES["trajectories"].names)
    assert {"episode_id", "clip_id", "dataset", "verb", "object", "instruction", "num_frames", "travel_distance",
            "bgts", "kept", "reject_reason", "positions_smoothed", "rot6d", "state", "action"} <= set(
        TABLES["episodes"].names)
    assert TABLES["episodes"].field("state").type == pa.list_(pa.list_(pa.float64(), 9))
    assert TABLES["trajectories"].field("quaternions").type == pa.list_(pa.list_(pa.float64(), 4))


def test_missing_column_is_named():
    with pytest.raises(SchemaError, match="table 'episodes': missing column 'bgts'"):
        validate("episodes", _episodes().drop_columns(["bgts"]))


def test_wrong_type_is_named():
    table = _episodes()
    bad = table.set_column(table.schema.get_field_index("num_frames"), "num_frames",
                           pa.array([1.5] * table.num_rows))
    with pytest.raises(SchemaError, match="table 'episodes': column 'num_frames' has type double, expected int32"):
        validate("episodes", bad)


def test_undeclared_column_and_null_in_required_column():
    with pytest.raises(SchemaError, match=r"undeclared column\(s\) \['surprise'\]"):
        validate("episodes", _episodes().append_column("surprise", pa.array([1, 2, 3, 4])))
    with pytest.raises(SchemaError, match="column 'clip_id' is not nullable but has 1 nulls"):
        from_rows("clips", [_row("clips", dataset="ego4d", video_id="v", video_uri="u", shard=0)])


def test_validate_reorders_columns():
    table = _episodes()
    shuffled = table.select(list(reversed(table.column_names)))
    assert validate("episodes", shuffled).column_names == TABLES["episodes"].names


def test_rejected_write_commits_nothing_and_is_in_the_ledger(lake):
    with pytest.raises(SchemaError):
        with lake.attempt(stage="curate", dataset="ego4d", shard=0, run_id="r") as att:
            att.write("episodes", _episodes().drop_columns(["kept"]))
    assert lake.read_table("episodes").num_rows == 0
    (record,) = lake.manifests()
    assert record["status"] == "failed" and record["error_type"] == "SchemaError"
    assert "missing column 'kept'" in record["error_message"]


def test_files_carry_the_schema_version(lake):
    import pyarrow.parquet as pq

    with lake.attempt(stage="curate", dataset="ego4d", shard=0, run_id="r") as att:
        rel = att.write("episodes", _episodes())
    meta = pq.read_schema(f"{lake.root}/{rel}").metadata
    assert meta[b"egolake.schema_version"] == str(SCHEMA_VERSION).encode()


def test_from_rows_names_a_misspelt_key_as_undeclared_and_its_column_as_missing():
    first = _row("eval_results", run_id="r", policy="p", task="t", rollout=0, score=1.0)
    misspelt = {**{k: v for k, v in first.items() if k != "score"}, "rollout": 1, "scroe": 1.0}
    with pytest.raises(SchemaError, match=r"table 'eval_results', row 1: undeclared key\(s\) \['scroe'\] and "
                                          r"missing key\(s\) \['score'\]; the columns are run_id, policy"):
        from_rows("eval_results", [first, misspelt])


def test_from_rows_names_missing_keys_even_of_nullable_columns():
    row = _row("eval_results", run_id="r", policy="p", task="t", rollout=0, score=1.0)
    del row["checkpoint"], row["mixture"]
    with pytest.raises(SchemaError, match=r"row 0: missing key\(s\) \['checkpoint', 'mixture'\]"):
        from_rows("eval_results", [row])
    table = from_rows("eval_results", [{**row, "checkpoint": None, "mixture": "ego"}])
    assert table.column("checkpoint").to_pylist() == [None] and table.column("mixture").to_pylist() == ["ego"]
