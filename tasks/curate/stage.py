"""The curation stage over the lake: per (dataset, shard) of committed trajectories, one committed episodes unit;
then per dataset the normalization statistics. Re-curating with other thresholds supersedes, never duplicates."""
from __future__ import annotations

import hashlib

from egolake.lake import Lake
from tasks.curate.episodes import CurationParams, curate
from tasks.curate.normalize import normalization_stats

STAGE = "curate"
NORM_STAGE = "normstats"


def trajectory_shards(lake: Lake, datasets: list[str] | None = None) -> list[tuple[str, int]]:
    units = {
        (m["dataset"], m["shard"])
        for m in lake.committed().values()
        if any(f["table"] == "trajectories" for f in m["files"])
    }
    return sorted(u for u in units if datasets is None or u[0] in datasets)


def _fingerprint(lake: Lake, dataset: str, shard: int) -> str:
    files = [f for f in lake.committed_files("trajectories") if f"/dataset={dataset}/shard={shard}/" in f]
    return hashlib.sha1("\n".join(files).encode()).hexdigest()[:16]


def curate_shard(lake: Lake, dataset: str, shard: int, params: CurationParams, run_id: str,
                 flow_run_id: str | None = None) -> dict:
    trajectories = lake.read_table("trajectories", dataset=dataset, shard=shard)
    clips = lake.read_table("clips", dataset=dataset, shard=shard)
    with lake.attempt(stage=STAGE, dataset=dataset, shard=shard, run_id=run_id, flow_run_id=flow_run_id,
                      rows_in=trajectories.num_rows, params_version=params.version,
                      input_fingerprint=_fingerprint(lake, dataset, shard)) as att:
        with att.timing("curate"):
            episodes = curate(trajectories, clips, params)
        att.write("episodes", episodes)
    kept = sum(episodes.column("kept").to_pylist())
    return {"dataset": dataset, "shard": shard, "episodes": episodes.num_rows, "kept": kept}


def publish_normalization(lake: Lake, dataset: str, run_id: str, flow_run_id: str | None = None) -> int:
    episodes = lake.read_table("episodes", dataset=dataset)
    with lake.attempt(stage=NORM_STAGE, dataset=dataset, shard=0, run_id=run_id, flow_run_id=flow_run_id,
                      rows_in=episodes.num_rows) as att:
        att.write("norm_stats", normalization_stats(episodes))
    return att.rows_out
