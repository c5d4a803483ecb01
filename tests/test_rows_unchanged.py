"""Refactors keep the rows: a small synthetic corpus of the four datasets goes through the ingest steps (plan,
extract, curate, normalization statistics; Prefect-free, as the flows wire them), and every lake row is compared
with the committed digest `tests/data/rows_digest.json`, made before the refactors of issue 12.

The digest keeps each row's strings, numbers and bools as they are, and each list of floats as a few numbers
(count, non-finite count, sum, sum of |x|, an index-weighted sum), floats compared with a relative tolerance of 1e-6: a change of
code that changes rows fails here, naming the table, the row and the column.

A change meant to change rows rewrites the digest (and says why in its commit):

    MUJOCO_GL=egl .venv/bin/python tests/test_rows_unchanged.py --write
"""
from __future__ import annotations

import json
import math
import sys
from pathlib import Path

DIGEST = Path(__file__).parent / "data" / "rows_digest.json"
# a seed per dataset such that each has extracted trajectories and kept or rejected episodes at 192 px
SEEDS = {"ego4d": 3, "egoexo4d": 4, "hdepic": 6, "nymeria": 7}
# each table's rows sorted by these columns
TABLES = {"clips": ("clip_id",), "rejects": ("dataset", "file", "record", "field", "reason"),
          "trajectories": ("clip_id",), "episodes": ("episode_id",), "norm_stats": ("dataset", "feature")}
RTOL, ATOL = 1e-6, 1e-9


def build_rows(out: Path) -> dict[str, list[dict]]:
    """The lake rows of the digest's corpus, built under `out` (two actions of one video per dataset)."""
    from egolake.lake import Lake
    from tasks.curate.episodes import CurationParams
    from tasks.curate.stage import curate_shard, publish_normalization
    from tasks.ingest.stage import plan_dataset
    from tasks.ingest.unit import IngestConfig, extract_unit
    from tasks.synth import FailureRates, generate

    # readable failures at their default rates; file-level ones (which fail a whole unit) off
    rates = FailureRates(malformed_annotation=0.0, corrupt_video=0.0)
    corpus, lake = out / "corpus", Lake(str(out / "lake"))
    for dataset, seed in SEEDS.items():
        generate(dataset, corpus, clips=2, seed=seed, rates=rates, actions_per_video=2, pinhole_size=(192, 144),
                 fisheye_size=192, trajectory_hz=100.0, nymeria_15fps_fraction=1.0, progress=False)
    for dataset in SEEDS:
        plan = plan_dataset(lake, dataset, corpus / dataset, 1, "digest")
        for unit in plan.units:
            extract_unit(lake, unit, plan.clips, plan.videos, IngestConfig(), "digest")
        curate_shard(lake, dataset, 0, CurationParams(), "digest")
        publish_normalization(lake, dataset, "digest")
    root = str(out)
    return {table: sorted(([_without_root(r, root) for r in lake.read_table(table).to_pylist()]),
                          key=lambda r: tuple(str(r[k]) for k in keys))
            for table, keys in TABLES.items()}


def _without_root(value, root: str):
    """Paths spelt relative to the build folder (a temporary folder)."""
    if isinstance(value, str):
        return value.replace(root, "<root>")
    if isinstance(value, dict):
        return {k: _without_root(v, root) for k, v in value.items()}
    if isinstance(value, list):
        return [_without_root(v, root) for v in value]
    return value


def _floats(value) -> list[float] | None:
    """The floats of a float or a (nested) list of floats, flattened; None for anything else."""
    if isinstance(value, float):
        return [value]
    if isinstance(value, list) and value:
        flat = []
        for item in value:
            inner = _floats(item) if isinstance(item, (float, list)) else None
            if inner is None:
                return None
            flat += inner
        return flat
    return None


def summary(value):
    """A row value as the digest keeps it: a list of floats as [count, non-finite, sum, sum of |x|, ramp]."""
    if isinstance(value, dict):
        return {k: summary(v) for k, v in sorted(value.items())}
    if isinstance(value, list) and value and isinstance(value[0], tuple):  # a map column: (key, value) pairs
        return {str(k): summary(v) for k, v in sorted(value)}
    floats = _floats(value) if isinstance(value, list) else None
    if floats is None:
        return value
    finite = [x for x in floats if math.isfinite(x)]
    n = len(finite) or 1
    return [len(floats), len(floats) - len(finite), math.fsum(finite), math.fsum(abs(x) for x in finite),
            math.fsum(x * (i + 1) / n for i, x in enumerate(finite))]


def digest(rows: dict[str, list[dict]]) -> dict:
    return {table: [summary(r) for r in table_rows] for table, table_rows in rows.items()}


def differences(expected, actual, where: str = "") -> list[str]:
    """Where two digests disagree (floats compared within RTOL/ATOL)."""
    if isinstance(expected, dict) and isinstance(actual, dict):
        if expected.keys() != actual.keys():
            return [f"{where}: keys {sorted(expected)} != {sorted(actual)}"]
        return [d for k in expected for d in differences(expected[k], actual[k], f"{where}.{k}")]
    if isinstance(expected, list) and isinstance(actual, list) and len(expected) == len(actual):
        return [d for i, (e, a) in enumerate(zip(expected, actual)) for d in differences(e, a, f"{where}[{i}]")]
    if isinstance(expected, float) and isinstance(actual, (float, int)):
        return [] if math.isclose(expected, actual, rel_tol=RTOL, abs_tol=ATOL) else [f"{where}: {expected} != {actual}"]
    return [] if expected == actual else [f"{where}: {expected!r} != {actual!r}"]


def test_the_ingest_steps_give_the_rows_of_the_digest(tmp_path):
    rows = build_rows(tmp_path)
    assert {d for d in SEEDS} == {r["dataset"] for r in rows["trajectories"] if r["status"] == "ok"}
    expected = json.loads(DIGEST.read_text())
    found = differences(expected, json.loads(json.dumps(digest(rows))))
    assert not found, f"{len(found)} differences from {DIGEST.name}, e.g.:\n" + "\n".join(found[:20])


if __name__ == "__main__":
    import os
    import tempfile

    if sys.argv[1:] != ["--write"]:
        sys.exit(__doc__)
    os.environ.setdefault("MUJOCO_GL", "egl")
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
    with tempfile.TemporaryDirectory() as tmp:
        made = digest(build_rows(Path(tmp)))
    DIGEST.parent.mkdir(exist_ok=True)
    DIGEST.write_text("{\n" + ",\n".join(f"{json.dumps(t)}: [\n" + ",\n".join(json.dumps(r, sort_keys=True) for r in rows)
                                         + "\n]" for t, rows in made.items()) + "\n}\n")
    print(f"wrote {DIGEST}: " + ", ".join(f"{t} {len(r)} rows" for t, r in made.items()))
