# Shared by server.sh, worker.sh and deploy.sh (sourced, not run): the checkout, the prefect CLI, no telemetry.
EGOLAKE_CHECKOUT=${EGOLAKE_CHECKOUT:-$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)}
export EGOLAKE_CHECKOUT
if [ -z "${PREFECT:-}" ]; then
  if [ -x "$EGOLAKE_CHECKOUT/.venv/bin/prefect" ]; then PREFECT="$EGOLAKE_CHECKOUT/.venv/bin/prefect"; else PREFECT=prefect; fi
fi
# the flows import egolake, flows and tasks from the checkout: use the interpreter that has them
if [ -x "$EGOLAKE_CHECKOUT/.venv/bin/python" ]; then export PATH="$EGOLAKE_CHECKOUT/.venv/bin:$PATH"; fi
export PREFECT_SERVER_ANALYTICS_ENABLED=false DO_NOT_TRACK=1
EGOLAKE_POOL=${EGOLAKE_POOL:-egolake}

# PREFECT_API_URL from the environment or the active Prefect profile; else the local server of server.sh
require_api() {
  if [ -z "${PREFECT_API_URL:-}" ]; then
    PREFECT_API_URL=$(python -c 'from prefect.settings import PREFECT_API_URL; print(PREFECT_API_URL.value() or "")')
    export PREFECT_API_URL=${PREFECT_API_URL:-http://127.0.0.1:${EGOLAKE_PREFECT_PORT:-4200}/api}
  fi
  echo "egolake: Prefect API at $PREFECT_API_URL" >&2
}

ensure_pool() {
  if ! "$PREFECT" work-pool inspect "$EGOLAKE_POOL" >/dev/null 2>&1; then
    "$PREFECT" work-pool create "$EGOLAKE_POOL" --type process
  fi
}
