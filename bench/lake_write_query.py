"""Lake benchmark: write N synthetic episode rows through the lake module (rows/s), then run the statistics
queries through the DuckDB catalog (latency of each), and the same aggregations in pandas in the same process
(ratio). Usage: python bench/lake_write_query.py [--rows 1000000] [--shards 10] [--frames 3] [--lake DIR]
Exits non-zero when the lake does not read back the rows written."""
from __future__ import annotations

import argparse
import resource
import shutil
import sys
import tempfile
import time
from pathlib import Path

import pandas as pd

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))  # tests/sample_rows.py, the tests' rows

import sample_rows  # noqa: E402
from egolake import catalog  # noqa: E402
from egolake.lake import Lake  # noqa: E402

# The pandas twin of each statistics query over episodes (same grouping, same output), for the ratio.
PANDAS_TWINS = {
    "02_vocabulary": lambda df: df[df.kept].groupby("dataset").agg(
        kept_episodes=("episode_id", "size"), verbs=("verb", "nunique"), objects=("object", "nunique")),
    "03_top_verbs": lambda df: df[df.kept].groupby("verb").agg(
        episodes=("episode_id", "size"), datasets=("dataset", "nunique")).sort_values("episodes").tail(20),
    "04_top_objects": lambda df: df[df.kept].groupby("object").agg(
        episodes=("episode_id", "size"), datasets=("dataset", "nunique")).sort_values("episodes").tail(20),
    "05_reject_reasons": lambda df: df[~df.kept].groupby(["dataset", "reject_reason"]).size(),
}
DATASETS = ("ego4d", "egoexo4d", "hdepic", "nymeria")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--rows", type=int, default=1_000_000)
    ap.add_argument("--shards", type=int, default=10)
    ap.add_argument("--frames", type=int, default=3, help="frames per episode in the nested series columns")
    ap.add_argument("--lake", default=None, help="lake URL (default: a temporary folder)")
    args = ap.parse_args()
    root = args.lake or tempfile.mkdtemp(prefix="egolake-bench-")
    lake = Lake(root)
    per_shard = args.rows // args.shards

    gen_s = write_s = 0.0
    for shard in range(args.shards):
        t0 = time.perf_counter()
        dataset = DATASETS[shard % len(DATASETS)]
        table = sample_rows.episodes(per_shard, dataset=dataset, seed=shard, frames=args.frames,
                                     start=shard * per_shard)
        t1 = time.perf_counter()
        with lake.attempt(stage="bench", dataset=dataset, shard=shard, run_id="bench") as att:
            att.write("episodes", table)
        gen_s += t1 - t0
        write_s += time.perf_counter() - t1
    total = per_shard * args.shards
    print(f"write: {total} episode rows in {args.shards} shards, {write_s:.2f} s -> {total / write_s:,.0f} rows/s "
          f"(row generation {gen_s:.2f} s, not counted)")

    t0 = time.perf_counter()
    con = catalog.connect(lake)
    print(f"catalog refresh: {time.perf_counter() - t0:.3f} s")
    duck_times = {}
    for path_title, sql in catalog.stats_queries():
        t0 = time.perf_counter()
        rows = catalog.query(con, sql).num_rows
        duck_times[path_title] = time.perf_counter() - t0
        print(f"duckdb  {duck_times[path_title] * 1000:8.1f} ms  {rows:4d} rows  {path_title}")

    t0 = time.perf_counter()
    df = lake.read_table("episodes", columns=["episode_id", "dataset", "verb", "object", "kept",
                                              "reject_reason"]).to_pandas()
    load_s = time.perf_counter() - t0
    print(f"pandas load of the scalar columns through pyarrow: {load_s:.3f} s")
    if len(df) != total:
        print(f"the lake reads back {len(df)} episode rows of the {total} written", file=sys.stderr)
        return 1
    names = [p.stem for p in sorted((catalog.SQL_DIR / "stats").glob("*.sql"))]
    titles = [t for t, _ in catalog.stats_queries()]
    for name, title in zip(names, titles):
        twin = PANDAS_TWINS.get(name)
        if twin is None:
            continue
        t0 = time.perf_counter()
        twin(df)
        pandas_s = time.perf_counter() - t0
        print(f"pandas  {pandas_s * 1000:8.1f} ms (+{load_s * 1000:.0f} ms load)  ratio pandas/duckdb "
              f"{(pandas_s + load_s) / duck_times[title]:5.1f}x with load, {pandas_s / duck_times[title]:5.1f}x "
              f"without  {name}")
    con.close()
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    print(f"peak RSS {peak:,.0f} MB")
    if args.lake is None:
        shutil.rmtree(root)
    return 0


if __name__ == "__main__":
    pd.options.mode.copy_on_write = True
    sys.exit(main())
