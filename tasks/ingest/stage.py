"""Ingest steps as plain functions (the Prefect flows in flows/ wire them): plan a dataset, extract a unit, and
find what a rerun must redo. Each step reads and commits through the lake, so each can run alone."""
from __future__ import annotations

import json
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path

from egolake.errors import EgolakeError
from egolake.lake import Lake
from schemas import from_rows
from tasks.adapters import list_candidates
from tasks.adapters.base import VideoSource
from tasks.ingest.plan import EXTRACT_STAGE, PLAN_STAGE, Unit, failed_units, plan_units


@dataclass
class DatasetPlan:
    dataset: str
    root: str
    units: list[Unit]
    clips: list[dict] = field(repr=False)
    videos: dict[str, VideoSource] = field(repr=False)

    @cached_property
    def _clip_positions(self) -> dict[str, list[int]]:
        """Each video's positions in `clips`, indexed once: handing every unit its clips by scanning all of them
        per unit grew as units x clips."""
        positions: dict[str, list[int]] = {}
        for i, c in enumerate(self.clips):
            positions.setdefault(c["video_id"], []).append(i)
        return positions

    def clips_of(self, unit: Unit) -> list[dict]:
        """The unit's clips, in the order of `clips`."""
        return [self.clips[i] for i in sorted(i for v in unit.videos for i in self._clip_positions.get(v, ()))]

    def videos_of(self, unit: Unit) -> dict[str, VideoSource]:
        return {v: self.videos[v] for v in unit.videos}


def plan_dataset(lake: Lake, dataset: str, root: str | Path, num_shards: int | None, run_id: str,
                 flow_run_id: str | None = None, plan_new: bool = True, options: dict | None = None) -> DatasetPlan:
    """List candidates from the dataset's annotations, commit the dropped ones (with reasons) and plan the units
    that are new or changed (`plan_new=False`: none, the caller adds the units, as a rerun does). `options`: the
    adapters' source options (tasks.adapters.list_candidates)."""
    num_shards = num_shards or lake.setting(f"shards.{dataset}")
    if not num_shards:
        raise EgolakeError(f"no shard count for {dataset}: pass num_shards (first ingest of this dataset)")
    num_shards = lake.pinned(f"shards.{dataset}", num_shards)
    # the clips' video_uri lie under it, spelt as the adapters join it; `egolake sources set` re-points it
    lake.record_source(dataset, str(Path(root)))
    with lake.attempt(stage=PLAN_STAGE, dataset=dataset, shard=0, run_id=run_id, flow_run_id=flow_run_id) as att:
        # inside the attempt: an unreadable source is a recorded failure
        found = list_candidates(dataset, root, options)
        att.rows_in = len(found.clips) + len(found.rejects)
        att.write("rejects", from_rows("rejects", [vars(r) for r in found.rejects]))
    fingerprints = {v: s.fingerprint for v, s in found.videos.items()}
    units = plan_units(lake, dataset, fingerprints, num_shards) if plan_new else []
    return DatasetPlan(dataset, str(root), units, found.clips, found.videos)


@dataclass(frozen=True)
class RerunItem:
    stage: str
    dataset: str
    shard: int
    part: str
    videos: dict[str, str]
    source: str | None  # the dataset's root: where the lake's source record points (else where the run read it)
    attempt: int  # the failed attempt: a later one was made by a concurrent run
    options: dict | None = None  # the source options the failed run read its dataset with


def rerun_items(lake: Lake, run_id: str | None = None, dataset: str | None = None) -> list[RerunItem]:
    """The units whose latest attempt failed, with their dataset's root: the lake's source record (re-pointed by
    `egolake sources set` when the corpus moved), else the root of the run that failed them."""
    runs = {r["run_id"]: r for r in lake.runs().to_pylist()}
    sources = lake.sources()
    items = []
    for m in failed_units(lake, run_id, dataset):
        params = json.loads((runs.get(m["run_id"]) or {}).get("parameters") or "{}")
        source = (sources.get(m["dataset"]) or {}).get("path") or (params.get("sources") or {}).get(m["dataset"])
        options = params.get("source_options")  # how the failed run read its sources (--aria-input, ...)
        items.append(RerunItem(m["stage"], m["dataset"], m["shard"], m["part"], m.get("videos") or {}, source,
                               m["attempt"], options))
    return items


def replan_failed(lake: Lake, items: list[RerunItem], run_id: str) -> dict[str, DatasetPlan]:
    """One plan per dataset whose units are exactly the failed extract units, at their inputs' current
    fingerprints (the input may have been repaired since)."""
    plans: dict[str, DatasetPlan] = {}
    for item in items:
        if item.stage != EXTRACT_STAGE:
            continue
        if item.source is None:
            raise EgolakeError(f"cannot rerun {item.dataset} shard {item.shard}: its run recorded no source path")
        if item.dataset not in plans:
            plans[item.dataset] = plan_dataset(lake, item.dataset, item.source, None, run_id, plan_new=False,
                                               options=item.options)
        plan = plans[item.dataset]
        current = {v: plan.videos[v].fingerprint for v in item.videos if v in plan.videos}
        plan.units.append(Unit(item.dataset, item.shard, item.part, current, "failed", item.attempt))
    return plans
