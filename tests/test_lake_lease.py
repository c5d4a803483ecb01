"""Concurrent writers of one lake: a lease per commit unit (one process works on a unit at a time, a dead holder's
lease is taken over) and attempt numbers claimed exclusively (unique per shard across processes)."""
import json
import shutil
import signal
import socket
import subprocess
import sys
import textwrap
import threading
import time
from collections import Counter
from datetime import datetime, timedelta, timezone
from pathlib import Path

import pytest

import sample_rows
from egolake.errors import LakeError
from egolake.lake import LEASES_DIR, Lake

WRITERS = textwrap.dedent(
    """
    import sys
    sys.path.insert(0, TESTS)  # tests/: sample_rows
    import sample_rows
    from egolake.lake import Lake
    lake, name = Lake(sys.argv[1]), sys.argv[2]
    for i in range(6):  # every process writes other parts of the same shard: only the numbering is shared
        with lake.attempt(stage="curate", dataset="ego4d", shard=0, part=f"{name}{i}", run_id=name) as att:
            att.write("episodes", sample_rows.episodes(2, dataset="ego4d", seed=i, start=10 * i))
    """
).replace("TESTS", repr(str(Path(__file__).parent)))

HOLDER = textwrap.dedent(
    """
    import sys, time
    from egolake.lake import Lake
    lease = Lake(sys.argv[1]).lease("extract", "ego4d", 0, "p1", run_id="holder")
    print("held", flush=True)
    time.sleep(float(sys.argv[2]))
    lease.release()
    print("released", flush=True)
    """
)


def _lease_files(lake: Lake) -> list[str]:
    folder = Path(lake.root) / LEASES_DIR
    return sorted(p.name for p in folder.iterdir()) if folder.exists() else []


def test_attempt_numbers_are_unique_across_concurrent_processes(tmp_path):
    root = str(tmp_path / "lake")
    Lake(root)
    procs = [subprocess.Popen([sys.executable, "-c", WRITERS, root, name]) for name in ("x", "y", "z")]
    assert [p.wait(timeout=120) for p in procs] == [0, 0, 0]
    lake = Lake(root)
    numbers = sorted(m["attempt"] for m in lake.manifests("curate"))
    assert numbers == list(range(1, 19)), "18 attempts of one shard, each with its own number"
    assert not list((Path(root) / "_ledger" / "attempts").rglob("*.claim")), "claims are removed once published"
    assert _lease_files(lake) == [], "every lease was released"
    assert lake.read_table("episodes").num_rows == 36


def test_a_live_holder_makes_the_second_writer_wait(tmp_path):
    root = str(tmp_path / "lake")
    lake = Lake(root)
    holder = subprocess.Popen([sys.executable, "-c", HOLDER, root, "2"], stdout=subprocess.PIPE, text=True)
    assert holder.stdout.readline().strip() == "held"
    t0 = time.monotonic()
    with lake.attempt(stage="extract", dataset="ego4d", shard=0, part="p1", run_id="second") as att:
        waited = time.monotonic() - t0
        assert holder.stdout.readline().strip() == "released", "the attempt began only once the holder let go"
        att.write("clips", sample_rows.clips(3, dataset="ego4d", seed=0, shard=0))
    assert holder.wait(timeout=30) == 0
    assert waited > 1.0
    assert [m["attempt"] for m in lake.manifests("extract")] == [1]
    assert _lease_files(lake) == []


def test_the_lease_of_a_killed_holder_is_taken_over(tmp_path):
    root = str(tmp_path / "lake")
    lake = Lake(root)
    holder = subprocess.Popen([sys.executable, "-c", HOLDER, root, "600"], stdout=subprocess.PIPE, text=True)
    assert holder.stdout.readline().strip() == "held"
    holder.send_signal(signal.SIGKILL)
    holder.wait(timeout=30)
    (stale,) = _lease_files(lake)
    assert stale == "extract~ego4d~0~p1~g000001.json"
    assert json.loads((Path(root) / LEASES_DIR / stale).read_text())["run_id"] == "holder"
    t0 = time.monotonic()
    with lake.lease("extract", "ego4d", 0, "p1", run_id="taker") as lease:
        assert time.monotonic() - t0 < 5, "a dead pid frees the lease at once"
        assert lease.generation == 2
        assert _lease_files(lake) == [stale, "extract~ego4d~0~p1~g000002.json"]
    assert _lease_files(lake) == [], "the taker removes the dead holder's lease with its own"


def _remote_lease(lake: Lake, expires_in_s: float) -> Path:
    path = Path(lake.root) / LEASES_DIR / "curate~nymeria~2~0~g000001.json"
    path.parent.mkdir(parents=True, exist_ok=True)
    expires = datetime.now(timezone.utc) + timedelta(seconds=expires_in_s)
    path.write_text(json.dumps({"host": f"not-{socket.gethostname()}", "pid": 1, "run_id": "remote",
                                "expires_at": expires.isoformat()}))
    return path


def test_a_lease_of_another_host_is_waited_for_until_it_expires(tmp_path):
    lake = Lake(tmp_path / "lake")
    path = _remote_lease(lake, expires_in_s=600)
    got = []
    waiter = threading.Thread(target=lambda: got.append(lake.lease("curate", "nymeria", 2, poll_s=0.05)))
    waiter.start()
    waiter.join(timeout=1.5)
    assert waiter.is_alive() and not got, "a renewed lease on another host is respected"
    _remote_lease(lake, expires_in_s=-1)  # the other host stopped renewing it
    waiter.join(timeout=10)
    (lease,) = got
    assert lease.generation == 2
    lease.release()
    assert not path.exists()


def test_an_attempt_whose_lease_was_taken_over_does_not_commit(tmp_path):
    lake = Lake(tmp_path / "lake")
    with pytest.raises(LakeError, match=r"lease on extract~ego4d~0~0 lost to host elsewhere pid 7 .*not committing"):
        with lake.attempt(stage="extract", dataset="ego4d", shard=0, run_id="slow") as att:
            att.write("clips", sample_rows.clips(3, dataset="ego4d", seed=0, shard=0))
            taker = Path(lake.root) / LEASES_DIR / "extract~ego4d~0~0~g000002.json"  # what a takeover writes
            taker.write_text(json.dumps({"host": "elsewhere", "pid": 7}))
    (manifest,) = lake.manifests()
    assert (manifest["status"], manifest["files"]) == ("failed", [])
    assert lake.read_table("clips").num_rows == 0
    assert not list((Path(lake.root) / "bronze").rglob("*.parquet")), "its data files are removed"


# ---------------------------------------------------------------- two real ingest processes

def _ingest(lake_url: str, sources: dict[str, str]) -> subprocess.Popen:
    args = [sys.executable, "-m", "egolake.cli", "ingest", "--lake", lake_url, "--shards", "2",
            "--camera-motion", "slam", *[a for name, root in sources.items() for a in ("--source", f"{name}={root}")]]
    return subprocess.Popen(args, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)


def _units(sources: dict[str, str], scratch: Path):
    """The extract units an ingest of `sources` into an empty lake plans (planned on a scratch lake)."""
    from tasks.adapters import list_candidates
    from tasks.ingest.plan import plan_units

    units = []
    for name, root in sources.items():
        videos = {v: s.fingerprint for v, s in list_candidates(name, root).videos.items()}
        units += plan_units(Lake(scratch), name, videos, 2)
    return units


def test_two_concurrent_ingests_do_each_unit_once(prefect_api, small_corpus, tmp_path):
    sources = {}
    for name in ("hdepic", "nymeria"):
        shutil.copytree(small_corpus / name, tmp_path / "src" / name)
        sources[name] = str(tmp_path / "src" / name)
    lake_url = str(tmp_path / "lake")
    lake = Lake(lake_url)
    units = _units(sources, tmp_path / "scratch")
    assert len(units) >= 2
    # a stalled worker holds every unit, so that both runs plan all of them and then meet at the leases
    held = [lake.lease("extract", u.dataset, u.shard, u.part, run_id="stalled") for u in units]
    procs = [_ingest(lake_url, sources) for _ in range(2)]
    deadline = time.time() + 300
    while len([m for m in lake.manifests("plan") if m["status"] == "succeeded"]) < 2 * len(sources):
        assert time.time() < deadline and all(p.poll() is None for p in procs), "both runs plan every dataset"
        time.sleep(0.5)
    time.sleep(2)
    for lease in held:
        lease.release()
    outputs = [p.communicate(timeout=600)[0] for p in procs]
    assert [p.returncode for p in procs] == [0, 0], outputs

    extract = lake.manifests("extract")
    assert sorted((m["dataset"], m["shard"], m["part"]) for m in extract) == sorted(
        (u.dataset, u.shard, u.part) for u in units), "every unit extracted once, by one of the two runs"
    assert all(m["status"] == "succeeded" for m in extract)
    assert len({m["run_id"] for m in lake.manifests("plan")}) == 2
    for stage in ("extract", "curate", "normstats"):
        per_unit = Counter((m["dataset"], m["shard"], m["part"]) for m in lake.manifests(stage))
        assert set(per_unit.values()) == {1}, f"{stage}: one attempt per unit, {per_unit}"
    numbers = Counter((m["stage"], m["dataset"], m["shard"], m["attempt"]) for m in lake.manifests())
    assert set(numbers.values()) == {1}, "attempt numbers are unique per shard"
    clips = lake.read_table("clips").column("clip_id").to_pylist()
    assert len(clips) == len(set(clips)) == lake.read_table("episodes").num_rows > 0
    assert sum(int(out.split(" units, ")[1].split(" clips")[0]) for out in
               (line for o in outputs for line in o.splitlines() if line.startswith("run "))) == len(clips)

    from egolake import catalog

    with catalog.connect(lake) as con:
        latest = con.execute("SELECT stage, dataset, shard, part, count(*) FROM shards WHERE latest "
                             "GROUP BY ALL HAVING count(*) > 1").fetchall()
    assert latest == [], "one latest row per unit in `egolake shards`"
    assert _lease_files(lake) == []
    assert [r["status"] for r in lake.runs().to_pylist()] == ["succeeded", "succeeded"]
