"""Prefect's cost on the extraction fan-out: wall time of the same extraction units (1-2 synthetic videos each)
through a Prefect flow (a plan task, then one `extract-unit` task per unit: flows/steps.py, on a local
`prefect server start` with SQLite, ProcessPoolTaskRunner with W workers) against a plain
`concurrent.futures.ProcessPoolExecutor(W)` calling the same unit function (tasks/ingest/unit.py:extract_unit), with 1 and 2 workers. Every measurement starts from a
fresh lake, so every unit is extracted each time. The server's start and the first flow run are one-off
and reported apart.
Prints wall seconds, units/min, and Prefect's overhead in percent of the plain pool's wall time. Exits non-zero
when a run fails or extracts other units or trajectories than planned.

Usage: python bench/prefect_overhead.py [--videos 8] [--actions-per-video 2] [--size 320x240] [--workers 1 2]
       [--dataset hdepic] [--camera-motion colored-icp] [--plain-start spawn] [--repeats 1]
"""
from __future__ import annotations

import argparse
import multiprocessing
import os
import signal
import socket
import statistics
import subprocess
import sys
import tempfile
import time
import urllib.request
from concurrent.futures import ProcessPoolExecutor
from functools import partial
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")  # the synthetic corpus renders offscreen
os.environ.setdefault("PREFECT_SERVER_ANALYTICS_ENABLED", "false")
os.environ.setdefault("DO_NOT_TRACK", "1")
os.environ.setdefault("PREFECT_LOGGING_LEVEL", "WARNING")


def start_server(home: Path) -> tuple[subprocess.Popen, float]:
    """A local `prefect server start` (SQLite under `home`) on a free loopback port, exported as PREFECT_API_URL
    before prefect is imported: process-pool task runs, spawned, reach it through the environment (an ephemeral
    server per process times out under load)."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    env = {**os.environ, "PREFECT_HOME": str(home), "PREFECT_SERVER_ANALYTICS_ENABLED": "false"}
    env.pop("PREFECT_API_URL", None)
    began = time.perf_counter()
    proc = subprocess.Popen([str(Path(sys.executable).with_name("prefect")), "server", "start", "--host", "127.0.0.1",
                             "--port", str(port), "--no-ui", "--analytics-off"], env=env,
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
    url = f"http://127.0.0.1:{port}/api"
    while time.perf_counter() - began < 180:
        if proc.poll() is not None:
            raise RuntimeError("prefect server start exited")
        try:
            with urllib.request.urlopen(f"{url}/health", timeout=2):
                break
        except OSError:
            time.sleep(0.5)
    else:
        raise RuntimeError("prefect server did not become healthy in 180 s")
    os.environ["PREFECT_API_URL"] = url
    return proc, time.perf_counter() - began


def _unit(lake: str, unit, clips, videos, config, run_id) -> dict:
    from egolake.lake import Lake
    from tasks.ingest.unit import extract_unit as extract_unit_fn

    return extract_unit_fn(Lake(lake), unit, clips, videos, config, run_id)


def plain(lake: str, dataset: str, root: str, num_shards: int, config, workers: int, start: str = "spawn") -> int:
    from egolake.lake import Lake
    from tasks.ingest import stage

    store = Lake(lake)
    run_id = store.start_run("bench-extract")
    plan = stage.plan_dataset(store, dataset, root, num_shards, run_id)
    with ProcessPoolExecutor(max_workers=workers, mp_context=multiprocessing.get_context(start)) as pool:
        futures = [pool.submit(_unit, lake, u, plan.clips_of(u), plan.videos_of(u), config, run_id)
                   for u in plan.units]
        for f in futures:
            f.result()
    return len(futures)


def make_flows():
    from prefect import flow

    from egolake.lake import Lake
    from flows import steps

    @flow(name="bench-extract")
    def extract_flow(lake: str, dataset: str, root: str, num_shards: int, config) -> int:
        run_id = Lake(lake).start_run("bench-extract")
        plan = steps.plan_dataset(lake, dataset, root, num_shards, run_id, None)
        futures = steps.extract_all(lake, [plan], config, run_id, None)
        failed = [f for f in futures if not f.state.is_completed()]
        if failed:
            raise RuntimeError(f"{len(failed)} unit(s) failed: {failed[0].state.message}")
        return len(futures)

    @flow(name="bench-noop")
    def noop() -> None:
        return None

    return extract_flow, noop


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--videos", type=int, default=8)
    ap.add_argument("--actions-per-video", type=int, default=2)
    ap.add_argument("--size", default="320x240", help="pinhole frame WxH (fisheye: W)")
    ap.add_argument("--dataset", default="hdepic", choices=("ego4d", "egoexo4d", "hdepic", "nymeria"))
    ap.add_argument("--workers", type=int, nargs="+", default=[1, 2])
    ap.add_argument("--repeats", type=int, default=1, help="measurements per (mode, workers); the median is shown")
    ap.add_argument("--camera-motion", default="colored-icp",
                    help="colored-icp (the default backend, from the video alone) | slam (dataset poses) | auto")
    ap.add_argument("--plain-start", default="spawn", choices=("spawn", "fork", "forkserver"),
                    help="process start method of the plain pool (Prefect's process runner spawns; default "
                         "%(default)s, so both pay the same worker start-up)")
    args = ap.parse_args()

    from tasks.synth import FailureRates, generate

    width, height = map(int, args.size.split("x"))
    tmp = Path(tempfile.mkdtemp(prefix="prefect-overhead-"))
    no_failures = FailureRates(static_object_narration=0.0, abrupt_camera_motion=0.0, textureless_view=0.0,
                               malformed_annotation=0.0, corrupt_video=0.0)
    began = time.perf_counter()
    summary = generate(args.dataset, tmp / "corpus", clips=args.videos * args.actions_per_video, seed=3,
                       rates=no_failures, actions_per_video=args.actions_per_video, pinhole_size=(width, height),
                       fisheye_size=width, progress=False)
    print(f"corpus: {summary.videos} {args.dataset} videos, {summary.actions} actions, {summary.frames} frames "
          f"at {args.size} ({time.perf_counter() - began:.1f} s to generate)")
    root = str(summary.root)
    num_shards = 2 * summary.videos  # most shards hold one video, a few two (stable hash)
    from tasks.extract.backends import ExtractConfig
    from tasks.ingest.unit import IngestConfig

    config = IngestConfig(extract=ExtractConfig(camera_motion=args.camera_motion))

    server, startup = start_server(tmp / "prefect-home")
    print(f"prefect server start: {startup:.1f} s to healthy (once; not in the figures)")
    try:
        run_all(args, tmp, root, num_shards, config)
    finally:
        os.killpg(server.pid, signal.SIGTERM)  # its own session: the CLI and its uvicorn
        server.wait(timeout=30)


def run_all(args, tmp: Path, root: str, num_shards: int, config) -> None:
    from egolake.lake import Lake
    from flows.runners import task_runner
    from tasks.ingest import stage

    extract_flow, noop = make_flows()

    def prefect_run(lake, dataset, root, num_shards, config, workers):
        return extract_flow.with_options(task_runner=task_runner(f"processes:{workers}"))(
            lake, dataset, root, num_shards, config)

    probe = stage.plan_dataset(Lake(tmp / "probe"), args.dataset, root, num_shards, "probe")
    sizes = sorted(len(u.videos) for u in probe.units)
    print(f"units: {len(probe.units)} (videos per unit: {min(sizes)}-{max(sizes)}, mean "
          f"{statistics.mean(sizes):.2f}; {len(probe.clips)} clips)")

    began = time.perf_counter()
    noop()
    print(f"first (empty) flow run: {time.perf_counter() - began:.1f} s (once per process; not in the figures)")

    n_runs = 0
    results: dict[tuple[str, int], list[float]] = {}
    for workers in args.workers:
        for _ in range(args.repeats):
            for mode, fn in (("plain", partial(plain, start=args.plain_start)), ("prefect", prefect_run)):
                n_runs += 1
                lake = str(tmp / f"lake-{n_runs}")
                began = time.perf_counter()
                units = fn(lake, args.dataset, root, num_shards, config, workers)
                results.setdefault((mode, workers), []).append(time.perf_counter() - began)
                rows = Lake(lake).read_table("trajectories").num_rows
                if (units, rows) != (len(probe.units), len(probe.clips)):
                    raise RuntimeError(f"{mode} with {workers} worker(s): {units} units and {rows} trajectories, "
                                       f"planned {len(probe.units)} and {len(probe.clips)}")

    n = len(probe.units)
    print(f"\n{'workers':>7} {'mode':>8} {'wall s':>8} {'units/min':>10} {'s/unit':>7} {'overhead':>9}")
    for workers in args.workers:
        base = statistics.median(results[("plain", workers)])
        for mode in ("plain", "prefect"):
            wall = statistics.median(results[(mode, workers)])
            overhead = "" if mode == "plain" else f"{100 * (wall - base) / base:+.1f}%"
            print(f"{workers:>7} {mode:>8} {wall:>8.1f} {60 * n / wall:>10.1f} {wall / n:>7.2f} {overhead:>9}")
    print(f"\n(medians of {args.repeats} run(s); plain pool start method {args.plain_start}; {os.cpu_count()} CPUs; "
          f"lakes under {tmp})")


if __name__ == "__main__":
    main()
