#!/usr/bin/env bash
# Start a Prefect server (API + UI) in the foreground.
#   SQLite (default): one machine; the database is $PREFECT_HOME/prefect.db (PREFECT_HOME defaults to ~/.prefect).
#   Postgres (production, many workers): export PREFECT_API_DATABASE_CONNECTION_URL=
#       postgresql+asyncpg://USER:PASSWORD@HOST:5432/prefect
# Environment: EGOLAKE_PREFECT_HOST (default 127.0.0.1; 0.0.0.0 to serve other machines), EGOLAKE_PREFECT_PORT
# (default 4200), EGOLAKE_PREFECT_UI=false to run the API alone. Analytics are off.
# Then, in the shells of workers and deploys: export PREFECT_API_URL=http://HOST:PORT/api
set -euo pipefail
source "$(dirname "$0")/_env.sh"
host=${EGOLAKE_PREFECT_HOST:-127.0.0.1}
port=${EGOLAKE_PREFECT_PORT:-4200}
if [ -n "${PREFECT_API_DATABASE_CONNECTION_URL:-}" ]; then
  echo "egolake: Prefect server on Postgres (${PREFECT_API_DATABASE_CONNECTION_URL%%://*}://...)" >&2
else
  echo "egolake: Prefect server on SQLite in ${PREFECT_HOME:-$HOME/.prefect} (one machine; use Postgres for production)" >&2
fi
ui=--ui
[ "${EGOLAKE_PREFECT_UI:-true}" = "false" ] && ui=--no-ui
exec "$PREFECT" server start --host "$host" --port "$port" --analytics-off "$ui"
