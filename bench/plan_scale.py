"""Planning and catalog at scale (issue 19): how the ledger-reading operations of an ingest grow with the lake.

For each size N (candidate clips) it builds a temporary lake whose ledger holds N / 10 extraction attempts over
N / 100 shards, made with the flows' own ledger API (`Lake.start_run` / `Lake.attempt` / `Attempt.write` /
`Lake.finish_run`, each succeeded attempt committing its clips and trajectories files), then times, on that lake:
- plan_units: `tasks.ingest.plan.plan_units` over the dataset's listing of N clips (video id -> fingerprint), the
  call `tasks.ingest.stage.plan_dataset` makes after the adapter listed the candidates;
- plan fan-out: `DatasetPlan.clips_of` + `videos_of` for every planned unit, what `flows.steps.extract_all` hands
  each extract task;
- open attempt: what `tasks.ingest.unit.extract_unit` does when a unit starts: `Lake.lease`, `Lake.latest_attempt`,
  then entering `Lake.attempt(..., lease=lease)` (its attempt number claimed); the median over several units;
- catalog refresh: `egolake.catalog.refresh`;
- egolake shards: the command's function (`egolake.commands.ingest.run_shards`, parsed by the real CLI parser),
  in process, its printed table captured (it refreshes the catalog, queries the `shards` view and prints it).

The corpus at size N: N / 10 videos of 10 candidate clips each (clip rows shaped as the adapters' `add_clip`
makes them), N / 100 shards (so about 10 videos per shard). 80 % of the videos were ingested by eight earlier
nightly runs, each night adding about one video per shard as its own part; one part in four failed once and was
redone by a rerun-failed run, and one in fifty is still failed. That is N / 10 attempts. The listing planned now
holds every video: 20 % new ones (new parts), 1 % of the old ones with a changed fingerprint (their part is
redone; --changed sets the fraction), the rest unchanged (no work).

Every size's lake is built first; then each operation but `open attempt` is timed --repeat times, the sizes in turn
within a round so that a load swing on a shared machine lands on every size alike, and the fastest is reported
(`open attempt`, which adds to the ledger, comes last: the median of --opens units). The table prints seconds per
operation per size and the growth ratio between the largest and the smallest size against the linear ratio
(largest / smallest), with the exponent k of t ~ N^k; an operation is flagged `WORSE THAN LINEAR` when its ratio
exceeds the linear one by more than --tolerance (timing noise on a shared machine).

The lake lives in /dev/shm when there is one (--tmp to choose): on this machine's disk each attempt's fsyncs and
unlinks cost ~15 ms, which would make the ledger fill alone take many minutes and the timings mostly disk noise.
Usage: python bench/plan_scale.py [--sizes 10000,30000,100000] [--repeat 3] [--opens 5] [--changed 0.01]
       [--tolerance 0.25] [--tmp DIR]
Exits non-zero when a run reads back other rows than it wrote (wrong plan, wrong `shards` row count)."""
from __future__ import annotations

import argparse
import gc
import hashlib
import io
import math
import os
import resource
import shutil
import statistics
import sys
import tempfile
import time
import uuid
from contextlib import redirect_stdout
from pathlib import Path

import pyarrow as pa

from egolake import catalog
from egolake.cli import build_parser
from egolake.ids import clip_id, shard_of
from egolake.lake import Lake
from schemas import TABLES
from tasks.adapters.base import VideoSource
from tasks.ingest.plan import EXTRACT_STAGE, Unit, part_key, plan_units
from tasks.ingest.stage import DatasetPlan

DATASET = "ego4d"
CLIPS_PER_VIDEO = 10
CLIPS_PER_SHARD = 100
NIGHTS = 8
PARAMS = "bench-plan-scale"
OPS = ("plan_units", "plan fan-out", "open attempt", "catalog refresh", "egolake shards")
NAMESPACE = uuid.UUID("0f6c8a52-3d1e-4b7a-9c55-1e2f3a4b5c6d")
VERBS = ("pick", "place", "put", "take", "move", "open")
NOUNS = ("carrot", "onion", "pot", "bowl", "cup", "lid")


def _fingerprint(video_id: str, version: int) -> str:
    return hashlib.sha1(f"{video_id}/{version}".encode()).hexdigest()[:16]


def listing(n_clips: int, root: Path) -> tuple[list[dict], dict[str, VideoSource]]:
    """What an adapter's `list_candidates` returns for n_clips candidates: clip rows (without `shard`) and videos."""
    videos, clips = {}, []
    for i in range(n_clips // CLIPS_PER_VIDEO):
        vid = str(uuid.uuid5(NAMESPACE, f"video-{i}"))
        path = root / "v2" / "full_scale" / f"{vid}.mp4"
        videos[vid] = VideoSource(DATASET, vid, path, 30.0, 1920, 1080, None, _fingerprint(vid, 1), root,
                                  duration=600.0)
        for k in range(CLIPS_PER_VIDEO):
            t = 5.0 + 55.0 * k
            verb, noun = VERBS[(i + k) % len(VERBS)], NOUNS[(i * 7 + k) % len(NOUNS)]
            uid = f"{vid}_{k}"
            clips.append({
                "clip_id": clip_id(DATASET, vid, uid), "dataset": DATASET, "video_id": vid, "video_uri": str(path),
                "annotation_uid": uid, "narration": f"#C C {verb}s the {noun}", "verb": verb, "object": noun,
                "instruction": f"{verb} the {noun}", "t_narration": t, "t_start": t - 2.0, "t_end": t + 2.0,
                "bounds": "window", "fps": 30.0, "width": 1920, "height": 1080, "intrinsics": None})
    return clips, videos


def _committed_rows(unit: Unit, clips: list[dict]) -> tuple[pa.Table, pa.Table]:
    """The clips and trajectories an extract attempt of `unit` commits (3-frame trajectories)."""
    rows = [{**c, "shard": unit.shard} for c in clips]
    traj = [{"clip_id": c["clip_id"], "dataset": DATASET, "status": "ok", "error": None,
             "timestamps": [0.0, 1 / 15, 2 / 15], "positions": [[0.0, 0.0, 0.0], [0.01, 0.0, 0.0], [0.02, 0.0, 0.0]],
             "quaternions": [[0.0, 0.0, 0.0, 1.0]] * 3, "object_track_2d": [[100.0, 100.0]] * 3,
             "background_track_2d": [[10.0, 10.0]] * 3,
             "diagnostics": {"tracked_points": [50] * 3, "registration_fitness": [1.0] * 3,
                             "registration_rmse": [0.0] * 3},
             "extractor_version": PARAMS, "backends": [("tracker", "klt")]} for c in clips]
    return (pa.Table.from_pylist(rows, schema=TABLES["clips"]),
            pa.Table.from_pylist(traj, schema=TABLES["trajectories"]))


def fill_ledger(lake: Lake, clips: list[dict], videos: dict[str, VideoSource], num_shards: int) -> int:
    """The history of eight nightly ingests and their reruns, through the flows' ledger API; returns the number
    of attempts."""
    by_video: dict[str, list[dict]] = {}
    for c in clips:
        by_video.setdefault(c["video_id"], []).append(c)
    old = list(videos)[: len(videos) * 8 // 10]
    attempts = 0
    for night in range(NIGHTS):
        run_id = lake.start_run("ingest", {"bench": PARAMS, "night": night}, run_id=f"night-{night}")
        rerun = []
        for i in range(night, len(old), NIGHTS):
            vid = old[i]
            unit = Unit(DATASET, shard_of(vid, num_shards), part_key([vid]), {vid: videos[vid].fingerprint})
            fail = i % 4 == 3 or i % 50 == 10  # failed once, then redone; still failed
            if i % 4 == 3:
                rerun.append(unit)
            attempts += 1
            _attempt(lake, unit, by_video[vid], run_id, fail)
        lake.finish_run(run_id, "failed" if rerun else "succeeded", shards_total=len(range(night, len(old), NIGHTS)),
                        shards_failed=len(rerun), rows_out=0)
        if rerun:
            run_id = lake.start_run("rerun-failed", {"bench": PARAMS}, run_id=f"rerun-{night}")
            for unit in rerun:
                attempts += 1
                _attempt(lake, unit, by_video[next(iter(unit.videos))], run_id, False)
            lake.finish_run(run_id, "succeeded", shards_total=len(rerun), shards_failed=0, rows_out=0)
    return attempts


def _attempt(lake: Lake, unit: Unit, clips: list[dict], run_id: str, fail: bool) -> None:
    try:
        with lake.attempt(stage=EXTRACT_STAGE, dataset=DATASET, shard=unit.shard, part=unit.part, run_id=run_id,
                          rows_in=len(clips), input_fingerprint=unit.fingerprint, params_version=PARAMS,
                          videos=unit.videos) as att:
            if fail:
                raise OSError("moov atom not found (injected by the bench)")
            clip_rows, traj_rows = _committed_rows(unit, clips)
            att.write("clips", clip_rows)
            att.write("trajectories", traj_rows)
    except OSError:
        if not fail:
            raise


class Scenario:
    """One size's lake, its ledger filled, and tonight's listing of its candidates."""

    def __init__(self, n_clips: int, tmp: str | None, changed: float):
        self.n_clips, self.num_shards = n_clips, n_clips // CLIPS_PER_SHARD
        self.root = tempfile.mkdtemp(prefix=f"egolake-plan-scale-{n_clips}-", dir=tmp)
        self.lake = Lake(self.root)
        t0 = time.perf_counter()
        self.clips, self.videos = listing(n_clips, Path(self.root) / "source")
        self.attempts = fill_ledger(self.lake, self.clips, self.videos, self.num_shards)
        fill_s = time.perf_counter() - t0
        # tonight's listing: every video, a fraction of the old ones changed, the last 20 % new
        old = list(self.videos)[: len(self.videos) * 8 // 10]
        self.changed = set(old[::max(1, round(1 / changed))]) if changed > 0 else set()
        for vid in self.changed:
            self.videos[vid].fingerprint = _fingerprint(vid, 2)
        self.new = set(list(self.videos)[len(old):])
        self.fingerprints = {v: s.fingerprint for v, s in self.videos.items()}
        self.shards_args = build_parser().parse_args(["shards", "--lake", self.root])
        self.units: list[Unit] = []
        print(f"{n_clips:,} clips: {len(self.videos):,} videos, {self.num_shards:,} shards, {self.attempts:,} "
              f"attempts in the ledger (built in {fill_s:.1f} s)", flush=True)

    def plan(self) -> list[Unit]:
        return plan_units(self.lake, DATASET, self.fingerprints, self.num_shards)

    def fan_out(self) -> list[tuple[list[dict], dict]]:
        plan = DatasetPlan(DATASET, str(Path(self.root) / "source"), self.units, self.clips, self.videos)
        return [(plan.clips_of(u), plan.videos_of(u)) for u in plan.units]

    def shards(self) -> str:
        out = io.StringIO()
        with redirect_stdout(out):
            self.shards_args.func(self.shards_args)
        return out.getvalue()

    def check(self, units: list[Unit], handed, printed: str) -> None:
        """Exit non-zero unless the plan, the fan-out and `egolake shards` hold what this lake should give."""
        new = {v for u in units if u.reason == "new" for v in u.videos}
        redone = {v for u in units if u.reason != "new" for v in u.videos}
        problems = []
        if new != self.new or redone != self.changed:
            problems.append(f"the plan holds {len(new)} new and {len(redone)} redone videos, not {len(self.new)} "
                            f"and {len(self.changed)}")
        if sum(len(c) for c, _ in handed) != CLIPS_PER_VIDEO * len(new | redone):
            problems.append("the planned units were not handed their clips")
        rows = sum(line.startswith(f"│ {EXTRACT_STAGE} ") for line in printed.splitlines())
        if rows != len(self.lake.latest_attempts(EXTRACT_STAGE)):
            problems.append(f"`egolake shards` printed {rows} extract rows, not one per unit")
        if problems:
            print(f"error at {self.n_clips:,} clips: " + "; ".join(problems), file=sys.stderr)
            sys.exit(1)

    def open_attempt(self, unit: Unit) -> float:
        """Seconds from the start of `extract_unit` to the body of its attempt (lease, latest attempt, claim)."""
        lake = self.lake
        t0 = time.perf_counter()
        with lake.lease(EXTRACT_STAGE, unit.dataset, unit.shard, unit.part, run_id="bench") as lease:
            lake.latest_attempt(EXTRACT_STAGE, unit.dataset, unit.shard, unit.part)
            with lake.attempt(stage=EXTRACT_STAGE, dataset=unit.dataset, shard=unit.shard, part=unit.part,
                              run_id="bench", rows_in=0, input_fingerprint=unit.fingerprint, params_version=PARAMS,
                              videos=unit.videos, lease=lease):
                seconds = time.perf_counter() - t0
        return seconds


def _timed(fn):
    gc.collect()  # garbage of the previous operation is not this one's cost
    t0 = time.perf_counter()
    result = fn()
    return time.perf_counter() - t0, result


def measure(scenarios: list[Scenario], repeat: int, opens: int) -> dict[int, dict[str, float]]:
    """Fastest of `repeat` timings of each operation, the sizes taken in turn within each round (so that a load
    swing on a shared machine lands on every size alike); then the median of `opens` attempts opened."""
    best = {s.n_clips: dict.fromkeys(OPS, math.inf) for s in scenarios}
    for round_ in range(repeat):
        for s in scenarios:
            times = best[s.n_clips]
            seconds, s.units = _timed(s.plan)
            times["plan_units"] = min(times["plan_units"], seconds)
            seconds, handed = _timed(s.fan_out)
            times["plan fan-out"] = min(times["plan fan-out"], seconds)
            seconds, _ = _timed(lambda: catalog.refresh(s.lake))
            times["catalog refresh"] = min(times["catalog refresh"], seconds)
            seconds, printed = _timed(s.shards)
            times["egolake shards"] = min(times["egolake shards"], seconds)
            s.check(s.units, handed, printed)
            del handed, printed
        print(f"round {round_ + 1}/{repeat} timed", flush=True)
    for s in scenarios:  # last: each commits one (empty) attempt to the ledger
        best[s.n_clips]["open attempt"] = statistics.median(s.open_attempt(u) for u in s.units[:opens])
    return best


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--sizes", default="10000,30000,100000",
                    help="candidate clips per run, comma-separated (shards = clips / 100, attempts = clips / 10)")
    ap.add_argument("--repeat", type=int, default=3, help="timings per operation; the fastest is reported")
    ap.add_argument("--opens", type=int, default=5, help="attempts opened (the median is reported)")
    ap.add_argument("--changed", type=float, default=0.01,
                    help="fraction of the ingested videos whose fingerprint changed since (default %(default)s; 1: an "
                         "annotation release that touches every video)")
    ap.add_argument("--tolerance", type=float, default=0.25,
                    help="flag an operation whose growth exceeds the linear ratio by more than this fraction")
    ap.add_argument("--tmp", default="/dev/shm" if os.path.isdir("/dev/shm") else None,
                    help="folder for the temporary lakes (default /dev/shm when present, else the system's)")
    args = ap.parse_args()
    sizes = sorted({int(s) for s in args.sizes.split(",")})
    if len(sizes) < 2 or sizes[0] < CLIPS_PER_SHARD:
        ap.error(f"--sizes needs two or more sizes of at least {CLIPS_PER_SHARD} clips")

    scenarios = [Scenario(n, args.tmp, args.changed) for n in sizes]
    try:
        results = measure(scenarios, args.repeat, args.opens)
    finally:
        for s in scenarios:
            shutil.rmtree(s.root, ignore_errors=True)

    lo, hi = sizes[0], sizes[-1]
    linear = hi / lo
    print(f"\nseconds per operation (shards = clips / {CLIPS_PER_SHARD}, ledger attempts = clips / 10)")
    header = f"{'operation':<17}" + "".join(f"{f'{n:,} clips':>15}" for n in sizes) + \
        f"{f'ratio {hi // 1000}k/{lo // 1000}k' if lo >= 1000 else 'ratio':>16}{'exponent':>10}"
    print(header)
    print("-" * len(header))
    worse = []
    for op in OPS:
        ratio = results[hi][op] / results[lo][op]
        exponent = math.log(ratio) / math.log(linear)
        flag = ratio > linear * (1 + args.tolerance)
        if flag:
            worse.append(op)
        print(f"{op:<17}" + "".join(f"{results[n][op]:>15.4f}" for n in sizes) +
              f"{ratio:>16.1f}{exponent:>10.2f}" + ("  WORSE THAN LINEAR" if flag else ""))
    print(f"linear ratio {linear:g} (exponent 1.00); flagged above {linear * (1 + args.tolerance):g}")
    print(f"worse than linear: {', '.join(worse) if worse else 'none'}")
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    print(f"peak RSS {peak:,.0f} MB")
    return 0


if __name__ == "__main__":
    sys.exit(main())
