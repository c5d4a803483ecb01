"""deploy/ end to end with real components: `prefect server start` on loopback (SQLite in a temporary PREFECT_HOME)
through deploy/server.sh, the process work pool and every deployment of deploy/prefect.yaml through
deploy/deploy.sh, a process worker through deploy/worker.sh; then the ingest deployment is triggered on a copy of
the small corpus and its flow run must complete and fill the lake."""
import asyncio
import os
import shutil
import signal
import socket
import subprocess
import time
import urllib.request
from pathlib import Path

import pytest

from egolake.lake import Lake

REPO = Path(__file__).resolve().parents[1]
SLAM = {"camera_motion": "slam"}
TIMEZONE = "Europe/Berlin"


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _start(script: str, env: dict, log: Path) -> subprocess.Popen:
    out = open(log, "w")
    return subprocess.Popen(["bash", str(REPO / "deploy" / script)], cwd=REPO, env=env, stdout=out,
                            stderr=subprocess.STDOUT, start_new_session=True)


def _stop(proc: subprocess.Popen | None) -> None:
    if proc is None or proc.poll() is not None:
        return
    os.killpg(proc.pid, signal.SIGTERM)  # its own session: the script's prefect and every flow-run subprocess
    try:
        proc.wait(timeout=20)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait(timeout=10)


def _wait_healthy(url: str, server: subprocess.Popen, log: Path, timeout: float = 120) -> None:
    deadline = time.time() + timeout
    while time.time() < deadline:
        assert server.poll() is None, f"prefect server exited:\n{log.read_text()[-3000:]}"
        try:
            with urllib.request.urlopen(f"{url}/health", timeout=2) as r:
                if r.status == 200:
                    return
        except OSError:
            pass
        time.sleep(0.5)
    raise AssertionError(f"no /api/health after {timeout} s:\n{log.read_text()[-3000:]}")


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
        deadline = time.time() + timeout
        while True:
            run = await client.read_flow_run(run.id)
            if run.state.is_final() or time.time() > deadline:
                break
            await asyncio.sleep(1)
        tail = "\n".join(f"--- {p.name}\n{p.read_text()[-4000:]}" for p in logs)
        assert run.state.is_final(), f"flow run still {run.state.name} after {timeout} s\n{tail}"
        return pool, deployment, names, run, tail


def test_server_worker_deployments_nightly_ingest(small_corpus, tmp_path):
    if shutil.which("bash") is None:
        pytest.skip("bash is needed for the deploy/ scripts")
    sources = {}
    for name in ("hdepic", "nymeria"):
        shutil.copytree(small_corpus / name, tmp_path / "corpus" / name)
        sources[name] = str(tmp_path / "corpus" / name)
    port = _free_port()
    api = f"http://127.0.0.1:{port}/api"
    env = {k: v for k, v in os.environ.items() if not k.startswith("PREFECT_")}  # not the session's test server
    env.update(PREFECT_HOME=str(tmp_path / "prefect-home"), PREFECT_API_URL=api, EGOLAKE_PREFECT_PORT=str(port),
               EGOLAKE_PREFECT_UI="false", EGOLAKE_LAKE=str(tmp_path / "lake"),
               EGOLAKE_CORPUS=str(tmp_path / "corpus"), EGOLAKE_EXPORT=str(tmp_path / "export"),
               EGOLAKE_TIMEZONE=TIMEZONE, EGOLAKE_EXTRACT_LIMIT="2",
               PREFECT_WORKER_QUERY_SECONDS="1", PREFECT_WORKER_PREFETCH_SECONDS="5",
               PREFECT_SERVER_ANALYTICS_ENABLED="false", DO_NOT_TRACK="1")
    server_log, worker_log = tmp_path / "server.log", tmp_path / "worker.log"
    server = worker = None
    try:
        server = _start("server.sh", env, server_log)
        _wait_healthy(api, server, server_log)

        deployed = subprocess.run(["bash", str(REPO / "deploy" / "deploy.sh")], cwd=REPO, env=env,
                                  capture_output=True, text=True, timeout=300)
        assert deployed.returncode == 0, deployed.stdout[-3000:] + deployed.stderr[-3000:]

        worker = _start("worker.sh", env, worker_log)
        # the deployment's defaults carry lake and sources from the templates; these override sources and speed
        parameters = {"sources": sources, "num_shards": 2, "extract": SLAM}
        pool, deployment, names, run, logs = asyncio.run(
            _trigger_and_wait(api, parameters, timeout=240, logs=[worker_log]))
    finally:
        _stop(worker)
        _stop(server)

    assert pool.type == "process"
    assert names == ["curate/curate", "export/export", "ingest/nightly", "rerun-failed/rerun-failed"]
    assert run.state.is_completed(), f"{run.state.name}: {run.state.message}\n{logs}"

    [schedule] = deployment.schedules
    assert schedule.active
    assert schedule.schedule.cron == "0 2 * * *" and schedule.schedule.timezone == TIMEZONE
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
