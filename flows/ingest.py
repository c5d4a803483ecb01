"""ingest (the nightly deployment): per source dataset plan units from the annotations, extract every new or
changed unit (one task each, retried on transient errors), curate the shards touched, refresh normalization,
catalog and statistics. Ends Failed when any unit failed, after all the others have committed."""
from __future__ import annotations

from prefect import flow
from prefect.futures import wait
from prefect.runtime import flow_run

from egolake.lake import Lake
from flows import steps
from tasks.curate.episodes import CurationParams
from tasks.extract.config_io import extract_config
from tasks.ingest.unit import IngestConfig


def ingest_config(target_fps: float, extract: dict | None) -> IngestConfig:
    """`extract` holds ExtractConfig fields by name; camera motion defaults to 'auto' (the dataset's poses where
    it ships them)."""
    return IngestConfig(extract=extract_config({"camera_motion": "auto", **(extract or {})}), target_fps=target_fps)


@flow(name="ingest")
def ingest(lake: str, sources: dict[str, str], num_shards: int = 8, target_fps: float = 15.0,
           extract: dict | None = None, delta_bgts: float = CurationParams.delta_bgts,
           delta_td: float = CurationParams.delta_td, source_options: dict | None = None) -> dict:
    """`source_options`: how the adapters read the sources (`aria_input`, `resolution`: tasks.adapters)."""
    config = ingest_config(target_fps, extract)
    params = CurationParams(delta_td=delta_td, delta_bgts=delta_bgts)
    run_id = Lake(lake).start_run("ingest", {"sources": sources, "num_shards": num_shards, "target_fps": target_fps,
                                             "extract": extract, "delta_bgts": delta_bgts, "delta_td": delta_td,
                                             "source_options": source_options},
                                  flow_run_id=flow_run.id)
    planned = [steps.plan_dataset.submit(lake, name, root, num_shards, run_id, flow_run.id, options=source_options)
               for name, root in sorted(sources.items())]
    wait(planned)
    plans = [f.result() for f in planned if f.state.is_completed()]
    extracted = steps.extract_all(lake, plans, config, run_id, flow_run.id)
    return steps.finish(lake, run_id, flow_run.id, planned, extracted, params)
