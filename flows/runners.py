"""Task runners as configuration: threads or processes locally, Dask or Ray clusters remotely.

`threads:N` (default `threads:2`), `processes:N`, `dask` or `dask:N` (a local distributed.LocalCluster with N
single-threaded workers), `dask://HOST:PORT` or `tcp://HOST:PORT` (an existing Dask scheduler), `ray` (a local Ray)
or `ray://HOST:PORT` (a Ray cluster).

Run a flow inside `shared_api(spec)`: the tasks that a runner runs in other processes then report to the flow's own
Prefect server.
"""
from __future__ import annotations

from contextlib import contextmanager

from egolake.errors import EgolakeError


def task_runner(spec: str = "threads:2"):
    kind, _, arg = spec.partition(":")
    if kind == "threads":
        from prefect.task_runners import ThreadPoolTaskRunner

        return ThreadPoolTaskRunner(max_workers=int(arg or 2))  # Prefect's default is unbounded
    if kind == "processes":
        from prefect.task_runners import ProcessPoolTaskRunner

        return ProcessPoolTaskRunner(max_workers=int(arg or 2))
    if kind == "dask" and not arg.startswith("//"):
        from prefect_dask import DaskTaskRunner

        return DaskTaskRunner(cluster_class="distributed.LocalCluster",
                              cluster_kwargs={"n_workers": int(arg or 2), "threads_per_worker": 1,
                                              "processes": True, "dashboard_address": None})
    if kind in ("dask", "tcp"):
        from prefect_dask import DaskTaskRunner

        return DaskTaskRunner(address=_cluster_address(spec))
    if kind == "ray":
        try:
            from prefect_ray import RayTaskRunner
        except ImportError as exc:
            raise EgolakeError("the ray runner needs prefect-ray: pip install prefect-ray") from exc
        return RayTaskRunner(address=spec if arg else None)
    raise EgolakeError(f"unknown task runner {spec!r}: use threads:N, processes:N, dask[:N], dask://HOST:PORT or ray")


def _cluster_address(spec: str) -> str | None:
    """The scheduler of an existing Dask cluster (`dask://HOST:PORT`, `tcp://HOST:PORT`), else None."""
    kind, _, arg = spec.partition(":")
    return f"tcp:{arg}" if kind in ("dask", "tcp") and arg.startswith("//") else None


def check_api(spec: str) -> None:
    """Refuse an existing Dask cluster without a Prefect server named in PREFECT_API_URL.

    Its workers outlive the flow run, and each keeps the Prefect server its first task reported to: without
    PREFECT_API_URL that would be a temporary server the worker starts itself, on the database of the egolake process
    that sent the task (the Prefect settings travel with every task), deleted when that process exits; the task
    runs of every later flow run on that worker would go nowhere."""
    from prefect.settings import PREFECT_API_URL

    if _cluster_address(spec) and not PREFECT_API_URL.value():
        raise EgolakeError(f"--runner {spec}: an existing Dask cluster needs a Prefect server that outlives this run "
                           "and that its workers reach: start one (`prefect server start`) and set PREFECT_API_URL "
                           "(e.g. http://HOST:4200/api) here (docs/deploy.md)")


@contextmanager
def shared_api(spec: str):
    """Run the flow inside this, so that the tasks of `spec`'s runner report to the flow's own Prefect server.

    Without PREFECT_API_URL Prefect starts a temporary server in each process that needs one: each process of
    `processes:N` or of the local cluster of `dask:N` would start its own (seconds per process, its task runs out of
    the flow run's sight). Those runners ship the flow's settings with every task, so the temporary server is started
    here, before the flow, and named in them. An existing cluster needs PREFECT_API_URL (check_api)."""
    from prefect.settings import PREFECT_API_URL, PREFECT_SERVER_EPHEMERAL_ENABLED, temporary_settings

    check_api(spec)
    if (spec.partition(":")[0] not in ("processes", "dask") or PREFECT_API_URL.value()
            or not PREFECT_SERVER_EPHEMERAL_ENABLED.value()):
        yield
        return
    from prefect.server.api.server import SubprocessASGIServer

    server = SubprocessASGIServer()  # the one Prefect's client would start in this process, stopped at exit
    server.start()
    with temporary_settings(updates={PREFECT_API_URL: server.api_url}):
        yield
