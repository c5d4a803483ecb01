"""Random but schema-exact rows of the lake tables, built column-wise with numpy (fast enough for millions of rows).
Used by the lake benchmark and the storage tests; not a model of real data."""
from __future__ import annotations

import numpy as np
import pyarrow as pa

from egolake.ids import clip_id
from schemas import TABLES

VERBS = ["pick", "place", "put", "take", "move", "open", "close", "pour", "cut", "wash", "lift", "push"]
NOUNS = ["carrot", "onion", "pot", "bowl", "cup", "knife", "plate", "apple", "bottle", "sponge", "lid", "jar"]


def _series(values: np.ndarray, frames: np.ndarray, dim: int) -> pa.Array:
    """list<fixed_size_list<double, dim>> from a flat (sum(frames) * dim) array and per-row frame counts."""
    offsets = np.concatenate([[0], np.cumsum(frames)]).astype(np.int32)
    inner = pa.FixedSizeListArray.from_arrays(pa.array(values.ravel(), pa.float64()), dim)
    return pa.ListArray.from_arrays(pa.array(offsets), inner)


def episodes(n: int, *, dataset: str, seed: int, frames: int = 3, start: int = 0) -> pa.Table:
    rng = np.random.default_rng(seed)
    counts = np.full(n, frames, dtype=np.int64)
    total = int(counts.sum())
    verb = rng.integers(0, len(VERBS), n)
    noun = rng.integers(0, len(NOUNS), n)
    bgts = rng.uniform(-1, 1, n)
    travel = rng.gamma(2.0, 0.15, n)
    kept = (bgts <= 0.7) & (travel <= 1.0)
    reasons = np.where(bgts > 0.7, "bgts", np.where(travel > 1.0, "travel_distance", None))
    ids = [clip_id(dataset, f"video-{(start + i) // 8}", str(start + i)) for i in range(n)]
    verbs = np.array(VERBS, dtype=object)[verb]
    nouns = np.array(NOUNS, dtype=object)[noun]
    columns = {
        "episode_id": pa.array(ids, pa.string()),
        "clip_id": pa.array(ids, pa.string()),
        "dataset": pa.array([dataset] * n, pa.string()),
        "verb": pa.array(verbs, pa.string()),
        "object": pa.array(nouns, pa.string()),
        "instruction": pa.array([f"{v} the {o}" for v, o in zip(verbs, nouns)], pa.string()),
        "num_frames": pa.array(counts, pa.int32()),
        "fps": pa.array(np.full(n, 30.0)),
        "travel_distance": pa.array(travel),
        "bgts": pa.array(bgts),
        "kept": pa.array(kept),
        "reject_reason": pa.array(reasons.tolist(), pa.string()),
        "delta_td": pa.array(np.full(n, 1.0)),
        "delta_bgts": pa.array(np.full(n, 0.7)),
        "timestamps": pa.ListArray.from_arrays(
            pa.array(np.concatenate([[0], np.cumsum(counts)]).astype(np.int32)),
            pa.array(np.tile(np.arange(frames) / 30.0, n)),
        ),
        "positions_smoothed": _series(rng.normal(0, 0.1, (total, 3)), counts, 3),
        "rot6d": _series(np.tile([1.0, 0, 0, 0, 1, 0], total), counts, 6),
        "state": _series(rng.normal(0, 0.1, (total, 9)), counts, 9),
        "action": _series(rng.normal(0, 0.01, (total, 9)), counts, 9),
    }
    return pa.table(columns).cast(TABLES["episodes"])


def clips(n: int, *, dataset: str, seed: int, shard: int) -> pa.Table:
    rng = np.random.default_rng(seed)
    verb = np.array(VERBS, dtype=object)[rng.integers(0, len(VERBS), n)]
    noun = np.array(NOUNS, dtype=object)[rng.integers(0, len(NOUNS), n)]
    t0 = np.sort(rng.uniform(0, 600, n))
    rows = [
        {
            "clip_id": clip_id(dataset, f"video-{shard}", str(i)),
            "dataset": dataset,
            "video_id": f"video-{shard}",
            "video_uri": f"{dataset}/video-{shard}.mp4",
            "annotation_uid": str(i),
            "narration": f"#C C {v}s the {o}",
            "verb": v,
            "object": o,
            "instruction": f"{v} the {o}",
            "t_narration": float(t),
            "t_start": float(t - 1.0),
            "t_end": float(t + 2.0),
            "fps": 30.0,
            "width": 320,
            "height": 240,
            "intrinsics": {"fx": 250.0, "fy": 250.0, "cx": 160.0, "cy": 120.0, "model": "pinhole", "params": None},
            "shard": shard,
        }
        for i, (v, o, t) in enumerate(zip(verb, noun, t0))
    ]
    return pa.Table.from_pylist(rows, schema=TABLES["clips"])
