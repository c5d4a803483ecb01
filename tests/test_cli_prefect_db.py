"""Without PREFECT_API_URL each egolake process starts an ephemeral Prefect server: it gets a database of its own, in
a temporary folder removed at exit, never the shared $PREFECT_HOME/prefect.db (egolake/cli.py
`use_private_prefect_db`)."""
import os
import shutil
import subprocess
import sys
import textwrap
import time
from pathlib import Path

from egolake.cli import PRIVATE_PREFECT_DB


def _env(tmp_path: Path, **extra: str) -> dict[str, str]:
    """No Prefect server or database of the test session's; HOME and TMPDIR inside tmp_path."""
    env = {k: v for k, v in os.environ.items() if not k.startswith("PREFECT_") and k != PRIVATE_PREFECT_DB}
    for name in ("home", "tmp"):
        (tmp_path / name).mkdir(exist_ok=True)
    env.update(HOME=str(tmp_path / "home"), TMPDIR=str(tmp_path / "tmp"), **extra)
    return env


def test_concurrent_ephemeral_runs_use_their_own_databases(small_corpus, tmp_path):
    """Two concurrent ingests, one through a process pool: the pool's process reports to its run's server and starts
    none of its own (flows/runners.py: shared_api)."""
    source = tmp_path / "src" / "hdepic"
    shutil.copytree(small_corpus / "hdepic", source)
    env = _env(tmp_path)
    procs = [subprocess.Popen([sys.executable, "-m", "egolake.cli", "ingest", "--lake", str(tmp_path / f"lake{i}"),
                               "--shards", "2", "--camera-motion", "slam", "--source", f"hdepic={source}",
                               "--runner", runner],
                              env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
             for i, runner in enumerate(("threads:2", "processes:1"))]
    databases = set()
    deadline = time.time() + 900
    while any(p.poll() is None for p in procs) and time.time() < deadline:
        databases |= {str(db) for db in (tmp_path / "tmp").glob("egolake-prefect-*/prefect.db")}
        time.sleep(0.1)
    outputs = [p.communicate(timeout=60)[0] for p in procs]
    assert [p.returncode for p in procs] == [0, 0], outputs
    assert [out.count("Starting temporary server") for out in outputs] == [1, 1], "each ran on one ephemeral server"
    assert len(databases) == 2, f"one database per process: {databases}"
    assert not (tmp_path / "home" / ".prefect" / "prefect.db").exists(), "the shared database is not used"
    assert not list((tmp_path / "tmp").glob("egolake-prefect-*")), "each process removed its folder at exit"


CHOICE = textwrap.dedent(
    """
    import sys
    from egolake.cli import use_private_prefect_db
    folder = use_private_prefect_db()
    if sys.argv[1] == "import-prefect":  # what Prefect's settings read, once imported
        from prefect.settings import PREFECT_API_DATABASE_CONNECTION_URL, PREFECT_MEMO_STORE_PATH
        assert PREFECT_API_DATABASE_CONNECTION_URL.value() == f"sqlite+aiosqlite:///{folder}/prefect.db"
        assert str(PREFECT_MEMO_STORE_PATH.value()).startswith(folder)
    print(folder or "-")
    """
)


def _choice(tmp_path: Path, mode: str = "", **extra: str) -> str:
    out = subprocess.run([sys.executable, "-c", CHOICE, mode], env=_env(tmp_path, **extra), capture_output=True,
                         text=True, check=True)
    return out.stdout.strip()


def test_a_named_server_or_database_is_left_alone(tmp_path):
    folder = _choice(tmp_path, "import-prefect")
    assert Path(folder).parent == tmp_path / "tmp" and not Path(folder).exists(), "removed at exit"
    assert _choice(tmp_path, PREFECT_API_URL="http://127.0.0.1:4200/api") == "-"
    assert _choice(tmp_path, PREFECT_HOME=str(tmp_path / "prefect-home")) == "-"
    assert _choice(tmp_path, PREFECT_API_DATABASE_CONNECTION_URL="postgresql+asyncpg://u@db/prefect") == "-"
    assert _choice(tmp_path, PREFECT_SERVER_DATABASE_DRIVER="postgresql+asyncpg") == "-"
    # an egolake started by an egolake inherits its URL: it is egolake's choice, so the child makes its own
    parent = "sqlite+aiosqlite:////elsewhere/prefect.db"
    child = _choice(tmp_path, PREFECT_SERVER_DATABASE_CONNECTION_URL=parent, **{PRIVATE_PREFECT_DB: parent})
    assert child != "-" and Path(child).parent == tmp_path / "tmp"
