"""deploy/ end to end with real components: `prefect server start` on loopback (SQLite in a temporary PREFECT_HOME)
through deploy/server.sh, the process work pool and every deployment of deploy/prefect.yaml through
deploy/deploy.sh, a process worker through deploy/worker.sh; then the ingest deployment is triggered on a copy of
the small corpus and its flow run must complete and fill the lake."""
import asyncio
import shutil
from pathlib import Path

import pytest

from deploy_helpers import REPO, copy_sources, log_tail, prefect_stack, stack_env, wait_final
from egolake.lake import Lake

SLAM = {"camera_motion": "slam"}


def _candidates(sources) -> int:
    from tasks.adapters import list_candidates

    return sum(len(list_candidates(name, root).clips) for name, root in sources.items())


async def _trigger_and_wait(api: str, parameters: dict, timeout: float, logs: list[Path]):
    from prefect.client.orchestration import PrefectClient
    from prefect.deployments import run_deployment

    async with PrefectClient(api=api) as client:
        pool = await client.read_work_pool("egolake")
        deployment = await client.read_deployment_by_name("ingest/nightly")
        names = sorted([(await client.read_flow(d.flow_id)).name + "/" + d.name
                        for d in await client.read_deployments()])
        run = await run_deployment(deployment.id, parameters=parameters, timeout=0, client=client)
        run = await wait_final(client, run.id, timeout, logs)
        return pool, deployment, names, run, log_tail(logs)


def test_server_worker_deployments_nightly_ingest(small_corpus, tmp_path):
    if shutil.which("bash") is None:
        pytest.skip("bash is needed for the deploy/ scripts")
    sources = copy_sources(small_corpus, tmp_path)
    env = stack_env(tmp_path, EGOLAKE_EXTRACT_LIMIT="2")
    with prefect_stack(tmp_path, env) as (api, logs):
        # the deployment's defaults carry lake and sources from the templates; these override sources and speed
        parameters = {"sources": sources, "num_shards": 2, "extract": SLAM}
        pool, deployment, names, run, logs = asyncio.run(_trigger_and_wait(api, parameters, timeout=240, logs=logs))

    assert pool.type == "process"
    assert names == ["compare/compare", "curate/curate", "evaluate/ego", "export/export", "ingest/nightly",
                     "merge/ego", "posttrain/ego", "pretrain/ego", "rerun-failed/rerun-failed"]
    assert run.state.is_completed(), f"{run.state.name}: {run.state.message}\n{logs}"

    [schedule] = deployment.schedules
    assert schedule.active
    assert schedule.schedule.cron == "0 2 * * *" and schedule.schedule.timezone == env["EGOLAKE_TIMEZONE"]
    assert deployment.parameters["lake"] == str(tmp_path / "lake")
    assert deployment.parameters["sources"]["hdepic"] == str(tmp_path / "corpus" / "hdepic")
    assert deployment.pull_steps == [
        {"prefect.deployments.steps.set_working_directory": {"directory": str(REPO)}}]
    assert deployment.global_concurrency_limit.limit == 1

    lake = Lake(tmp_path / "lake")
    clips = lake.read_table("clips").column("clip_id").to_pylist()
    trajectories = lake.read_table("trajectories").column("clip_id").to_pylist()
    assert len(clips) == len(set(clips)) == len(trajectories) == len(set(trajectories)) == _candidates(sources)
    latest = lake.latest_attempts("extract").values()
    assert latest and all(m["status"] == "succeeded" for m in latest)
    assert {m["status"] for m in lake.manifests()} == {"succeeded"}
    [record] = lake.runs().to_pylist()
    assert record["flow"] == "ingest" and record["status"] == "succeeded"
    assert record["flow_run_id"] == str(run.id), "the ledger's run is the deployment's flow run"


def test_curate_flow_supersedes_and_export_flow_is_a_noop_when_unchanged(prefect_api, tmp_path):
    """The curate and export deployments' flows, run in-process on the session's test server."""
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
