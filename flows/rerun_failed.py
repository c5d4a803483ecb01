"""rerun-failed: re-execute exactly the units whose latest attempt failed (optionally of one run or dataset),
at their inputs' current state, then curate what they produced. Prefect cannot rerun one task of a finished run;
the lake's ledger says what failed."""
from __future__ import annotations

from prefect import flow
from prefect.futures import wait
from prefect.runtime import flow_run

from egolake.lake import Lake
from flows import steps
from flows.ingest import ingest_config
from tasks.curate.episodes import CurationParams
from tasks.curate.stage import STAGE as CURATE_STAGE
from tasks.ingest import stage
from tasks.ingest.plan import PLAN_STAGE


@flow(name="rerun-failed")
def rerun_failed(lake: str, run: str | None = None, dataset: str | None = None, target_fps: float = 15.0,
                 extract: dict | None = None, delta_bgts: float = CurationParams.delta_bgts,
                 delta_td: float = CurationParams.delta_td) -> dict:
    store = Lake(lake)
    items = stage.rerun_items(store, run, dataset)
    run_id = store.start_run("rerun-failed", {"run": run, "dataset": dataset, "units": len(items),
                                              "sources": {i.dataset: i.source for i in items if i.source},
                                              # one run reads all its sources with one set of options
                                              "source_options": next((i.options for i in items if i.options), None)},
                             flow_run_id=flow_run.id)
    plans = stage.replan_failed(store, items, run_id)
    # a failed plan or curation step is redone by planning its dataset again from scratch
    replanned = [steps.plan_dataset.submit(lake, i.dataset, i.source, None, run_id, flow_run.id, options=i.options)
                 for i in items if i.stage == PLAN_STAGE]
    wait(replanned)
    extracted = steps.extract_all(lake, [*plans.values(), *(f.result() for f in replanned if f.state.is_completed())],
                                  ingest_config(target_fps, extract), run_id, flow_run.id)
    failed_curations = [(i.dataset, i.shard) for i in items if i.stage == CURATE_STAGE]
    return steps.finish(lake, run_id, flow_run.id, replanned, extracted,
                        CurationParams(delta_td=delta_td, delta_bgts=delta_bgts), also_curate=failed_curations)
