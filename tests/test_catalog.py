"""The DuckDB catalog file and the `egolake sql` / `egolake stats` commands."""
import csv
import io
import json
import subprocess
import sys

import duckdb
import pyarrow.parquet as pq
import pytest

import sample_rows

from egolake import catalog
from egolake.cli import main
from schemas import TABLES

VIEWS = {"clips", "trajectories", "episodes", "eval_results", "shards", "runs"}


def _fill(lake):
    run_id = lake.start_run("test")
    for shard in range(3):
        with lake.attempt(stage="curate", dataset="ego4d", shard=shard, run_id=run_id) as att:
            att.write("episodes", sample_rows.episodes(10, dataset="ego4d", seed=shard, start=shard * 10))
            att.write("clips", sample_rows.clips(10, dataset="ego4d", seed=shard, shard=shard))
    lake.finish_run(run_id, "succeeded", 3, 0, 60)


def test_new_lake_has_typed_empty_views(lake):
    path = catalog.refresh(lake)
    con = duckdb.connect(str(path), read_only=True)
    names = {r[0] for r in con.execute("SELECT view_name FROM duckdb_views() WHERE NOT internal").fetchall()}
    assert VIEWS <= names
    for table in ("clips", "trajectories", "episodes"):
        assert con.execute(f"SELECT count(*) FROM {table}").fetchone()[0] == 0
        columns = [r[0] for r in con.execute(f"DESCRIBE {table}").fetchall()]
        assert set(TABLES[table].names) <= set(columns), table
    types = dict(con.execute("SELECT column_name, column_type FROM (DESCRIBE episodes)").fetchall())
    assert types["state"] == "DOUBLE[][]" and types["kept"] == "BOOLEAN" and types["num_frames"] == "INTEGER"
    assert con.execute("SELECT count(*) FROM shards").fetchone()[0] == 0
    con.close()


def test_views_see_committed_rows_and_the_duckdb_cli_style_client_can_open(lake):
    _fill(lake)
    path = catalog.refresh(lake)
    # a separate process, plain duckdb client, no egolake import
    code = f"import duckdb; c = duckdb.connect({str(path)!r}, read_only=True); " \
           "print(c.execute('SELECT count(*), count(DISTINCT shard) FROM episodes').fetchone())"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "(30, 3)"
    with catalog.connect(lake, refresh_first=False) as con:
        rows = con.execute("SELECT stage, dataset, shard, attempt, status, rows_out, latest FROM shards "
                           "ORDER BY shard").fetchall()
        assert rows == [("curate", "ego4d", s, 1, "succeeded", 20, True) for s in range(3)]
        assert con.execute("SELECT status, shards_total, attempts FROM runs").fetchone() == ("succeeded", 3, 3)


def test_catalog_refresh_hides_superseded_attempt(lake):
    _fill(lake)
    with lake.attempt(stage="curate", dataset="ego4d", shard=1, run_id="again") as att:
        att.write("episodes", sample_rows.episodes(4, dataset="ego4d", seed=7, start=10))
    with catalog.connect(lake) as con:
        assert con.execute("SELECT count(*) FROM episodes").fetchone()[0] == 24
        assert con.execute("SELECT count(*) FROM clips").fetchone()[0] == 20
        assert con.execute("SELECT count(*) FROM shards WHERE latest").fetchone()[0] == 3


def test_sql_command_formats_and_out_files(lake, tmp_path, capsys):
    _fill(lake)
    query = "SELECT shard, count(*) AS n FROM episodes GROUP BY shard ORDER BY shard"
    assert main(["sql", "--lake", lake.root, "--format", "csv", query]) == 0
    rows = list(csv.DictReader(io.StringIO(capsys.readouterr().out)))
    assert rows == [{"shard": str(s), "n": "10"} for s in range(3)]
    assert main(["sql", "--lake", lake.root, "--format", "json", query]) == 0
    assert json.loads(capsys.readouterr().out) == [{"shard": s, "n": 10} for s in range(3)]
    assert main(["sql", "--lake", lake.root, query]) == 0
    assert "shard" in capsys.readouterr().out
    for ext in ("csv", "json", "parquet"):
        out = tmp_path / f"result.{ext}"
        assert main(["sql", "--lake", lake.root, "--format", "csv", "--out", str(out), query]) == 0
        assert out.exists()
    assert pq.read_table(tmp_path / "result.parquet").column("n").to_pylist() == [10, 10, 10]
    assert "saved 3 rows to" in capsys.readouterr().out
    # nested columns are written as JSON text in CSV
    assert main(["sql", "--lake", lake.root, "--format", "csv", "SELECT state FROM episodes LIMIT 1"]) == 0
    value = list(csv.DictReader(io.StringIO(capsys.readouterr().out)))[0]["state"]
    assert len(json.loads(value)) == 3 and len(json.loads(value)[0]) == 9


def test_sql_errors_exit_nonzero_with_message(lake, capsys):
    assert main(["sql", "--lake", lake.root, "SELECT nope FROM episodes"]) == 2
    assert 'nope' in capsys.readouterr().err
    assert main(["sql", "--lake", lake.root, "--out", "x.xlsx", "SELECT 1"]) == 2
    assert "unknown extension" in capsys.readouterr().err


def test_stats_command_runs_every_query(lake, capsys):
    _fill(lake)
    assert main(["stats", "--lake", lake.root, "--format", "json"]) == 0
    out = capsys.readouterr().out
    assert out.count("[") >= len(catalog.stats_queries())
    with catalog.connect(lake) as con:
        for title, sql in catalog.stats_queries():
            catalog.query(con, sql)  # every statistics query is valid SQL over the views
        per_dataset = catalog.query(con, catalog.stats_queries()[0][1]).to_pylist()
    assert per_dataset[0]["dataset"] == "ego4d" and per_dataset[0]["clips"] == 30
    assert per_dataset[0]["episodes"] == 30


@pytest.mark.parametrize("command", [["demo"], ["stats"]])
def test_console_script_help(command):
    out = subprocess.run([sys.executable, "-m", "egolake.cli", *command, "--help"], capture_output=True, text=True)
    assert out.returncode == 0 and "--lake" in out.stdout


@pytest.mark.parametrize("command", [["sql", "SELECT 1"], ["stats"], ["runs"], ["shards"], ["gc"],
                                     ["export", "--out", "exported"], ["rerun-failed"]])
def test_read_only_commands_never_create_a_lake(tmp_path, monkeypatch, capsys, command):
    from egolake.cli import main

    monkeypatch.chdir(tmp_path)
    typo = tmp_path / "laek"
    assert main([command[0], "--lake", str(typo), *command[1:]]) == 2
    assert f"no lake at {typo}" in capsys.readouterr().err
    assert not typo.exists() and not (tmp_path / "exported").exists()


def test_a_lake_url_that_is_a_file_or_an_unreachable_store_is_named(tmp_path, capsys, monkeypatch):
    from egolake.cli import main

    not_a_folder = tmp_path / "lake.txt"
    not_a_folder.write_text("x")
    assert main(["sql", "--lake", str(not_a_folder), "SELECT 1"]) == 2
    assert f"--lake {not_a_folder} is a file, not a lake folder" in capsys.readouterr().err
    monkeypatch.setenv("EGOLAKE_STORAGE_OPTIONS", '{"endpoint_url": "http://127.0.0.1:9", "key": "k", "secret": "s"}')
    assert main(["runs", "--lake", "s3://nowhere/lake"]) == 2
    err = capsys.readouterr().err
    assert "cannot open the lake at s3://nowhere/lake" in err and "credentials" in err and "Traceback" not in err
