"""The real Prefect stack of deploy/ for tests: `prefect server start` on loopback (SQLite in a temporary
PREFECT_HOME) through deploy/server.sh, every deployment of deploy/prefect.yaml through deploy/deploy.sh, a process
worker through deploy/worker.sh; and waiting on flow runs through the API."""
from __future__ import annotations

import asyncio
import os
import shutil
import signal
import socket
import subprocess
import time
import urllib.request
from contextlib import contextmanager
from datetime import datetime, timezone
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def start(script: str, env: dict, log: Path) -> subprocess.Popen:
    out = open(log, "w")
    return subprocess.Popen(["bash", str(REPO / "deploy" / script)], cwd=REPO, env=env, stdout=out,
                            stderr=subprocess.STDOUT, start_new_session=True)


def stop(proc: subprocess.Popen | None) -> None:
    if proc is None or proc.poll() is not None:
        return
    os.killpg(proc.pid, signal.SIGTERM)  # its own session: the script's prefect and every flow-run subprocess
    try:
        proc.wait(timeout=20)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait(timeout=10)


def wait_healthy(url: str, server: subprocess.Popen, log: Path, timeout: float = 120) -> None:
    deadline = time.time() + timeout
    while time.time() < deadline:
        assert server.poll() is None, f"prefect server exited:\n{log.read_text()[-3000:]}"
        try:
            with urllib.request.urlopen(f"{url}/health", timeout=2) as r:
                if r.status == 200:
                    return
        except OSError:
            pass
        time.sleep(0.5)
    raise AssertionError(f"no /api/health after {timeout} s:\n{log.read_text()[-3000:]}")


def copy_sources(corpus: Path, tmp_path: Path, names=("hdepic", "nymeria")) -> dict[str, str]:
    """A private copy of some datasets of the small corpus (a flow run may write beside them), by name."""
    sources = {}
    for name in names:
        shutil.copytree(corpus / name, tmp_path / "corpus" / name)
        sources[name] = str(tmp_path / "corpus" / name)
    return sources


def quiet_timezone() -> str:
    """An IANA zone where it is now about 14:00, so that the nightly schedule (02:00, deploy/prefect.yaml) is 12
    hours away and cannot start an ingest of its own in a test's stack (in UTC one did, in a suite run at 02:00)."""
    offset = (14 - datetime.now(timezone.utc).hour + 12) % 24 - 12  # hours east of UTC, -12 .. 11
    return "Etc/GMT" + (f"{-offset:+d}" if offset else "")  # the Etc zones' sign is inverted: Etc/GMT+5 is UTC-5


def stack_env(tmp_path: Path, **extra: str) -> dict:
    """The deploy scripts' environment: a fresh port and PREFECT_HOME, the lake, corpus and folders under
    tmp_path, the nightly schedule in `quiet_timezone`, a worker that polls every second; `extra` adds or
    overrides."""
    port = free_port()
    env = {k: v for k, v in os.environ.items() if not k.startswith("PREFECT_")}  # not the session's test server
    env.update(PREFECT_HOME=str(tmp_path / "prefect-home"), PREFECT_API_URL=f"http://127.0.0.1:{port}/api",
               EGOLAKE_PREFECT_PORT=str(port), EGOLAKE_PREFECT_UI="false", EGOLAKE_LAKE=str(tmp_path / "lake"),
               EGOLAKE_CORPUS=str(tmp_path / "corpus"), EGOLAKE_EXPORT=str(tmp_path / "export"),
               EGOLAKE_COMPARE=str(tmp_path / "compare"), EGOLAKE_TIMEZONE=quiet_timezone(),
               PREFECT_WORKER_QUERY_SECONDS="1", PREFECT_WORKER_PREFETCH_SECONDS="5",
               PREFECT_SERVER_ANALYTICS_ENABLED="false", DO_NOT_TRACK="1")
    env.update(extra)
    return env


@contextmanager
def prefect_stack(tmp_path: Path, env: dict, before_worker=None):
    """Server, deployments, then (after `before_worker(api)`, e.g. to edit a deployment) the worker; yields the API
    URL and the log files to show when something fails. Everything is stopped on exit."""
    api = env["PREFECT_API_URL"]
    server_log, worker_log = tmp_path / "server.log", tmp_path / "worker.log"
    server = worker = None
    try:
        server = start("server.sh", env, server_log)
        wait_healthy(api, server, server_log)
        deployed = subprocess.run(["bash", str(REPO / "deploy" / "deploy.sh")], cwd=REPO, env=env,
                                  capture_output=True, text=True, timeout=300)
        assert deployed.returncode == 0, deployed.stdout[-3000:] + deployed.stderr[-3000:]
        if before_worker:
            before_worker(api)
        worker = start("worker.sh", env, worker_log)
        yield api, [worker_log, server_log]
    finally:
        stop(worker)
        stop(server)


def log_tail(logs: list[Path], chars: int = 4000) -> str:
    return "\n".join(f"--- {p.name}\n{p.read_text()[-chars:]}" for p in logs if p.exists())


async def wait_final(client, run_id, timeout: float, logs: list[Path]):
    """The flow run once its state is final; fails the test with the logs' tails after `timeout` seconds."""
    deadline = time.time() + timeout
    while True:
        run = await client.read_flow_run(run_id)
        if run.state.is_final():
            return run
        assert time.time() < deadline, f"flow run {run.name} still {run.state.name} after {timeout} s\n" \
                                       f"{log_tail(logs)}"
        await asyncio.sleep(1)
