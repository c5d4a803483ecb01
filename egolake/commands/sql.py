"""`egolake sql` (ad-hoc SQL over the catalog) and `egolake stats` (the statistics queries in sql/stats)."""
from __future__ import annotations

from egolake.cli import add_lake_option
from egolake.output import FORMATS


def register(sub) -> None:
    p = sub.add_parser("sql", help="run a SQL query over the lake's catalog views")
    add_lake_option(p)
    p.add_argument("query", help="SQL, e.g. \"SELECT verb, count(*) FROM episodes GROUP BY verb\"")
    p.add_argument("--format", choices=FORMATS, default="table")
    p.add_argument("--out", help="also save the result to FILE (.csv, .json or .parquet)")
    p.add_argument("--no-refresh", action="store_true", help="query the catalog as it is, without re-listing manifests")
    p.set_defaults(func=run_sql)

    p = sub.add_parser("stats", help="print the statistics queries of sql/stats over the lake")
    add_lake_option(p)
    p.add_argument("--format", choices=FORMATS, default="table")
    p.set_defaults(func=run_stats)


def _open(args):
    from egolake import catalog
    from egolake.lake import Lake

    return catalog.connect(Lake(args.lake), refresh_first=not getattr(args, "no_refresh", False))


def run_sql(args) -> int:
    from egolake import catalog, output

    with _open(args) as con:
        result = catalog.query(con, args.query)
    output.print_table(result, fmt=args.format)
    if args.out:
        print(f"saved {result.num_rows} rows to {output.save(result, args.out)}")
    return 0


def run_stats(args) -> int:
    from egolake import catalog, output

    with _open(args) as con:
        for title, sql in catalog.stats_queries():
            output.print_table(catalog.query(con, sql), title=title, fmt=args.format)
    return 0
