"""The `egolake` command. Each subcommand lives in egolake/commands/<name>.py and exposes `register(subparsers)`;
heavy libraries are imported inside the command so that `egolake --help` stays fast."""
from __future__ import annotations

import argparse
import atexit
import importlib
import os
import shutil
import sys
import tempfile

from egolake.errors import EgolakeError

# one module per subcommand group, in help order
COMMAND_MODULES = ("demo", "synth", "ingest", "curate", "evaluate", "merge", "train", "compare", "sql", "export",
                   "show", "gc", "check_source", "sources", "vlm")


def default_lake() -> str:
    return os.environ.get("EGOLAKE_LAKE", "./lake")


def add_lake_option(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--lake", default=default_lake(), help="lake root URL: a folder or s3://bucket/prefix (env EGOLAKE_LAKE; default ./lake)"
    )


PRIVATE_PREFECT_DB = "EGOLAKE_PREFECT_PRIVATE_DB"  # the URL egolake chose, so a child egolake makes its own


def use_private_prefect_db() -> str | None:
    """Give this process its own Prefect database, in a temporary folder removed at exit, when it would start an
    ephemeral server: otherwise every concurrent egolake shares (and locks) one SQLite file, $PREFECT_HOME/prefect.db.
    Not when a server is named (PREFECT_API_URL) or the user chose the database (PREFECT_HOME, PREFECT_*_DATABASE_*
    in the environment), nor once prefect is imported (its settings are read then). The lake's `runs` table is
    egolake's record of runs, so the ephemeral history lost at exit is no loss. Returns the folder, or None."""
    env = os.environ
    inherited = env.get(PRIVATE_PREFECT_DB)
    user_db = any(k.startswith(("PREFECT_API_DATABASE_", "PREFECT_SERVER_DATABASE_")) and v != inherited
                  for k, v in env.items())
    if "prefect" in sys.modules or env.get("PREFECT_API_URL") or "PREFECT_HOME" in env or user_db:
        return None
    folder = tempfile.mkdtemp(prefix="egolake-prefect-")
    atexit.register(shutil.rmtree, folder, ignore_errors=True)  # runs after Prefect's own atexit stops the server
    env["PREFECT_SERVER_DATABASE_CONNECTION_URL"] = env[PRIVATE_PREFECT_DB] = f"sqlite+aiosqlite:///{folder}/prefect.db"
    env["PREFECT_SERVER_MEMO_STORE_PATH"] = os.path.join(folder, "memo_store.toml")  # nothing written to ~/.prefect
    return folder


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="egolake", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for name in COMMAND_MODULES:
        importlib.import_module(f"egolake.commands.{name}").register(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    os.environ.setdefault("PREFECT_SERVER_ANALYTICS_ENABLED", "false")
    os.environ.setdefault("DO_NOT_TRACK", "1")
    # Prefect's default 20 s to start its ephemeral server is missed on a loaded machine (seen with 2 cores busy)
    os.environ.setdefault("PREFECT_SERVER_EPHEMERAL_STARTUP_TIMEOUT_SECONDS", "180")
    os.environ.setdefault("MUJOCO_GL", "egl")  # offscreen rendering without a display (synth, evaluate)
    use_private_prefect_db()
    args = build_parser().parse_args(argv)
    try:
        code = args.func(args)
    except EgolakeError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130
    return int(code or 0)


if __name__ == "__main__":
    sys.exit(main())
