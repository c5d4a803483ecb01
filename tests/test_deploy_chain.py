"""deploy/ end to end on the real stack (tests/deploy_helpers.py: `prefect server start` on loopback through
deploy/server.sh, the process work pool and every deployment of deploy/prefect.yaml through deploy/deploy.sh, a
process worker through deploy/worker.sh). One ingest/nightly run of a copy of the small corpus must complete and fill
the lake, and the automations alone then run the downstream chain export -> merge/ego -> pretrain/ego ->
posttrain/ego -> evaluate/ego, each a Completed flow run with its rows in the lake; a second ingest of the unchanged
corpus runs export, whose check emits egolake.mixture.current, and nothing else. The chain's settings are the compare
deployment's, set here to the tiny preset with a few steps and one rollout (an operator edits them the same way, in
the UI or the API). Last, on the lake the chain left, the check of deploy/chain.py names the first step whose result
is missing when the settings or the export differ. (One stack for both: starting one and deploying costs about a
minute.)"""
import asyncio
import importlib.util
import json
import shutil
import sys
import time
from dataclasses import replace
from pathlib import Path

import pytest
from pydantic import TypeAdapter

from deploy_helpers import REPO, copy_sources, log_tail, prefect_stack, stack_env, wait_final
from egolake.lake import Lake
from tasks.adapters import list_candidates
from tasks.compare.stage import Settings, pretrain_inputs, run_folder
from tasks.merge.stage import resolve_mixture

SLAM = {"camera_motion": "slam"}
TINY = {"preset": "tiny", "pretrain_steps": 3, "posttrain_steps": 3, "demos_per_task": 1, "rollouts": 1, "seed": 0,
        "tasks": ["carrot-pot"], "batch": 4, "lr": 5e-5, "workers": 0, "bridge_per_task": 1}
CHAIN = ["export/export", "merge/ego", "pretrain/ego", "posttrain/ego", "evaluate/ego"]


def _tiny_settings(api: str) -> None:
    from prefect.client.orchestration import SyncPrefectClient
    from prefect.client.schemas.actions import DeploymentUpdate

    with SyncPrefectClient(api=api) as client:
        compare = client.read_deployment_by_name("compare/compare")
        client.update_deployment(compare.id, DeploymentUpdate(parameters={**compare.parameters, "settings": TINY}))


async def _runs(client) -> dict[str, list]:
    """Flow runs by deployment ('flow/deployment'), oldest first; not the nightly schedule's future runs."""
    names = {d.id: f"{(await client.read_flow(d.flow_id)).name}/{d.name}" for d in await client.read_deployments()}
    runs: dict[str, list] = {}
    for run in sorted(await client.read_flow_runs(), key=lambda r: r.created):
        if run.auto_scheduled:
            continue
        runs.setdefault(names.get(run.deployment_id, "-"), []).append(run)
    return runs


async def _events(client, name: str) -> list:
    from prefect.events.filters import EventFilter, EventNameFilter

    # the server serves at most 50 events a page: the test makes a handful
    return (await client.read_events(EventFilter(event=EventNameFilter(name=[name])), limit=50)).events


async def _wait(client, what, timeout: float, logs, done):
    """Poll `done(runs)` until it holds (failing fast when a chain run ended other than Completed)."""
    deadline = time.time() + timeout
    while True:
        runs = await _runs(client)
        failed = [r for name in CHAIN for r in runs.get(name, []) if r.state.is_final() and not r.state.is_completed()]
        assert not failed, f"{[(r.name, r.state.name, r.state.message) for r in failed]}\n{log_tail(logs)}"
        if await done(runs):
            return runs
        assert time.time() < deadline, f"no {what} after {timeout} s: " \
            f"{ {k: [r.state.name for r in v] for k, v in runs.items()} }\n{log_tail(logs)}"
        await asyncio.sleep(2)


async def _deployed(client) -> tuple:
    """The work pool, the ingest/nightly deployment and every deployment's 'flow/deployment' name."""
    names = sorted([(await client.read_flow(d.flow_id)).name + "/" + d.name for d in await client.read_deployments()])
    return await client.read_work_pool("egolake"), await client.read_deployment_by_name("ingest/nightly"), names


async def _chain(api: str, sources: dict, logs) -> tuple[tuple, dict, dict, list]:
    from prefect.client.orchestration import PrefectClient
    from prefect.deployments import run_deployment

    # the deployment's defaults carry lake and sources from the templates; these override sources and speed
    parameters = {"sources": sources, "num_shards": 2, "extract": SLAM}
    async with PrefectClient(api=api) as client:
        deployed = await _deployed(client)
        nightly = deployed[1]
        first = await run_deployment(nightly.id, parameters=parameters, timeout=0, client=client)
        first = await wait_final(client, first.id, 300, logs)
        assert first.state.is_completed(), f"{first.state.name}: {first.state.message}\n{log_tail(logs)}"

        async def evaluated(runs):  # evaluate/ego's hook then finds every result and says so
            final = [r for r in runs.get("evaluate/ego", []) if r.state.is_final()]
            return final and await _events(client, "egolake.mixture.current")
        after_first = await _wait(client, "evaluate/ego run", 480, logs, evaluated)

        second = await run_deployment(nightly.id, parameters=parameters, timeout=0, client=client)
        assert (await wait_final(client, second.id, 300, logs)).state.is_completed(), log_tail(logs)

        async def checked(runs):  # the second export's check: current, so no event names a step
            exports = [r for r in runs.get("export/export", []) if r.state.is_final()]
            return len(exports) == 2 and len(await _events(client, "egolake.mixture.current")) == 2
        after_second = await _wait(client, "second export's check", 240, logs, checked)
        stale = await _events(client, "egolake.mixture.stale")
        return deployed, after_first, after_second, stale


def test_deployed_nightly_ingest_fills_the_lake_and_triggers_the_chain_once(small_corpus, tmp_path):
    if shutil.which("bash") is None:
        pytest.skip("bash is needed for the deploy/ scripts")
    sources = copy_sources(small_corpus, tmp_path)
    env = stack_env(tmp_path, EGOLAKE_EXTRACT_LIMIT="2")
    started = time.time()
    with prefect_stack(tmp_path, env, before_worker=_tiny_settings) as (api, logs):
        (pool, nightly, names), first, second, stale = asyncio.run(_chain(api, sources, logs))
    elapsed = time.time() - started

    # what deploy.sh made of deploy/prefect.yaml
    assert pool.type == "process"
    assert names == ["compare/compare", "curate/curate", "evaluate/ego", "export/export", "ingest/nightly",
                     "merge/ego", "posttrain/ego", "pretrain/ego", "rerun-failed/rerun-failed"]
    [schedule] = nightly.schedules
    assert schedule.active
    assert schedule.schedule.cron == "0 2 * * *" and schedule.schedule.timezone == env["EGOLAKE_TIMEZONE"]
    assert nightly.parameters["lake"] == str(tmp_path / "lake")
    assert nightly.parameters["sources"]["hdepic"] == str(tmp_path / "corpus" / "hdepic")
    assert nightly.pull_steps == [{"prefect.deployments.steps.set_working_directory": {"directory": str(REPO)}}]
    assert nightly.global_concurrency_limit.limit == 1

    # the first ingest: one Completed run of each chain deployment, in the chain's order
    for name in ["ingest/nightly", *CHAIN]:
        assert [r.state.name for r in first[name]] == ["Completed"], name
    order = [first[name][0] for name in ["ingest/nightly", *CHAIN]]
    assert all(a.end_time <= b.start_time for a, b in zip(order, order[1:])), \
        [(r.name, r.start_time, r.end_time) for r in order]
    for name, run in zip(["ingest/nightly", *CHAIN], order):
        print(f"{name:>16} {run.name:>24} {run.state.name} {(run.end_time - run.start_time).total_seconds():6.1f} s")
    print(f"chain test: {elapsed:.0f} s")
    # each step was named by the event of the step before it (export's check found no mixture)
    assert sorted((e.resource["egolake.next"], e.payload["after"]) for e in stale) == [
        ("evaluate", "posttrain"), ("merge", "export"), ("posttrain", "pretrain"), ("pretrain", "merge")]

    # the second ingest (unchanged corpus): export again, and nothing expensive
    assert [r.state.name for r in second["ingest/nightly"]] == ["Completed"] * 2
    assert [r.state.name for r in second["export/export"]] == ["Completed"] * 2
    for name in CHAIN[1:]:
        assert len(second[name]) == 1, f"{name} ran again on an unchanged corpus"

    # the ingests filled the lake once: every candidate clip extracted, no row twice, every attempt succeeded
    lake = Lake(tmp_path / "lake")
    clips = lake.read_table("clips").column("clip_id").to_pylist()
    trajectories = lake.read_table("trajectories").column("clip_id").to_pylist()
    candidates = sum(len(list_candidates(name, root).clips) for name, root in sources.items())
    assert len(clips) == len(set(clips)) == len(trajectories) == len(set(trajectories)) == candidates
    assert {m["status"] for m in lake.manifests()} == {"succeeded"}
    runs = lake.runs().to_pylist()
    assert sorted(r["flow"] for r in runs) == sorted(["ingest", "ingest", "merge", "pretrain", "posttrain",
                                                       "evaluate"])
    assert {r["status"] for r in runs} == {"succeeded"}
    by_flow = {r["flow"]: r for r in runs}
    for name in CHAIN[1:]:  # the ledger's run is the deployment's flow run
        assert by_flow[name.split("/")[0]]["flow_run_id"] == str(first[name][0].id)
    assert sorted(r["flow_run_id"] for r in runs if r["flow"] == "ingest") == \
        sorted(str(r.id) for r in second["ingest/nightly"])

    exported = [json.loads((p / "meta" / "egolake_export.json").read_text())
                for p in (tmp_path / "export").iterdir() if not p.name.startswith(".")]
    assert exported and all(e["episodes"] > 0 for e in exported)
    train_runs = {r["flow"]: r for r in lake.read_table("train_runs").to_pylist()}
    assert sorted(train_runs) == ["posttrain", "pretrain"]
    assert json.loads(train_runs["pretrain"]["data_manifest"])["mixture"] == "ego"
    checkpoints = {c["checkpoint_id"]: c for c in lake.read_table("checkpoints").to_pylist()}
    rows = lake.read_table("eval_results").to_pylist()
    assert [(r["mixture"], r["task"]) for r in rows] == [("ego", "carrot-pot")]
    post = checkpoints[rows[0]["checkpoint"]]  # lineage: eval row -> posttrain -> pretrain on the ego mixture
    assert post["flow"] == "posttrain" and post["step"] == TINY["posttrain_steps"]
    pre = checkpoints[post["init_checkpoint"]]
    assert pre["flow"] == "pretrain" and pre["step"] == TINY["pretrain_steps"]
    # the pretrain ran in compare's run folder of the recorded mixture and these settings: compare would reuse it
    inputs = pretrain_inputs(resolve_mixture(lake, "ego"), TypeAdapter(Settings).validate_python(TINY))
    assert Path(pre["path"]).parent == run_folder(tmp_path / "compare", "ego", inputs)

    # what a failed or dropped step leaves: the check resumes at the first step whose result the lake lacks
    settings, compare = TypeAdapter(Settings).validate_python(TINY), tmp_path / "compare"
    chain = _chain_module()
    assert chain.next_step(lake.url, settings, compare).step is None
    for changed, due in (({"rollouts": 2}, "evaluate"), ({"posttrain_steps": 4}, "posttrain"),
                         ({"pretrain_steps": 4}, "pretrain")):
        assert chain.next_step(lake.url, replace(settings, **changed), compare).step == due, changed
    assert chain.next_step(lake.url, settings, compare, ["ego=/elsewhere:1"]).step == "merge"


def _chain_module():
    """deploy/chain.py (deploy/ is a folder of entrypoints, not a package)."""
    spec = importlib.util.spec_from_file_location("egolake_deploy_chain", REPO / "deploy" / "chain.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module  # dataclasses look their module up there
    spec.loader.exec_module(module)
    return module
