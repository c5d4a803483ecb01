"""Silver trajectories (+ bronze clips for the language) -> gold episodes, one row per trajectory, kept or not."""
from __future__ import annotations

import hashlib
import json
from dataclasses import asdict, dataclass

import numpy as np
import pyarrow as pa

from egolake.ids import episode_id
from schemas import from_rows
from tasks.curate import metrics
from tasks.geometry import quaternion_xyzw_to_matrix

# A dropped episode gets the first reason that applies, in this order.
REJECT_REASONS = ("extraction_failed", "too_short", "travel_distance", "bgts")


@dataclass(frozen=True)
class CurationParams:
    # Chosen from the travel-distance distribution of clean synthetic actions: just above their maximum
    # (docs/curation.md).
    delta_td: float = 0.7
    delta_bgts: float = 0.7
    smoothing_window: int = 5
    min_frames: int = 2

    @property
    def version(self) -> str:
        return hashlib.sha1(json.dumps(asdict(self), sort_keys=True).encode()).hexdigest()[:12]


def _series(values: list | None, dim: int) -> np.ndarray:
    return np.asarray(values if values else np.zeros((0, dim)), dtype=np.float64).reshape(-1, dim)


def curate_one(trajectory: dict, clip: dict | None, params: CurationParams) -> dict:
    language = {k: (clip or {}).get(k) for k in ("verb", "object", "instruction")}
    base = {
        "episode_id": episode_id(trajectory["clip_id"]),
        "clip_id": trajectory["clip_id"],
        "dataset": trajectory["dataset"],
        **language,
        "delta_td": params.delta_td,
        "delta_bgts": params.delta_bgts,
    }
    if trajectory["status"] != "ok":
        return {**base, "num_frames": 0, "fps": None, "travel_distance": None, "bgts": None, "kept": False,
                "reject_reason": "extraction_failed", "timestamps": None, "positions_smoothed": None, "rot6d": None,
                "state": None, "action": None}

    positions = _series(trajectory["positions"], 3)
    smoothed = metrics.smooth_translations(positions, params.smoothing_window)
    rotation_6d = metrics.rot6d(quaternion_xyzw_to_matrix(_series(trajectory["quaternions"], 4)))
    state = metrics.states(smoothed, rotation_6d)
    # D is measured on the raw positions: the jumps of a registration failure are what it must see.
    travel = metrics.travel_distance(positions)
    similarity = metrics.bgts(_series(trajectory["object_track_2d"], 2), _series(trajectory["background_track_2d"], 2))
    failing = {
        "too_short": len(positions) < params.min_frames,
        "travel_distance": travel > params.delta_td,
        "bgts": similarity > params.delta_bgts,
    }
    reason = next((r for r in REJECT_REASONS if failing.get(r)), None)
    timestamps = trajectory["timestamps"] or []
    fps = (len(timestamps) - 1) / (timestamps[-1] - timestamps[0]) if len(timestamps) > 1 and timestamps[-1] > timestamps[0] else None
    return {
        **base,
        "num_frames": len(positions),
        "fps": fps,
        "travel_distance": travel,
        "bgts": similarity,
        "kept": reason is None,
        "reject_reason": reason,
        "timestamps": list(timestamps),
        "positions_smoothed": smoothed.tolist(),
        "rot6d": rotation_6d.tolist(),
        "state": state.tolist(),
        "action": metrics.actions(state).tolist(),
    }


def curate(trajectories: pa.Table, clips: pa.Table, params: CurationParams) -> pa.Table:
    """Episodes for every trajectory of `trajectories`; language (verb, object, instruction) from `clips`."""
    by_clip = {c["clip_id"]: c for c in clips.select(["clip_id", "verb", "object", "instruction"]).to_pylist()}
    rows = [curate_one(t, by_clip.get(t["clip_id"]), params) for t in trajectories.to_pylist()]
    return from_rows("episodes", rows)
