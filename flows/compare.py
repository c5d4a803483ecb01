"""compare: the paper's mixture comparison. The sim demos of the evaluation tasks are generated once; the data the
mixtures take (the lake's ego export, ego re-curated per delta_BGTS, the Bridge-format set) is prepared once; then
one subflow per mixture records it (the merge flow), pre-trains on it (not for scratch), post-trains on the demos
and evaluates (the pretrain, posttrain and evaluate flows), each step skipped when the lake holds its result for the
same inputs (tasks/compare/stage.py); last, the report of every mixture."""
from __future__ import annotations

from dataclasses import asdict
from pathlib import Path

from prefect import flow, task
from prefect.cache_policies import NO_CACHE
from prefect.runtime import flow_run

from egolake.errors import EgolakeError
from egolake.lake import Lake
from flows.evaluate import evaluate
from flows.export import export, export_dataset
from flows.merge import merge
from flows.posttrain import posttrain
from flows.pretrain import pretrain
from tasks.compare import stage
from tasks.compare.report import write_report
from tasks.evaluate.stage import lake_key
from tasks.evaluate.task import BRIDGE_TASKS, resolve_suite, resolve_tasks
from tasks.export.lerobot import ExportParams
from tasks.merge.stage import resolve_mixture, write_manifest
from tasks.policy.data import dataset_fingerprint
from tasks.policy.train import TrainConfig


@task(name="generate-demos", cache_policy=NO_CACHE, task_run_name="{format}-{per_task}x")
def generate_demos(cache: str, format: str, tasks: tuple[str, ...], per_task: int, seed: int) -> str:
    """Scripted-expert demos (egolake sim-demos' function) in their cache folder, written once."""
    from rich.progress import Progress

    from tasks.evaluate.demos import record_demos

    chosen = resolve_tasks(",".join(tasks), BRIDGE_TASKS if format == "bridge-v2.0" else resolve_suite("all"))
    folder = stage.demos_folder(Path(cache), format, tasks, per_task, seed)
    with Progress() as progress:
        bar = progress.add_task(f"{format} demos", total=per_task * len(chosen))
        stage.cached_dataset(folder, lambda root: record_demos(root, chosen, per_task, seed, format=format, on_episode=(
            lambda _, ok: progress.advance(bar) if ok else None)))
    return str(folder)


def ego_exports(lake: str, plans: list[stage.MixturePlan], out: Path) -> dict[str, list[dict]]:
    """Each ego export the mixtures take, under out/data/: the lake's kept episodes (the export flow, a no-op on an
    unchanged lake), or re-curated in memory at a threshold (one export task per stale dataset)."""
    exports = {}
    for key, threshold in {p.ego_key: p.delta_bgts for p in plans if p.needs_ego}.items():
        folder = out / "data" / key
        if threshold is None:
            exports[key] = export(lake=lake, out=str(folder))["datasets"]
            continue
        datasets, clips = stage.recurated_export(Lake(lake), folder, threshold)
        stale = [export_dataset.submit(d, clips, ExportParams()) for d in datasets if not d.up_to_date]
        for written in stale:
            written.result()  # raises (the run ends Failed) when a dataset failed to write
        exports[key] = [{"root": str(d.root), "fps": d.fps, "frames": d.num_frames} for d in datasets]
    return exports


def record_mixture(lake: str, plan: stage.MixturePlan, exports: dict, bridge: str | None, seed: int,
                   out: Path) -> dict:
    """The mixture's manifest: a recorded one as it is; a built-in one reused when the lake's record is what
    merging its sources would record, else merged (the merge flow)."""
    if plan.recorded:
        return resolve_mixture(Lake(lake), plan.name)
    sources = stage.mixture_sources(plan, exports, bridge)
    try:
        recorded = resolve_mixture(Lake(lake), plan.name)
    except EgolakeError:  # not recorded yet
        recorded = None
    if recorded and stage.recorded_matches(recorded, sources, plan.ego_fraction, seed):
        return recorded
    merged = merge(lake=lake, name=plan.name, sources=sources, ego_fraction=plan.ego_fraction, seed=seed,
                   out=str(out / "mixtures" / f"{lake_key(plan.name)}.json"))
    return {k: v for k, v in merged.items() if k != "run_id"}


def train_step(lake: str, train_flow, config: TrainConfig) -> dict:
    """The checkpoint of this run folder's inputs: found in the lake, or trained by `train_flow`."""
    found = stage.find_checkpoint(Lake(lake), Path(config.out), config.steps)
    if found:
        return {"id": found["checkpoint_id"], "path": found["path"], "run_id": found["run_id"], "reused": True}
    trained = train_flow(lake=lake, config=config)
    return {"id": trained["checkpoint_id"], "path": trained["checkpoint"], "run_id": trained["run_id"],
            "reused": False}


def training_config(settings: stage.Settings, folder: Path, steps: int, **data) -> TrainConfig:
    return TrainConfig(out=str(folder), steps=steps, workers=settings.workers, **{**settings.training(), **data})


def evaluate_parameters(mixture: str, checkpoint_id: str, checkpoint_path: str, settings: stage.Settings,
                        out: Path) -> dict:
    """The evaluate flow's parameters (but the lake) for a mixture's post-trained checkpoint: what
    stage.evaluation_rows looks for."""
    return {"policy": f"checkpoint:{checkpoint_path}", "tasks": list(settings.tasks),
            "rollouts_per_task": settings.rollouts, "seed": settings.evaluation_seed,
            "report": str(out / "eval" / lake_key(mixture)),
            "lineage": {"checkpoint": checkpoint_id, "mixture": mixture}, "workers": max(1, settings.workers)}


def evaluate_step(lake: str, mixture: str, checkpoint: dict, settings: stage.Settings,
                  out: Path) -> tuple[list[dict], dict]:
    """The checkpoint's eval_results rows: found in the lake, or rolled out by the evaluate flow."""
    rows = stage.evaluation_rows(Lake(lake), mixture, checkpoint["id"], settings)
    if rows is not None:
        return rows, {"id": rows[0]["run_id"], "reused": True}
    evaluated = evaluate(lake=lake, **evaluate_parameters(mixture, checkpoint["id"], checkpoint["path"], settings,
                                                          out))
    rows = stage.evaluation_rows(Lake(lake), mixture, checkpoint["id"], settings)
    return rows, {"id": evaluated["run_id"], "reused": False}


def pretrain_step(lake: str, mixture: str, manifest: dict, settings: stage.Settings, out: Path) -> dict:
    folder = stage.run_folder(out, mixture, stage.pretrain_inputs(manifest, settings))
    # the trainer reads the mixture from a file in its run folder, never the lake (as --data mixture:NAME)
    data = write_manifest(manifest, folder / "mixture.json")
    return train_step(lake, pretrain, training_config(settings, folder, settings.pretrain_steps, data=[],
                                                      mixture=str(data)))


def posttrain_step(lake: str, mixture: str, init: dict | None, demos: str, settings: stage.Settings,
                   out: Path) -> dict:
    inputs = stage.posttrain_inputs(mixture, init["id"] if init else None, dataset_fingerprint(Path(demos)), settings)
    folder = stage.run_folder(out, mixture, inputs)
    # a pre-trained checkpoint brings its VLM; a new expert (scratch) takes the settings' one
    start = {"init": init["path"], "vlm": None} if init else {}
    return train_step(lake, posttrain, training_config(settings, folder, settings.posttrain_steps, data=[demos],
                                                       **start))


@flow(name="compare-mixture", flow_run_name="compare-{plan.name}")
def compare_mixture(lake: str, plan: stage.MixturePlan, settings: stage.Settings, out: str,
                    exports: dict[str, list[dict]], bridge: str | None, demos: str) -> dict:
    out = Path(out)
    manifest = record_mixture(lake, plan, exports, bridge, settings.seed, out) if plan.pretrained else None
    pretrained = pretrain_step(lake, plan.name, manifest, settings, out) if manifest else None
    posttrained = posttrain_step(lake, plan.name, pretrained, demos, settings, out)
    rows, evaluation = evaluate_step(lake, plan.name, posttrained, settings, out)
    episodes, thresholds = stage.ego_episodes(manifest) if manifest else (0, [])
    return {"mixture": plan.name, "mixture_fingerprint": manifest["fingerprint"] if manifest else None,
            "ego_only": plan.needs_ego and not plan.bridge_weight, "recurated": plan.delta_bgts is not None,
            "ego_fraction": plan.ego_fraction, "ego_episodes": episodes, "delta_bgts": thresholds,
            "pretrain": pretrained, "posttrain": posttrained, "evaluation": evaluation, "rows": rows}


@flow(name="compare")
def compare(lake: str, mixtures: list[str], out: str, settings: stage.Settings, bgts: list[float] | None = None,
            ego_fractions: list[float] | None = None, bridge: str | None = None) -> dict:
    store = Lake(lake)
    plans = stage.plan_mixtures(mixtures, bgts or [], ego_fractions or [])
    stage.check_ego_episodes(store, plans)
    run_id = store.start_run("compare", {"mixtures": [p.name for p in plans], "settings": asdict(settings),
                                         "bridge": bridge, "out": out}, flow_run_id=flow_run.id)
    try:
        cache = str(Path(out) / "cache")
        demos = generate_demos(cache, "lerobot-v3.0", settings.tasks, settings.demos_per_task, settings.seed)
        if bridge is None and any(p.bridge_weight for p in plans):
            bridge = generate_demos(cache, "bridge-v2.0", tuple(t.name for t in BRIDGE_TASKS),
                                    settings.bridge_per_task, settings.seed)
        exports = ego_exports(lake, plans, Path(out))
        results = [compare_mixture(lake, plan, settings, out, exports, bridge, demos) for plan in plans]
        table, report = write_report(out, run_id, settings, results)
    except BaseException:
        store.finish_run(run_id, "failed", shards_total=len(plans), shards_failed=len(plans), rows_out=0)
        raise
    store.finish_run(run_id, "succeeded", shards_total=len(plans), shards_failed=0,
                     rows_out=sum(len(r["rows"]) for r in results))
    return {"run_id": run_id, "table": table, "report": report,
            "mixtures": [{k: v for k, v in r.items() if k != "rows"} for r in results]}
