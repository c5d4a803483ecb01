"""The ingest and rerun-failed flows on a real (temporary) Prefect server: faults, reruns, increments,
concurrency, a killed worker, and the Dask task runners (a local cluster and an existing one)."""
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from egolake.lake import Lake
from flows.ingest import ingest
from flows.rerun_failed import rerun_failed
from flows.runners import check_api, task_runner

SLAM = {"camera_motion": "slam"}


@pytest.fixture
def sources(small_corpus, tmp_path):
    out = {}
    for name in ("hdepic", "nymeria"):
        shutil.copytree(small_corpus / name, tmp_path / "src" / name)
        out[name] = str(tmp_path / "src" / name)
    return out


def _candidates(sources) -> int:
    from tasks.adapters import list_candidates

    return sum(len(list_candidates(name, root).clips) for name, root in sources.items())


def _run(flow, **params):
    return flow.with_options(task_runner=task_runner("threads:2"))(**params, return_state=True)


def _clip_counts(lake):
    clips = lake.read_table("clips").column("clip_id").to_pylist()
    trajectories = lake.read_table("trajectories").column("clip_id").to_pylist()
    return len(clips), len(set(clips)), len(trajectories), len(set(trajectories))


def _extract_attempts(lake):
    return sorted((m["shard"], m["part"], m["attempt"], m["status"]) for m in lake.manifests("extract"))


def test_ingest_then_unchanged_nightly_rerun_does_no_extraction(prefect_api, sources, tmp_path):
    lake_url = str(tmp_path / "lake")
    state = _run(ingest, lake=lake_url, sources=sources, num_shards=2, extract=SLAM)
    assert state.is_completed(), state.message
    lake = Lake(lake_url)
    n, distinct, t, t_distinct = _clip_counts(lake)
    assert n == distinct == t == t_distinct == _candidates(sources)
    assert lake.read_table("episodes").num_rows == _candidates(sources)
    attempts = _extract_attempts(lake)

    again = _run(ingest, lake=lake_url, sources=sources, num_shards=2, extract=SLAM)
    assert again.is_completed()
    assert again.result()["units"] == 0
    assert _extract_attempts(lake) == attempts, "an unchanged source does no extraction work"
    assert _clip_counts(lake)[0] == _candidates(sources)
    runs = lake.runs().to_pylist()
    assert [r["status"] for r in runs] == ["succeeded", "succeeded"]


def test_corrupt_input_fails_its_shard_only_and_rerun_failed_repairs_it(prefect_api, sources, tmp_path):
    import pyarrow.parquet  # noqa: F401  (imported before truncating files below)

    video = sorted((tmp_path / "src" / "hdepic" / "Videos").rglob("*.mp4"))[0]
    backup = video.read_bytes()
    video.write_bytes(backup[:2000])  # truncated mid-file
    lake_url = str(tmp_path / "lake")
    state = _run(ingest, lake=lake_url, sources=sources, num_shards=2, extract=SLAM)
    assert state.is_failed()
    lake = Lake(lake_url)
    failed = [m for m in lake.latest_attempts("extract").values() if m["status"] == "failed"]
    assert len(failed) == 1 and failed[0]["dataset"] == "hdepic"
    assert str(video) in failed[0]["error_message"] and failed[0]["error_type"] == "InputError"
    assert _clip_counts(lake)[0] == _candidates({"nymeria": sources["nymeria"]}), "every other shard committed"
    assert lake.runs().to_pylist()[0]["status"] == "failed"

    video.write_bytes(backup)
    before = _extract_attempts(lake)
    state = _run(rerun_failed, lake=lake_url, extract=SLAM)
    assert state.is_completed(), state.message
    after = _extract_attempts(lake)
    new = sorted(set(after) - set(before))
    assert len(new) == 1 and new[0][3] == "succeeded" and (new[0][0], new[0][1]) == (failed[0]["shard"], failed[0]["part"])
    n, distinct, t, t_distinct = _clip_counts(lake)
    assert n == distinct == t == t_distinct == _candidates(sources)
    assert lake.read_table("episodes").num_rows == _candidates(sources)


@pytest.fixture
def dask_cluster(tmp_path):
    """A real `dask scheduler` and one `dask worker`, separate processes as on a cluster (this checkout's Python, its
    root as cwd and first on PYTHONPATH; the Prefect server from PREFECT_API_URL); the scheduler's port."""
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    root = Path(__file__).resolve().parents[1]
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(filter(None, (str(root), os.environ.get("PYTHONPATH"))))}
    dask = str(Path(sys.executable).with_name("dask"))
    procs = []
    try:
        for args in (["scheduler", "--host", "127.0.0.1", "--port", str(port), "--no-dashboard",
                      "--dashboard-address", "127.0.0.1:0"],
                     ["worker", f"tcp://127.0.0.1:{port}", "--nthreads", "1", "--nworkers", "1", "--no-dashboard"]):
            procs.append(subprocess.Popen([dask, *args], cwd=root, env=env, stdout=subprocess.DEVNULL,
                                          stderr=subprocess.DEVNULL, start_new_session=True))
        from distributed import Client

        deadline = time.time() + 120
        while True:
            try:
                with Client(f"tcp://127.0.0.1:{port}", timeout=10) as client:
                    client.wait_for_workers(1, timeout=10)
                break
            except (OSError, TimeoutError):
                assert time.time() < deadline and all(p.poll() is None for p in procs), "the cluster did not start"
                time.sleep(0.5)
        yield port
    finally:
        for p in reversed(procs):  # each in its own session: the worker's nanny and its process together
            if p.poll() is None:
                os.killpg(p.pid, signal.SIGTERM)
        for p in procs:
            try:
                p.wait(timeout=30)
            except subprocess.TimeoutExpired:
                os.killpg(p.pid, signal.SIGKILL)
                p.wait()


def test_dask_runners_give_the_same_rows(prefect_api, sources, tmp_path, dask_cluster):
    """A local cluster (dask:2) and an existing one (dask://, workers in processes of their own) commit the rows
    of the thread pool."""
    rows = {}
    for runner in ("threads:2", "dask:2", f"dask://127.0.0.1:{dask_cluster}"):
        lake_url = str(tmp_path / runner.replace(":", "-").replace("/", ""))
        state = ingest.with_options(task_runner=task_runner(runner))(
            lake=lake_url, sources=sources, num_shards=2, extract=SLAM, return_state=True)
        assert state.is_completed(), state.message
        table = Lake(lake_url).read_table("trajectories").sort_by("clip_id")
        rows[runner] = table.drop_columns(["diagnostics"]).to_pylist()
    assert rows["threads:2"] == rows["dask:2"] == rows[f"dask://127.0.0.1:{dask_cluster}"]


def test_an_existing_dask_cluster_without_a_prefect_server_is_refused(tmp_path, capsys):
    """Its workers outlive the run and keep the first Prefect server they report to: without PREFECT_API_URL that was
    one each worker started on the database of the egolake that sent the task, deleted when that egolake exited, so
    the task runs of every later run on the cluster went nowhere (flows/runners.py: check_api)."""
    from prefect.settings import PREFECT_API_URL, temporary_settings

    from egolake.cli import main

    args = ["ingest", "--lake", str(tmp_path / "lake"), "--source", f"hdepic={tmp_path}"]
    with temporary_settings(restore_defaults={PREFECT_API_URL}):
        assert main([*args, "--runner", "dask://127.0.0.1:8786"]) == 2
        err = capsys.readouterr().err
        assert "an existing Dask cluster needs a Prefect server" in err and "PREFECT_API_URL" in err
        assert not (tmp_path / "lake").exists(), "refused before anything ran"
        for runner in ("threads:2", "processes:2", "dask:2"):  # their processes live as long as the run
            check_api(runner)
    with temporary_settings(updates={PREFECT_API_URL: "http://127.0.0.1:4200/api"}):
        check_api("dask://127.0.0.1:8786")


def _ingest_process(lake_url, sources):
    args = [sys.executable, "-m", "egolake.cli", "ingest", "--lake", lake_url, "--shards", "2",
            "--camera-motion", "slam", *[a for name, root in sources.items() for a in ("--source", f"{name}={root}")]]
    return subprocess.Popen(args, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)


def test_two_concurrent_ingests_neither_corrupt_nor_duplicate(prefect_api, sources, tmp_path):
    lake_url = str(tmp_path / "lake")
    procs = [_ingest_process(lake_url, sources) for _ in range(2)]
    outputs = [p.communicate(timeout=600)[0] for p in procs]
    assert all(p.returncode == 0 for p in procs), outputs
    n, distinct, t, t_distinct = _clip_counts(Lake(lake_url))
    assert n == distinct == t == t_distinct == _candidates(sources)


def test_killed_worker_leaves_no_partial_shard_and_next_run_completes(prefect_api, sources, tmp_path):
    lake_url = str(tmp_path / "lake")
    proc = _ingest_process(lake_url, sources)
    lake = Lake(lake_url)
    deadline = time.time() + 300
    while time.time() < deadline and not any(m["status"] == "succeeded" for m in lake.manifests("extract")):
        time.sleep(0.2)
    proc.send_signal(signal.SIGKILL)
    proc.wait(timeout=60)
    committed = lake.committed("extract")
    for m in committed.values():  # every visible unit is whole: its clips and trajectories agree
        tables = {f["table"] for f in m["files"]}
        assert tables == {"clips", "trajectories"}
    partial = _clip_counts(lake)
    assert partial[0] == partial[1] == partial[2]
    state = _run(ingest, lake=lake_url, sources=sources, num_shards=2, extract=SLAM)
    assert state.is_completed(), state.message
    n, distinct, t, t_distinct = _clip_counts(lake)
    assert n == distinct == t == t_distinct == _candidates(sources)
    # what the killed run extracted but never curated is curated by the next run, normalization included
    episodes = lake.read_table("episodes").to_pylist()
    assert len(episodes) == t
    kept_in = {e["dataset"] for e in episodes if e["kept"]}
    assert kept_in and set(lake.read_table("norm_stats").column("dataset").to_pylist()) == kept_in
    assert sorted(r["status"] for r in lake.runs().to_pylist()) == ["abandoned", "succeeded"]
