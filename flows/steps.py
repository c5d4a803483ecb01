"""Prefect task wrappers of the stage functions (retries, tags, names) and the tail every ingesting flow shares.

The work itself lives in tasks/; these wrappers only add orchestration: what may be retried (transient IO, not
bad input), which concurrency tag a step holds, and how its task run is named in the UI. Result caching is off:
idempotency comes from the lake's ledger (a unit is skipped when its inputs are committed), not from Prefect.
"""
from __future__ import annotations

from typing import TYPE_CHECKING

from prefect import task
from prefect.artifacts import create_markdown_artifact
from prefect.cache_policies import NO_CACHE
from prefect.futures import wait

from egolake import catalog
from egolake.errors import EgolakeError, is_transient
from egolake.lake import Lake
from tasks.curate.episodes import CurationParams
from tasks.curate.stage import curate_shard as curate_shard_fn
from tasks.curate.stage import pending_curation, pending_normalization, publish_normalization
from tasks.ingest import stage
from tasks.ingest.plan import Unit
from tasks.ingest.unit import IngestConfig
from tasks.ingest.unit import extract_unit as extract_unit_fn

if TYPE_CHECKING:
    from tasks.policy.train import TrainConfig


class ShardsFailed(EgolakeError):
    """Raised at the end of a flow whose every other shard finished: the run ends Failed."""


def _transient(task_, task_run, state) -> bool:
    """Retry IO hiccups only (egolake.errors.is_transient): anything else would fail the same way again."""
    return is_transient(state.result(raise_on_failure=False))


@task(name="plan-dataset", cache_policy=NO_CACHE, task_run_name="plan-{dataset}")
def plan_dataset(lake: str, dataset: str, root: str, num_shards: int | None, run_id: str, flow_run_id: str | None,
                 plan_new: bool = True, options: dict | None = None) -> stage.DatasetPlan:
    return stage.plan_dataset(Lake(lake), dataset, root, num_shards, run_id, flow_run_id, plan_new, options)


@task(name="extract-unit", cache_policy=NO_CACHE, retries=2, retry_delay_seconds=5, retry_condition_fn=_transient,
      tags=["extract"], task_run_name="extract-{unit.dataset}-{unit.shard}-{unit.part}")
def extract_unit(lake: str, unit: Unit, clips: list[dict], videos: dict, config: IngestConfig, run_id: str,
                 flow_run_id: str | None) -> dict:
    return extract_unit_fn(Lake(lake), unit, clips, videos, config, run_id, flow_run_id)


@task(name="curate-shard", cache_policy=NO_CACHE, retries=1, retry_condition_fn=_transient,
      task_run_name="curate-{dataset}-{shard}")
def curate_shard(lake: str, dataset: str, shard: int, params: CurationParams, run_id: str,
                 flow_run_id: str | None) -> dict:
    return curate_shard_fn(Lake(lake), dataset, shard, params, run_id, flow_run_id)


@task(name="normalize", cache_policy=NO_CACHE, task_run_name="normalize-{dataset}")
def normalize(lake: str, dataset: str, run_id: str, flow_run_id: str | None) -> int:
    return publish_normalization(Lake(lake), dataset, run_id, flow_run_id)


@task(name="train-policy", cache_policy=NO_CACHE, tags=["train"], task_run_name="{flow}-{config.preset}")
def train_policy(lake: str, flow: str, config: "TrainConfig", nproc: int, flow_run_id: str | None) -> dict:
    from tasks.policy.stage import run_training  # torch and transformers: loaded by the training flows only

    return run_training(Lake(lake), flow, config, nproc, flow_run_id)


@task(name="publish-statistics", cache_policy=NO_CACHE)
def publish_statistics(lake: str, run_id: str) -> str:
    """Refresh the catalog and publish the statistics queries as one markdown artifact."""
    store = Lake(lake)
    sections = [f"# egolake run {run_id}", f"lake: `{store.url}`"]
    with catalog.connect(store) as con:
        for title, sql in catalog.stats_queries():
            sections.append(f"## {title}\n\n{_markdown(catalog.query(con, sql))}")
    text = "\n\n".join(sections)
    create_markdown_artifact(text, key="egolake-statistics", description=f"statistics after run {run_id}")
    return text


def _markdown(table) -> str:
    if not table.num_rows:
        return "(no rows)"
    rows = table.to_pylist()
    head = "| " + " | ".join(table.column_names) + " |\n|" + "---|" * len(table.column_names)
    body = "\n".join("| " + " | ".join("" if r[c] is None else f"{r[c]}" for c in table.column_names) + " |"
                     for r in rows)
    return f"{head}\n{body}"


def extract_all(lake: str, plans: list[stage.DatasetPlan], config: IngestConfig, run_id: str,
                flow_run_id: str | None) -> list:
    """Fan out one task per unit over every dataset's plan; returns the futures once all have finished."""
    futures = [extract_unit.submit(lake, unit, plan.clips_of(unit), plan.videos_of(unit), config, run_id, flow_run_id)
               for plan in plans for unit in plan.units]
    wait(futures)
    return futures


def finish(lake: str, run_id: str, flow_run_id: str | None, planned: list, extracted: list,
           params: CurationParams, also_curate: list[tuple[str, int]] = ()) -> dict:
    """Curate the shards this run extracted, `also_curate`, and every shard whose committed trajectories were never
    curated; refresh normalization where episodes changed, the catalog and statistics; close the run, and raise
    ShardsFailed if any step failed (after everything else has committed)."""
    done = [f.result() for f in extracted if f.state.is_completed()]
    store = Lake(lake)
    # also what an earlier run committed but never curated (it died in between): pending_curation
    touched = sorted({(r["dataset"], r["shard"]) for r in done} | set(also_curate) | set(pending_curation(store)))
    curated = [curate_shard.submit(lake, d, s, params, run_id, flow_run_id) for d, s in touched]
    wait(curated)
    stale = {d for d, _ in touched} | set(pending_normalization(store))
    normalized = [normalize.submit(lake, d, run_id, flow_run_id) for d in sorted(stale)]
    wait(normalized)
    publish_statistics(lake, run_id)
    failed = [f for f in [*planned, *extracted, *curated, *normalized] if not f.state.is_completed()]
    summary = {"run_id": run_id, "units": len(extracted), "units_failed": sum(not f.state.is_completed() for f in extracted),
               "clips": sum(r["clips"] for r in done), "trajectories_ok": sum(r["ok"] for r in done),
               "steps_failed": len(failed)}
    store.finish_run(run_id, "failed" if failed else "succeeded", shards_total=len(extracted),
                          shards_failed=summary["units_failed"], rows_out=summary["clips"])
    if failed:
        messages = "; ".join(f"{f.state.name}: {f.state.message}" for f in failed[:5])
        raise ShardsFailed(f"{len(failed)} step(s) failed (see `egolake shards --status failed`): {messages}")
    return summary
