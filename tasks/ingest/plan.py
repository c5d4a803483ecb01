"""Incremental planning: which (dataset, shard, part) units an ingest run must (re)process.

A video always maps to the same shard (stable hash). The first run puts all videos of a shard into one part; a
later run puts the *new* videos of a shard into a new part, whose key is a hash of their ids, so that two runs
seeing the same new videos plan the same unit. A video whose fingerprint (file content + its annotation rows)
changed makes its whole part reprocess under the same key, which supersedes the old commit. Unchanged videos are
never touched. Units whose latest attempt failed are left to `rerun-failed` unless their input changed.
"""
from __future__ import annotations

import hashlib
from collections import defaultdict
from dataclasses import dataclass, field

from egolake.ids import shard_of
from egolake.lake import Lake

# the ledger's stage names of ingest: listing a dataset's candidates, and extracting a unit's clips and trajectories
PLAN_STAGE = "plan"
EXTRACT_STAGE = "extract"


@dataclass(frozen=True)
class Unit:
    dataset: str
    shard: int
    part: str
    videos: dict[str, str] = field(hash=False)  # video id -> fingerprint
    reason: str = "new"  # new | changed | failed
    # the unit's latest attempt number when it was planned: a later one was made by a concurrent run meanwhile
    after: int = 0

    @property
    def fingerprint(self) -> str:
        return hashlib.sha1(repr(sorted(self.videos.items())).encode()).hexdigest()[:16]


def part_key(video_ids) -> str:
    return "p" + hashlib.sha1("\n".join(sorted(video_ids)).encode()).hexdigest()[:12]


def plan_units(lake: Lake, dataset: str, videos: dict[str, str], num_shards: int) -> list[Unit]:
    """Units to run so that every video of `videos` (id -> fingerprint) is committed at its fingerprint."""
    latest = {k: m for k, m in lake.latest_attempts(EXTRACT_STAGE).items() if m["dataset"] == dataset}
    committed = {k: m for k, m in lake.committed(EXTRACT_STAGE).items() if m["dataset"] == dataset}
    owner: dict[str, tuple] = {}  # video -> unit key that last processed it
    for units in (latest, committed):  # a committed unit wins over a later failed attempt of another part
        for key, m in units.items():
            for video in m.get("videos") or {}:
                owner[video] = key

    changed: dict[tuple, None] = {}
    fresh: dict[int, list[str]] = defaultdict(list)
    for video, fp in videos.items():
        key = owner.get(video)
        if key is None:
            fresh[shard_of(video, num_shards)].append(video)
            continue
        # compare with the latest attempt: a failed attempt that already saw this input is rerun-failed's job
        if (latest[key].get("videos") or {}).get(video) != fp:
            changed[key] = None

    members_of: dict[tuple, list[str]] = defaultdict(list)  # one pass over the owners, not one per changed unit
    for video, key in owner.items():
        if key in changed and video in videos:
            members_of[key].append(video)
    units = []
    for key in changed:
        _, _, shard, part = key
        members = members_of[key]
        status = latest[key]["status"]
        units.append(Unit(dataset, shard, part, {v: videos[v] for v in members},
                          "changed" if status == "succeeded" else "failed", latest[key]["attempt"]))
    for shard, members in sorted(fresh.items()):
        part = part_key(members)
        seen = latest.get((EXTRACT_STAGE, dataset, shard, part))
        units.append(Unit(dataset, shard, part, {v: videos[v] for v in sorted(members)}, "new",
                          seen["attempt"] if seen else 0))
    return sorted(units, key=lambda u: (u.shard, u.part))


# the stages whose units rerun-failed redoes (planning, extraction, curation)
RERUN_STAGES = (PLAN_STAGE, EXTRACT_STAGE, "curate")


def failed_units(lake: Lake, run_id: str | None = None, dataset: str | None = None) -> list[dict]:
    """Latest attempts that failed, and committed units of the rerun stages whose files changed since their
    commit (optionally of one run or dataset): what `rerun-failed` re-executes."""
    manifests = lake.manifests()
    damaged = {m["manifest"]: problem for m, _, problem in lake.damaged(manifests) if m["stage"] in RERUN_STAGES}
    out = []
    for m in lake.latest_from(manifests).values():
        if m["status"] != "failed" and m["manifest"] not in damaged:
            continue
        if (run_id and m["run_id"] != run_id) or (dataset and m["dataset"] != dataset):
            continue
        out.append(m)
    return sorted(out, key=lambda m: (m["stage"], m["dataset"], m["shard"], m["part"]))
