"""Extraction units of a synthetic corpus, run for a bench: a unit may fail only on a video the corpus corrupted on
purpose (its ground truth says which); any other unit failure means the run broke, and the bench exits non-zero."""
from __future__ import annotations

from pathlib import Path

import pyarrow.parquet as pq

from egolake.lake import Lake
from tasks.ingest.plan import Unit
from tasks.ingest.unit import IngestConfig, extract_unit


def corrupt_videos(corpus: Path, dataset: str) -> set[str]:
    """The videos the generator truncated or garbled (ground_truth/<dataset>/videos.parquet)."""
    rows = pq.read_table(corpus / "ground_truth" / dataset / "videos.parquet", columns=["video_id", "corrupt"])
    return {r["video_id"] for r in rows.to_pylist() if r["corrupt"]}


def extract_units(lake: Lake, corpus: Path, dataset: str, units: list[Unit], clips: list[dict], videos: dict,
                  config: IngestConfig, run_id: str = "bench") -> list[str]:
    """Extract and commit each unit (`clips`, `videos`: the dataset's; each unit takes its own). Every unit failure
    is printed; returned are those no corrupted video explains."""
    corrupt = corrupt_videos(corpus, dataset)
    broken = []
    for unit in units:
        try:
            extract_unit(lake, unit, clips, videos, config, run_id=run_id)
        except Exception as exc:  # noqa: BLE001 - a corrupted video fails its unit; the bench goes on, then judges
            message = f"unit {unit.dataset}/{unit.shard}/{unit.part} failed: {type(exc).__name__}: {exc}"
            expected = bool(corrupt & set(unit.videos))
            print(f"  {message}" + (" (a corrupted video)" if expected else ""))
            if not expected:
                broken.append(message)
    return broken
