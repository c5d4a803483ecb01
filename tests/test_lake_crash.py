"""A writer killed with SIGKILL mid-shard leaves nothing visible; the rerun commits exactly once."""
import signal
import subprocess
import sys
import textwrap
from pathlib import Path

from egolake import catalog
from egolake.lake import Lake

WRITER = textwrap.dedent(
    """
    import sys, time
    sys.path.insert(0, TESTS)  # tests/: sample_rows
    import sample_rows
    from egolake.lake import Lake
    lake = Lake(sys.argv[1])
    with lake.attempt(stage="curate", dataset="ego4d", shard=3, run_id="doomed", rows_in=50) as att:
        att.write("episodes", sample_rows.episodes(50, dataset="ego4d", seed=1))
        att.write("episodes", sample_rows.episodes(50, dataset="ego4d", seed=2, start=50))
        print("written", flush=True)
        time.sleep(60)
    """
).replace("TESTS", repr(str(Path(__file__).parent)))


def test_sigkill_mid_shard_leaves_nothing_visible_and_rerun_commits_once(tmp_path):
    root = tmp_path / "lake"
    proc = subprocess.Popen([sys.executable, "-c", WRITER, str(root)], stdout=subprocess.PIPE, text=True)
    assert proc.stdout.readline().strip() == "written"
    proc.send_signal(signal.SIGKILL)
    assert proc.wait(timeout=30) == -signal.SIGKILL

    lake = Lake(root)
    data_files = [p for p in lake.fs.find(str(root)) if p.endswith(".parquet") and "/gold/" in p]
    assert len(data_files) == 2, "the killed attempt did write data files"
    assert lake.read_table("episodes").num_rows == 0
    assert lake.manifests() == []
    with catalog.connect(lake) as con:
        assert con.execute("SELECT count(*) FROM episodes").fetchone()[0] == 0

    import sample_rows

    with lake.attempt(stage="curate", dataset="ego4d", shard=3, run_id="rerun", rows_in=50) as att:
        att.write("episodes", sample_rows.episodes(50, dataset="ego4d", seed=1))
    with catalog.connect(lake) as con:
        assert con.execute("SELECT count(*), count(DISTINCT episode_id) FROM episodes").fetchone() == (50, 50)
        assert con.execute("SELECT count(*) FROM shards WHERE status = 'succeeded'").fetchone()[0] == 1
    from egolake.cli import main

    assert main(["gc", "--lake", str(root), "--grace-hours", "0"]) == 0
    assert len([p for p in lake.fs.find(str(root)) if p.endswith(".parquet") and "/gold/" in p]) == 1
    assert lake.read_table("episodes").num_rows == 50
