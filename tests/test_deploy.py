"""The flows of the curate and export deployments, run in-process on the session's test server (the deployed stack
itself, server, worker and the chain, is tests/test_deploy_chain.py)."""
from pathlib import Path

from egolake.lake import Lake


def test_curate_flow_supersedes_and_export_flow_is_a_noop_when_unchanged(prefect_api, tmp_path):
    from export_helpers import small_lake
    from test_curate_stage import _inputs

    from egolake import catalog
    from flows.curate import curate
    from flows.export import export
    from flows.runners import task_runner

    lake = Lake(tmp_path / "curate-lake")
    trajectories, clips = _inputs()
    with lake.attempt(stage="extract", dataset="ego4d", shard=0, run_id="x") as att:
        att.write("trajectories", trajectories)
        att.write("clips", clips)
    threads = task_runner("threads:2")
    for bgts, td, kept in ((0.7, 1.0, 1), (1.0, 5.0, 3)):
        state = curate.with_options(task_runner=threads)(lake=lake.url, delta_bgts=bgts, delta_td=td,
                                                         return_state=True)
        assert state.is_completed(), state.message
        assert state.result()["episodes"] == 5 and state.result()["kept"] == kept
    with catalog.connect(lake) as con:
        assert con.execute("SELECT count(*), sum(kept::int) FROM episodes").fetchone() == (5, 3)
    assert [r["status"] for r in lake.runs().to_pylist()] == ["succeeded", "succeeded"]
    empty = curate.with_options(task_runner=threads)(lake=str(tmp_path / "empty"), return_state=True)
    assert empty.is_failed() and "run `egolake ingest` first" in empty.message

    small, _, _ = small_lake(tmp_path / "export")
    out = tmp_path / "export-out"
    first = export(lake=small.url, out=str(out), image_size=32)
    datasets = first["datasets"]
    assert all(d["written"] for d in datasets) and sum(d["episodes"] for d in datasets) == 3
    assert all((Path(d["root"]) / "meta" / "info.json").exists() for d in datasets)
    again = export(lake=small.url, out=str(out), image_size=32)
    assert again["datasets"] == [{**d, "written": False} for d in datasets]
