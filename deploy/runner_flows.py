"""Deployment entrypoints whose task runner is configuration: EGOLAKE_RUNNER takes the spec of
`egolake ingest --runner` (flows/runners.py: threads:N, processes:N, dask[:N], dask://HOST:PORT, ray, ray://HOST:PORT)
in the flow-run's environment, e.g. a deployment's `work_pool.job_variables.env`. Unset: threads:2.

The flows in flows/ carry no task runner of their own (a deployment of flows/ingest.py:ingest runs its tasks in
Prefect's thread pool, bounded by PREFECT_TASKS_RUNNER_THREAD_POOL_MAX_WORKERS); point a deployment's entrypoint
here instead (deploy/runner_flows.py:ingest) to run it on processes, a Dask cluster or Ray. See docs/deploy.md.
"""
from __future__ import annotations

import os

from flows.curate import curate as _curate
from flows.ingest import ingest as _ingest
from flows.rerun_failed import rerun_failed as _rerun_failed
from flows.runners import task_runner

RUNNER = os.environ.get("EGOLAKE_RUNNER", "threads:2")

ingest = _ingest.with_options(task_runner=task_runner(RUNNER))
rerun_failed = _rerun_failed.with_options(task_runner=task_runner(RUNNER))
curate = _curate.with_options(task_runner=task_runner(RUNNER))
