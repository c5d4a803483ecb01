"""`egolake ingest`, `egolake rerun-failed`, and the ledger views `egolake runs` / `egolake shards`."""
from __future__ import annotations

from egolake.cli import add_lake_option
from egolake.output import FORMATS

DATASETS = ("ego4d", "egoexo4d", "hdepic", "nymeria")


def add_source_options(p) -> None:
    """How the adapters read a source (shared with `egolake check-source`)."""
    p.add_argument("--source", action="append", required=True, metavar="DATASET=PATH",
                   help=f"a dataset root, DATASET one of {', '.join(DATASETS)} (repeatable)")
    p.add_argument("--aria-input", choices=("auto", "mp4", "vrs"), default="auto",
                   help="Aria RGB (Ego-Exo4D, HD-EPIC, Nymeria): the vrs_to_mp4 export, the VRS recording, or auto: "
                        "the MP4 where there is one, else the VRS (default %(default)s)")
    p.add_argument("--egoexo4d-resolution", choices=("full", "448"), default="full",
                   help="Ego-Exo4D ego video: frame_aligned_videos/ or its downscaled/448/ variant "
                        "(default %(default)s)")


def source_options(args) -> dict:
    return {"aria_input": args.aria_input, "resolution": args.egoexo4d_resolution}


def add_extraction_options(p) -> None:
    from tasks.curate.episodes import CurationParams

    p.add_argument("--runner", default="threads:2",
                   help="task runner: threads:N, processes:N, dask[:N], dask://HOST:PORT, ray (default %(default)s)")
    p.add_argument("--fps", type=float, default=15.0, help="trajectory sampling rate (default %(default)s)")
    p.add_argument("--extract-config", metavar="FILE",
                   help="JSON or YAML mapping of extraction settings, nested sections included (weights paths, "
                        "endpoints: docs/backends.md); the flags below override it")
    p.add_argument("--segmenter", help="oracle (default) | motion | grounded-sam")
    p.add_argument("--depth", help="sensor (default) | depth-anything")
    p.add_argument("--tracker", help="klt (default) | cotracker")
    p.add_argument("--camera-motion",
                   help="auto (default: slam where the dataset ships camera poses, else colored-icp) | colored-icp | slam")
    p.add_argument("--action", help="stage-1 temporal bounds: narration (default) | openai")
    p.add_argument("--bgts", type=float, default=CurationParams.delta_bgts, help="curation: drop when BGTS > this")
    p.add_argument("--td", type=float, default=CurationParams.delta_td, help="curation: drop when travel distance > this (m)")


def register(sub) -> None:
    p = sub.add_parser("ingest", help="ingest source datasets into the lake (extraction + curation), incrementally")
    add_lake_option(p)
    add_source_options(p)
    p.add_argument("--shards", type=int, default=8, help="shards per dataset, fixed for a lake (default %(default)s)")
    p.add_argument("--skip-check", action="store_true",
                   help="start without the preflight of `egolake check-source` (e.g. for the readable part of a root "
                        "it refuses)")
    add_extraction_options(p)
    p.set_defaults(func=run_ingest)

    p = sub.add_parser("rerun-failed", help="re-execute exactly the shards whose latest attempt failed")
    add_lake_option(p)
    p.add_argument("--run", help="only shards failed by this run id")
    p.add_argument("--dataset", help="only this dataset")
    add_extraction_options(p)
    p.set_defaults(func=run_rerun)

    p = sub.add_parser("runs", help="the runs recorded in the lake's ledger")
    add_lake_option(p)
    p.add_argument("--format", choices=FORMATS, default="table")
    p.set_defaults(func=run_runs)

    p = sub.add_parser("shards", help="the latest attempt of every shard, with its error")
    add_lake_option(p)
    p.add_argument("--status", choices=("succeeded", "failed"))
    p.add_argument("--stage")
    p.add_argument("--dataset")
    p.add_argument("--all-attempts", action="store_true", help="every attempt, not only the latest")
    p.add_argument("--format", choices=FORMATS, default="table")
    p.set_defaults(func=run_shards)


def sources(values: list[str]) -> dict[str, str]:
    from pathlib import Path

    from egolake.errors import EgolakeError

    out = {}
    for value in values:
        name, sep, path = value.partition("=")
        if not sep or name not in DATASETS:
            raise EgolakeError(f"--source {value!r}: expected DATASET=PATH with DATASET one of {', '.join(DATASETS)}")
        if not Path(path).is_dir():
            raise EgolakeError(f"--source {value!r}: {path} is not a folder")
        out[name] = str(Path(path).resolve())
    return out


def extract_options(args) -> dict:
    import yaml

    from egolake.errors import EgolakeError

    options = {}
    if args.extract_config:
        try:
            with open(args.extract_config) as fh:
                options = yaml.safe_load(fh) or {}  # YAML is a superset of JSON
        except (OSError, yaml.YAMLError) as exc:
            raise EgolakeError(f"--extract-config {args.extract_config}: {exc}") from exc
        if not isinstance(options, dict):
            raise EgolakeError(f"--extract-config {args.extract_config}: expected a mapping of settings")
    for name in ("segmenter", "depth", "tracker", "camera_motion", "action"):
        if getattr(args, name) is not None:
            options[name] = getattr(args, name)
    from tasks.extract.config_io import extract_config

    extract_config(options)  # unknown settings are an error now, not inside the flow run
    return options


def _run_flow(flow, runner: str, **params) -> int:
    from flows.runners import shared_api, task_runner

    with shared_api(runner):  # tasks in other processes report to this flow's Prefect server
        state = flow.with_options(task_runner=task_runner(runner))(**params, return_state=True)
    if state.is_completed():
        result = state.result()
        print(f"run {result['run_id']}: {result['units']} units, {result['clips']} clips, "
              f"{result['trajectories_ok']} trajectories extracted")
        return 0
    print(f"error: {state.message}")
    return 1


def run_ingest(args) -> int:
    from egolake.commands.check_source import refuse_unready
    from egolake.lake import Lake
    from flows.ingest import ingest
    from flows.runners import check_api

    check_api(args.runner)  # before the preflight, which can take a while
    roots, options, extract = sources(args.source), source_options(args), extract_options(args)
    if not args.skip_check:
        refuse_unready(roots, options, extract, args.fps)
    return _run_flow(ingest, args.runner, lake=Lake(args.lake).url, sources=roots, num_shards=args.shards,
                     target_fps=args.fps, extract=extract, delta_bgts=args.bgts, delta_td=args.td,
                     source_options=options)


def run_rerun(args) -> int:
    from egolake.lake import Lake
    from flows.rerun_failed import rerun_failed
    from tasks.curate.stage import pending_curation, pending_normalization
    from tasks.ingest.stage import rerun_items

    lake = Lake(args.lake, create=False)
    if not rerun_items(lake, args.run, args.dataset) and not pending_curation(lake) and not pending_normalization(lake):
        print("nothing to rerun: no shard's latest attempt failed and every committed shard is curated")
        return 0
    return _run_flow(rerun_failed, args.runner, lake=lake.url, run=args.run, dataset=args.dataset,
                     target_fps=args.fps, extract=extract_options(args), delta_bgts=args.bgts, delta_td=args.td)


def run_runs(args) -> int:
    from egolake import catalog, output
    from egolake.lake import Lake

    with catalog.connect(Lake(args.lake, create=False)) as con:
        table = catalog.query(con, "SELECT run_id, flow, status, started_at, finished_at, shards_total, "
                                   "shards_failed, rows_out, attempts FROM runs ORDER BY started_at")
    output.print_table(table, title="runs", fmt=args.format)
    return 0


def run_shards(args) -> int:
    from egolake import catalog, output
    from egolake.lake import Lake

    where = [] if args.all_attempts else ["latest"]
    for column in ("status", "stage", "dataset"):
        value = getattr(args, column)
        if value:
            where.append(f"{column} = '{value.replace(chr(39), chr(39) * 2)}'")
    sql = ("SELECT stage, dataset, shard, part, attempt, status, rows_in, rows_out, round(duration_s, 2) AS seconds, "
           "run_id, error_type, error_message FROM shards"
           + (f" WHERE {' AND '.join(where)}" if where else "") + " ORDER BY stage, dataset, shard, part, attempt")
    with catalog.connect(Lake(args.lake, create=False)) as con:
        table = catalog.query(con, sql)
    output.print_table(table, title="shards", fmt=args.format)
    return 0
