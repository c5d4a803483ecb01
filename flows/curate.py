"""curate: re-curate committed trajectories with other thresholds (no re-extraction): one task per (dataset,
shard) of committed trajectories, then the normalization statistics per dataset and the statistics artifact.
Re-curating supersedes the previous episodes, never duplicates them. Ends Failed when any shard failed, after all
the others have committed."""
from __future__ import annotations

from prefect import flow
from prefect.futures import wait
from prefect.runtime import flow_run

from egolake.errors import EgolakeError
from egolake.lake import Lake
from flows import steps
from tasks.curate.episodes import CurationParams
from tasks.curate.stage import trajectory_shards


@flow(name="curate")
def curate(lake: str, datasets: list[str] | None = None, delta_bgts: float = CurationParams.delta_bgts,
           delta_td: float = CurationParams.delta_td) -> dict:
    store = Lake(lake)
    units = trajectory_shards(store, datasets)
    if not units:
        raise EgolakeError(f"no committed trajectories in {store.url}: run `egolake ingest` first")
    params = CurationParams(delta_td=delta_td, delta_bgts=delta_bgts)
    run_id = store.start_run("curate", {"delta_td": delta_td, "delta_bgts": delta_bgts, "datasets": datasets},
                             flow_run_id=flow_run.id)
    curated = [steps.curate_shard.submit(lake, d, s, params, run_id, flow_run.id) for d, s in units]
    wait(curated)
    normalized = [steps.normalize.submit(lake, d, run_id, flow_run.id) for d in sorted({d for d, _ in units})]
    wait(normalized)
    steps.publish_statistics(lake, run_id)
    done = [f.result() for f in curated if f.state.is_completed()]
    failed = [f for f in [*curated, *normalized] if not f.state.is_completed()]
    summary = {"run_id": run_id, "shards": len(units), "shards_failed": len(units) - len(done),
               "episodes": sum(r["episodes"] for r in done), "kept": sum(r["kept"] for r in done),
               "steps_failed": len(failed)}
    store.finish_run(run_id, "failed" if failed else "succeeded", shards_total=len(units),
                     shards_failed=summary["shards_failed"], rows_out=summary["episodes"])
    if failed:
        messages = "; ".join(f"{f.state.name}: {f.state.message}" for f in failed[:5])
        raise steps.ShardsFailed(f"{len(failed)} step(s) failed (see `egolake shards --status failed`): {messages}")
    return summary
