"""Per-dataset normalization statistics of state and action over kept episodes (what training normalizes with)."""
from __future__ import annotations

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc

from schemas import from_rows

FEATURES = {"observation.state": "state", "action": "action"}
QUANTILES = {"q01": 0.01, "q99": 0.99}


def feature_stats(frames: np.ndarray) -> dict:
    frames = np.asarray(frames, dtype=np.float64)
    return {
        "count": int(len(frames)),
        "mean": frames.mean(axis=0).tolist(),
        "std": frames.std(axis=0).tolist(),
        "min": frames.min(axis=0).tolist(),
        "max": frames.max(axis=0).tolist(),
        **{name: np.quantile(frames, q, axis=0).tolist() for name, q in QUANTILES.items()},
    }


def normalization_stats(episodes: pa.Table) -> pa.Table:
    kept = episodes.filter(episodes.column("kept"))
    rows = []
    for dataset in sorted(set(kept.column("dataset").to_pylist())):
        subset = kept.filter(pc.equal(kept.column("dataset"), dataset))
        for feature, column in FEATURES.items():
            frames = np.concatenate([np.asarray(v, dtype=np.float64).reshape(-1, 9)
                                     for v in subset.column(column).to_pylist() if v])
            rows.append({"dataset": dataset, "feature": feature, **feature_stats(frames)})
    return from_rows("norm_stats", rows)
