"""Scale-out of `egolake ingest` on a real Dask cluster: a `dask scheduler` and N `dask worker` processes started
as separate processes (not a LocalCluster inside the run), N = 1 then 2, each run through the CLI with
`--runner dask://127.0.0.1:PORT` into a fresh lake, and the same ingest with `--runner threads:1` into a third (with
the environment Dask gives its workers, OMP/MKL/OPENBLAS_NUM_THREADS=1: one computing thread per process in all three).

One synthetic corpus of the four datasets is generated once (`egolake synth`, file-level failures off so that every
unit commits; its time is printed but not counted). An existing cluster needs a Prefect server that outlives the
run (flows/runners.py: check_api), so the bench starts one `prefect server start` (SQLite, in the work folder) and
gives its PREFECT_API_URL to the ingests and the workers; one untimed ingest warms it up. The workers run with
this checkout's Python, its root as their cwd and first on PYTHONPATH, and preload flows.steps (a worker that cannot
import the project fails to start); the bench checks where they run before timing. Each cluster is stopped after
its run, whatever happens.

Printed: per run the wall time of the CLI command (its preflight, planning, extraction, curation and catalog
included), clips per minute, the extraction span from the ledger (first unit start to last unit end) and the
processes that extracted units (with --repeats R, of each run's fastest of R rounds, each round in another order:
the machine may be shared); the speedup of 2 workers over 1 (wall and extraction span); whether all the lakes hold
the same rows (every table of tests/test_rows_unchanged.py sorted by its keys and compared with its
helpers, floats within 1e-6; the data tables carry no run ids or timestamps: those are in the ledger).
Exits non-zero when an ingest fails, a worker dies or is replaced during a run, or the lakes' rows differ.

Usage: python bench/ingest_scaleout.py [--clips 6] [--seed 0] [--shards 8] [--repeats 1] [--workdir DIR]
       [--corpus DIR] [--keep]
(about 8 minutes on 2 cores at the defaults, 3-4 of them generating the corpus; 3 more per extra repeat)
"""
from __future__ import annotations

import argparse
import os
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
from datetime import datetime
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "tests"))  # tests/test_rows_unchanged.py: how the rows of two lakes are compared

from prefect_overhead import start_server  # noqa: E402  (bench/, the script's folder; sets Prefect's env defaults)
from test_rows_unchanged import TABLES, differences, digest  # noqa: E402

import dask  # noqa: E402

from egolake.lake import Lake  # noqa: E402

DATASETS = ("ego4d", "egoexo4d", "hdepic", "nymeria")
BIN = Path(sys.executable).parent  # this environment's egolake, dask and prefect
INGEST_TIMEOUT_S = 1800
# the demo's sizes: objects cover enough pixels to track (docs/extraction.md)
SYNTH = ["--fisheye-size", "448", "--pinhole-size", "448x336", "--trajectory-hz", "200",
         "--rate-corrupt-video", "0", "--rate-malformed-annotation", "0"]


class BenchError(Exception):
    """A run broke: printed, and the bench exits 1."""


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def child_env(home: Path) -> dict[str, str]:
    """The ingests' and the cluster's environment: this checkout first on the path, the bench's Prefect server."""
    path = os.pathsep.join(p for p in (str(REPO), os.environ.get("PYTHONPATH")) if p)
    return {**os.environ, "PYTHONPATH": path, "PREFECT_HOME": str(home), "PREFECT_SERVER_ANALYTICS_ENABLED": "false",
            "DO_NOT_TRACK": "1", "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl"), "HF_HUB_OFFLINE": "1"}


def tail(path: Path, lines: int = 25) -> str:
    text = path.read_text(errors="replace").splitlines() if path.is_file() else []
    return "\n".join(f"    {line}" for line in text[-lines:])


def _where() -> tuple[str, str, str]:
    """Run on each worker: its interpreter, cwd and where it imports the project from."""
    import flows

    return sys.executable, os.getcwd(), str(Path(flows.__file__).resolve().parent.parent)


class Cluster:
    """`dask scheduler` + N `dask worker` processes, each in its own session (stopped as a group)."""

    def __init__(self, workers: int, env: dict[str, str], logs: Path):
        self.port, self.env, self.logs, self.n = free_port(), env, logs, workers
        self.address = f"tcp://127.0.0.1:{self.port}"
        self.procs: dict[str, subprocess.Popen] = {}

    def _spawn(self, name: str, args: list[str]) -> None:
        with open(self.logs / f"{name}.log", "w") as log:
            self.procs[name] = subprocess.Popen([str(BIN / "dask"), *args], cwd=REPO, env=self.env, stdout=log,
                                                stderr=subprocess.STDOUT, start_new_session=True)

    def start(self) -> list[str]:
        """Start and wait for every worker; returns the workers' addresses."""
        from distributed import Client

        self._spawn("scheduler", ["scheduler", "--host", "127.0.0.1", "--port", str(self.port), "--no-dashboard",
                                 "--dashboard-address", "127.0.0.1:0"])  # its HTTP server (health) still listens
        for i in range(self.n):
            self._spawn(f"worker{i + 1}", ["worker", self.address, "--nthreads", "1", "--nworkers", "1",
                                           "--no-dashboard", "--preload", "flows.steps"])
        deadline = time.monotonic() + 240
        while time.monotonic() < deadline:
            self.check_alive()
            try:
                with Client(self.address, timeout=10) as client:
                    client.wait_for_workers(self.n, timeout=5)
                    where = set(client.run(_where).values())
                    workers = sorted(client.scheduler_info(n_workers=-1)["workers"])
                break
            except (OSError, TimeoutError):
                time.sleep(1)
        else:
            raise BenchError(f"{self.n} worker(s) did not register with {self.address} in 240 s:\n{self.log_tails()}")
        expected = (sys.executable, str(REPO), str(REPO))
        if where != {expected}:
            raise BenchError(f"workers run as {sorted(where)}, expected (python, cwd, project) = {expected}")
        return workers

    def workers(self) -> list[str]:
        from distributed import Client

        with Client(self.address, timeout=30) as client:
            return sorted(client.scheduler_info(n_workers=-1)["workers"])

    def check_alive(self) -> None:
        dead = {name: p.returncode for name, p in self.procs.items() if p.poll() is not None}
        if dead:
            raise BenchError(f"cluster process(es) exited: {dead}\n{self.log_tails()}")

    def log_tails(self) -> str:
        return "\n".join(f"  {name}.log:\n{tail(self.logs / f'{name}.log')}" for name in self.procs)

    def stop(self) -> None:
        for p in self.procs.values():  # each its own group: a worker's CLI, nanny and worker process together
            if p.poll() is None:
                os.killpg(p.pid, signal.SIGTERM)
        for p in self.procs.values():
            try:
                p.wait(timeout=30)
            except subprocess.TimeoutExpired:
                os.killpg(p.pid, signal.SIGKILL)
                p.wait(timeout=30)


def ingest(lake: Path, corpus: Path, runner: str, shards: int, env: dict[str, str], log: Path,
           watch=None) -> tuple[list[str], float]:
    """`egolake ingest` of the corpus into `lake` with `runner`, calling `watch()` every second while it runs (it
    raises when the cluster broke: the ingest is then stopped); (the command, wall seconds)."""
    cmd = [str(BIN / "egolake"), "ingest", "--lake", str(lake), "--shards", str(shards), "--runner", runner,
           *[a for d in DATASETS for a in ("--source", f"{d}={corpus / d}")]]
    began = time.perf_counter()
    with open(log, "w") as out:
        proc = subprocess.Popen(cmd, cwd=REPO, env=env, stdout=out, stderr=subprocess.STDOUT, start_new_session=True)
        try:
            while True:
                try:
                    proc.wait(timeout=1)
                    break
                except subprocess.TimeoutExpired:
                    if time.perf_counter() - began > INGEST_TIMEOUT_S:
                        raise BenchError(f"`{' '.join(cmd)}` ran past {INGEST_TIMEOUT_S} s:\n{tail(log)}") from None
                    if watch:
                        watch()
        finally:
            if proc.poll() is None:
                os.killpg(proc.pid, signal.SIGKILL)
                proc.wait()
    wall = time.perf_counter() - began
    if proc.returncode:
        raise BenchError(f"`{' '.join(cmd)}` exited {proc.returncode}:\n{tail(log)}")
    return cmd, wall


def extraction(lake: Path) -> dict:
    """From the ledger: extract units, their summed seconds, the span from first start to last end, and units per
    extracting process."""
    records = [m for m in Lake(lake).manifests("extract") if m["status"] == "succeeded"]
    start = min(datetime.fromisoformat(m["started_at"]) for m in records)
    end = max(datetime.fromisoformat(m["finished_at"]) for m in records)
    per_pid: dict[int, int] = {}
    for m in records:
        per_pid[m["pid"]] = per_pid.get(m["pid"], 0) + 1
    return {"units": len(records), "busy": sum(m["duration_s"] for m in records),
            "span": (end - start).total_seconds(), "processes": sorted(per_pid.values(), reverse=True)}


def lake_rows(lake: Path) -> dict[str, list[dict]]:
    """Every table's rows sorted by its keys, as tests/test_rows_unchanged.py builds them."""
    store = Lake(lake)
    return {table: sorted(store.read_table(table).to_pylist(), key=lambda r: tuple(str(r[k]) for k in keys))
            for table, keys in TABLES.items()}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--clips", type=int, default=6, help="synthetic actions per dataset (default %(default)s)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--shards", type=int, default=8, help="shards per dataset (default %(default)s)")
    ap.add_argument("--workdir", type=Path, help="lakes, logs and the Prefect server's home (default: a temp folder)")
    ap.add_argument("--corpus", type=Path, help="an existing `egolake synth --dataset all` corpus instead of a new one")
    ap.add_argument("--repeats", type=int, default=1,
                    help="rounds of the three runs, each round in another order; the best wall time is shown "
                         "(default %(default)s)")
    ap.add_argument("--keep", action="store_true", help="keep the work folder (a temporary one is removed)")
    args = ap.parse_args()

    work = args.workdir or Path(tempfile.mkdtemp(prefix="ingest-scaleout-"))
    work.mkdir(parents=True, exist_ok=True)
    env = child_env(work / "prefect-home")
    corpus = args.corpus or work / "corpus"
    try:
        if args.corpus is None:
            began = time.perf_counter()
            cmd = [str(BIN / "egolake"), "synth", "--dataset", "all", "--out", str(corpus), "--clips",
                   str(args.clips), "--seed", str(args.seed), *SYNTH]
            print(f"$ {' '.join(cmd)}", flush=True)
            if subprocess.run(cmd, cwd=REPO, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL).returncode:
                raise BenchError("egolake synth failed")
            print(f"corpus: {args.clips} clips per dataset, {time.perf_counter() - began:.0f} s to generate "
                  "(not in the figures)", flush=True)
        return run_all(args, work, corpus, env)
    except BenchError as exc:
        print(f"FAILED: {exc}", file=sys.stderr)
        return 1
    finally:
        if args.workdir is None and not args.keep:
            shutil.rmtree(work, ignore_errors=True)
        else:
            print(f"(work folder kept: {work})")


CONFIGS = {"dask 1 worker": 1, "dask 2 workers": 2, "threads:1": 0}  # name -> Dask workers (0: no cluster)


def run_one(name: str, workers: int, lake: Path, log: Path, args, work: Path, corpus: Path,
            env: dict[str, str]) -> dict:
    """One timed ingest into a fresh `lake`: on a fresh cluster of `workers` processes, or with threads:1."""
    if not workers:
        single = {k: str(v) for k, v in dask.config.get("distributed.nanny.pre-spawn-environ").items()}
        cmd, wall = ingest(lake, corpus, "threads:1", args.shards, {**env, **single}, log)
        print(f"\n{name} (no cluster; with the environment Dask gives its workers: "
              f"{' '.join(f'{k}={v}' for k, v in single.items())})\n$ {' '.join(cmd)}\n  {wall:.1f} s", flush=True)
        return {"lake": lake, "cmd": cmd, "wall": wall}
    cluster = Cluster(workers, env, work)
    try:
        began = time.perf_counter()
        addresses = cluster.start()
        print(f"\n{name}: scheduler {cluster.address}, workers {', '.join(addresses)} "
              f"({time.perf_counter() - began:.0f} s to start; not in the figures)", flush=True)
        cmd, wall = ingest(lake, corpus, f"dask://127.0.0.1:{cluster.port}", args.shards, env, log,
                           watch=cluster.check_alive)
        cluster.check_alive()
        if (after := cluster.workers()) != addresses:
            raise BenchError(f"{name}: the workers changed during the run ({addresses} -> {after}): one died\n"
                             f"{cluster.log_tails()}")
    finally:
        cluster.stop()
    print(f"$ {' '.join(cmd)}\n  {wall:.1f} s", flush=True)
    return {"lake": lake, "cmd": cmd, "wall": wall}


def run_all(args, work: Path, corpus: Path, env: dict[str, str]) -> int:
    server, startup = start_server(work / "prefect-home")  # exports PREFECT_API_URL
    env["PREFECT_API_URL"] = os.environ["PREFECT_API_URL"]
    print(f"prefect server start: {startup:.0f} s to healthy ({env['PREFECT_API_URL']}; not in the figures)",
          flush=True)
    runs: dict[str, list[dict]] = {name: [] for name in CONFIGS}
    names = list(CONFIGS)
    try:
        # the first ingest after the server's start ran its first units at a third of the speed in every trial
        _, wall = ingest(work / "lake-warmup", corpus, "threads:1", args.shards, env, work / "ingest-warmup.log")
        shutil.rmtree(work / "lake-warmup")
        print(f"warm-up ingest (threads:1): {wall:.1f} s (not in the figures)", flush=True)
        for r in range(args.repeats):
            for name in names[r % len(names):] + names[:r % len(names)]:  # each round starts with another run
                slug = name.replace(" ", "-").replace(":", "")
                runs[name].append(run_one(name, CONFIGS[name], work / f"lake-{slug}-{r + 1}",
                                          work / f"ingest-{slug}-{r + 1}.log", args, work, corpus, env))
    finally:
        os.killpg(server.pid, signal.SIGTERM)  # its own session: the CLI and its uvicorn
        try:
            server.wait(timeout=30)
        except subprocess.TimeoutExpired:
            os.killpg(server.pid, signal.SIGKILL)
            server.wait(timeout=30)

    rows = {f"{name} #{i + 1}": lake_rows(run["lake"]) for name, rs in runs.items() for i, run in enumerate(rs)}
    base_name = "threads:1 #1"
    base = rows[base_name]
    clips, ok = len(base["clips"]), sum(t["status"] == "ok" for t in base["trajectories"])
    print(f"\ncorpus: {clips} clips ({ok} trajectories extracted), {args.shards} shards per dataset; "
          f"{os.cpu_count()} CPUs, load average {os.getloadavg()[0]:.1f} at the end")
    print(f"{'run':16} {'wall s':>7} {'clips/min':>9} {'units':>5} {'extract span s':>14} {'unit-s':>7}  "
          f"units per process{'  (best of ' + str(args.repeats) + ': walls)' if args.repeats > 1 else ''}")
    best = {}
    for name, rs in runs.items():
        b = best[name] = {**min(rs, key=lambda run: run["wall"])}
        b.update(extraction(b["lake"]))
        walls = "  (" + ", ".join(f"{run['wall']:.1f}" for run in rs) + ")" if args.repeats > 1 else ""
        print(f"{name:16} {b['wall']:7.1f} {60 * clips / b['wall']:9.1f} {b['units']:5d} {b['span']:14.1f} "
              f"{b['busy']:7.1f}  {' + '.join(map(str, b['processes']))}{walls}")
    one, two = best["dask 1 worker"], best["dask 2 workers"]
    print(f"speedup 2 workers / 1: {one['wall'] / two['wall']:.2f}x wall, {one['span'] / two['span']:.2f}x extraction "
          f"span; 2 workers / threads:1: {best['threads:1']['wall'] / two['wall']:.2f}x wall")

    base_digest = digest(base)
    found = {name: differences(base_digest, digest(r)) for name, r in rows.items() if name != base_name}
    counts = ", ".join(f"{t} {len(v)}" for t, v in base.items())
    if any(found.values()):
        for name, diffs in found.items():
            if diffs:
                print(f"rows: {name} differs from {base_name} in {len(diffs)} place(s), e.g.\n  "
                      + "\n  ".join(diffs[:10]))
        print("FAILED: the lakes hold different rows", file=sys.stderr)
        return 1
    print(f"rows: equal in all {len(rows)} lakes ({counts})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
