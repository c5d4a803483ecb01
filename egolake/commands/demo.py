"""`egolake demo`: the main job on the embedded default, end to end on a fresh lake."""
from __future__ import annotations

from egolake.cli import add_lake_option

DEMO_DATASETS = ("ego4d", "egoexo4d", "hdepic", "nymeria")


def register(sub) -> None:
    p = sub.add_parser("demo", help="run the whole pipeline on the embedded default and print the statistics")
    add_lake_option(p)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--shards", type=int, default=2, help="shards per dataset")
    p.add_argument("--rows", type=int, default=50, help="rows per shard")
    p.set_defaults(func=run)


def run(args) -> int:
    from rich.progress import track

    from egolake import catalog, output, sample_rows
    from egolake.lake import Lake

    lake = Lake(args.lake)
    run_id = lake.start_run("demo", {k: v for k, v in vars(args).items() if k != "func"})
    units = [(d, s) for d in DEMO_DATASETS for s in range(args.shards)]
    rows_out = 0
    for i, (dataset, shard) in enumerate(track(units, description="writing shards")):
        seed = args.seed * 1000 + i
        with lake.attempt(stage="demo", dataset=dataset, shard=shard, run_id=run_id, rows_in=args.rows) as att:
            att.write("clips", sample_rows.clips(args.rows, dataset=dataset, seed=seed, shard=shard))
            att.write("episodes", sample_rows.episodes(args.rows, dataset=dataset, seed=seed, start=shard * args.rows))
        rows_out += att.rows_out
    lake.finish_run(run_id, "succeeded", shards_total=len(units), shards_failed=0, rows_out=rows_out)
    print(f"lake {lake.url}: run {run_id} committed {len(units)} shards, {rows_out} rows; catalog {catalog.refresh(lake)}")
    with catalog.connect(lake, refresh_first=False) as con:
        for title, sql in catalog.stats_queries():
            output.print_table(catalog.query(con, sql), title=title)
    return 0
