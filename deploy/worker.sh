#!/usr/bin/env bash
# Start a process worker on this machine for the "egolake" work pool (created if missing). Flow runs execute as
# subprocesses in this checkout, with this checkout's .venv.
# Environment: PREFECT_API_URL (default: the active profile's, else http://127.0.0.1:4200/api), EGOLAKE_POOL
# (default egolake), EGOLAKE_WORKER_LIMIT (concurrent flow runs on this worker, default 2), EGOLAKE_WORKER_NAME.
set -euo pipefail
source "$(dirname "$0")/_env.sh"
require_api
ensure_pool
args=(--pool "$EGOLAKE_POOL" --type process --limit "${EGOLAKE_WORKER_LIMIT:-2}")
[ -n "${EGOLAKE_WORKER_NAME:-}" ] && args+=(--name "$EGOLAKE_WORKER_NAME")
cd "$EGOLAKE_CHECKOUT"
exec "$PREFECT" worker start "${args[@]}"
