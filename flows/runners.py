"""Task runners as configuration: threads or processes locally, Dask or Ray clusters remotely.

`threads:N` (default `threads:2`), `processes:N`, `dask` or `dask:N` (a local distributed.LocalCluster with N
single-threaded workers), `dask://HOST:PORT` or `tcp://HOST:PORT` (an existing Dask scheduler), `ray` (a local Ray)
or `ray://HOST:PORT` (a Ray cluster).
"""
from __future__ import annotations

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

        return DaskTaskRunner(address=f"tcp:{arg}" if kind == "dask" else spec)
    if kind == "ray":
        try:
            from prefect_ray import RayTaskRunner
        except ImportError as exc:
            raise EgolakeError("the ray runner needs prefect-ray: pip install prefect-ray") from exc
        return RayTaskRunner(address=spec if arg else None)
    raise EgolakeError(f"unknown task runner {spec!r}: use threads:N, processes:N, dask[:N], dask://HOST:PORT or ray")
