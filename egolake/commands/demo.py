"""`egolake demo`: the main job on the embedded default, end to end: synthesize a small corpus of the four
datasets, ingest it (extraction + curation through the Prefect flow), print the statistics, export the kept
episodes as a LeRobot dataset, draw one episode, and evaluate the scripted expert in the MuJoCo tasks.

Each step is the egolake command a user would type (printed before it runs), so the demo doubles as a tour.
The corpus injects failures on purpose (corrupt videos among them): shards that fail only because of an
injected corrupt video are reported, not treated as a demo failure.
"""
from __future__ import annotations

from pathlib import Path

from egolake.cli import add_lake_option

DATASETS = ("ego4d", "egoexo4d", "hdepic", "nymeria")


def register(sub) -> None:
    p = sub.add_parser("demo", help="run the whole pipeline on the embedded synthetic default and print statistics")
    add_lake_option(p)
    p.add_argument("--out", default="./demo", help="folder for the corpus, exports and pictures (default %(default)s)")
    p.add_argument("--clips", type=int, default=3, help="synthetic actions per dataset (default %(default)s)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--rollouts", type=int, default=5, help="evaluation rollouts per task (default %(default)s)")
    p.set_defaults(func=run)


def _step(argv: list[str]) -> int:
    from egolake.cli import main

    print(f"\n$ egolake {' '.join(argv)}", flush=True)
    return main(argv)


def _failures_are_injected(lake_url: str, corpus: Path) -> bool:
    """True when every failed extraction unit holds a video the corpus corrupted on purpose."""
    import pyarrow.parquet as pq

    from egolake.lake import Lake
    from tasks.ingest.plan import EXTRACT_STAGE

    corrupt = set()
    for dataset in DATASETS:
        videos = pq.read_table(corpus / "ground_truth" / dataset / "videos.parquet", columns=["video_id", "corrupt"])
        corrupt |= {r["video_id"] for r in videos.to_pylist() if r["corrupt"]}
    failed = [m for m in Lake(lake_url).latest_attempts().values() if m["status"] == "failed"]
    return bool(failed) and all(m["stage"] == EXTRACT_STAGE and set(m["videos"]) & corrupt for m in failed)


def run(args) -> int:
    from egolake import catalog
    from egolake.lake import Lake
    from tasks.ingest.plan import EXTRACT_STAGE

    out = Path(args.out)
    corpus = out / "corpus"
    # objects must cover enough pixels to track: about a third of real Aria resolution (docs/extraction.md)
    if _step(["synth", "--dataset", "all", "--out", str(corpus), "--clips", str(args.clips), "--seed", str(args.seed),
              "--fisheye-size", "448", "--pinhole-size", "448x336", "--trajectory-hz", "200"]):
        return 1
    lake = Lake(args.lake)
    ingest = ["ingest", "--lake", lake.url, "--shards", "2",
              *[a for d in DATASETS for a in ("--source", f"{d}={corpus / d}")]]
    if _step(ingest):
        if not _failures_are_injected(lake.url, corpus):
            return 1
        print("(the failed shards hold the corpus's injected corrupt videos: see `egolake shards --status failed`)")
    if _step(["stats", "--lake", lake.url]):
        return 1
    with catalog.connect(lake, refresh_first=False) as con:
        kept = con.execute("SELECT episode_id FROM episodes WHERE kept ORDER BY episode_id").fetchall()
    if kept:
        for argv in (["export", "--lake", lake.url, "--out", str(out / "lerobot")],
                     ["show", kept[0][0], "--lake", lake.url, "--out", str(out / "episode.png")]):
            if _step(argv):
                return 1
    else:
        print("no kept episodes: nothing to export")
    if _step(["evaluate", "--lake", lake.url, "--policy", "expert", "--tasks", "all", "--rollouts",
              str(args.rollouts), "--seed", str(args.seed), "--report", str(out / "eval")]):
        return 1
    print(f"\ndemo done: lake {lake.url}, corpus {corpus}, exports and pictures in {out}")
    return 0
