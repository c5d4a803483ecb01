"""The comparison's plan and caches, as plain functions over the lake (the flow is flows/compare.py).

A mixture's chain is record (egolake merge) -> pretrain -> posttrain on the sim demos -> evaluate, each step
skipped when its result for the same inputs exists:

- a dataset compare generates (sim demos, the Bridge-format set) lives in a folder named by what decides its
  content (tasks, episodes per task, seed), written aside and renamed into place: an existing folder is complete;
- a recorded mixture is reused when its sources are the same roots, weights, ego fraction and dataset fingerprints;
- a training step's inputs (the mixture's name; its manifest fingerprint, or the init checkpoint id and the demos
  fingerprint; preset, steps, batch, lr, seed) hash to a fingerprint that names its run folder; a `checkpoints`
  row of the lake at the final step in a folder of that name, whose weights still hash to its id, is the step done;
- an evaluation is done when `eval_results` holds every (task, rollout) of the checkpoint, labelled with the
  mixture, from an `evaluate` run with the same rollouts, seed and (no) policy options.

The ego mixtures re-curated at another delta_BGTS are curated in memory from the committed trajectories (the
lake's own delta_TD per dataset kept) and exported from there: re-curating the lake itself would supersede the
episodes every other reader (a nightly ingest's curation, `egolake export`) sees, and a killed compare would
leave the lake at the wrong threshold.
"""
from __future__ import annotations

import hashlib
import json
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pyarrow.compute as pc

from egolake.errors import EgolakeError
from egolake.lake import Lake
from tasks.curate.episodes import CurationParams, curate
from tasks.evaluate.stage import lake_key
from tasks.export.lerobot import DatasetPlan, ExportParams, plan_datasets
from tasks.merge.mixture import check_name, parse_merge_source
from tasks.policy.data import dataset_fingerprint

SCRATCH, EGO, BRIDGE, EGO_BRIDGE = "scratch", "ego", "bridge", "ego+bridge"
BUILT_IN = (SCRATCH, EGO, BRIDGE, EGO_BRIDGE)


EVALUATION_STREAM = 1  # Settings.evaluation_seed's stream beside the demos' layouts


@dataclass(frozen=True)
class Settings:
    """What every mixture's chain shares."""
    preset: str
    pretrain_steps: int
    posttrain_steps: int
    demos_per_task: int
    rollouts: int
    seed: int
    tasks: tuple[str, ...]
    batch: int = 8
    lr: float = 5e-5
    lr_schedule: str = "constant"
    warmup_steps: int = 0
    workers: int = 1
    bridge_per_task: int = 25
    train_vision: bool = False
    shift: int = 0
    vlm: str | None = None  # a new expert's frozen VLM folder (egolake vlm-pretrain); None: the preset's random one
    vlm_id: str | None = None  # the hash of its weights (vlm_identity)

    @property
    def evaluation_seed(self) -> int:
        """The seed of the evaluation's layouts. The demos are drawn at `seed` (rollout_seed(seed, task, k)), and
        evaluating at the same seed would score every mixture on the layouts it was post-trained on; this one is
        drawn from `seed` on a stream of its own."""
        return int(np.random.SeedSequence([self.seed, EVALUATION_STREAM]).generate_state(1, dtype=np.uint32)[0])

    def training(self) -> dict:
        """What decides a training run's weights besides its data, init and steps (TrainConfig's fields)."""
        return {"preset": self.preset, "batch": self.batch, "lr": self.lr, "lr_schedule": self.lr_schedule,
                "warmup_steps": self.warmup_steps, "seed": self.seed, "train_vision": self.train_vision,
                "shift": self.shift, "vlm": self.vlm}

    def fingerprinted(self) -> dict:
        """training(), with the VLM named by its weights: a moved folder is the same VLM, a rebuilt one is not."""
        return {**self.training(), "vlm": self.vlm_id}


def vlm_identity(path: str) -> str:
    """The hash of a saved VLM's weights."""
    weights = Path(path) / "model.safetensors"
    if not weights.is_file():
        raise EgolakeError(f"--vlm {path}: no model.safetensors there (make one with `egolake vlm-pretrain`)")
    return hashlib.sha256(weights.read_bytes()).hexdigest()[:16]


@dataclass(frozen=True)
class MixturePlan:
    """One bar of the comparison. A built-in mixture is (re)recorded by compare from the ego export (at the lake's
    delta_BGTS or re-curated at `delta_bgts`, optionally a fraction of it) and the Bridge-format set with these
    weights; a `recorded` one is a mixture of `egolake merge` in the lake, used as it is."""
    name: str
    ego_weight: float = 0.0
    bridge_weight: float = 0.0
    delta_bgts: float | None = None
    ego_fraction: float | None = None
    recorded: bool = False

    @property
    def pretrained(self) -> bool:
        return self.name != SCRATCH

    @property
    def needs_ego(self) -> bool:
        return self.ego_weight > 0

    @property
    def ego_key(self) -> str:
        """The ego export this mixture takes: the lake's episodes, or those re-curated at its threshold."""
        return EGO if self.delta_bgts is None else f"{EGO}-bgts{self.delta_bgts:g}"


def plan_mixtures(names: list[str], bgts: list[float] = (), ego_fractions: list[float] = ()) -> list[MixturePlan]:
    built_in = {SCRATCH: MixturePlan(SCRATCH), EGO: MixturePlan(EGO, ego_weight=1.0),
                BRIDGE: MixturePlan(BRIDGE, bridge_weight=1.0),
                EGO_BRIDGE: MixturePlan(EGO_BRIDGE, ego_weight=0.5, bridge_weight=0.5)}
    plans = [built_in.get(name) or MixturePlan(check_name(name), recorded=True) for name in names]
    for threshold in bgts:
        if not -1.0 <= threshold <= 1.0:
            raise EgolakeError(f"--bgts {threshold}: BGTS is a mean cosine, a threshold lies in [-1, 1]")
        plans.append(MixturePlan(f"{EGO}-bgts{threshold:g}", ego_weight=1.0, delta_bgts=threshold))
    for fraction in ego_fractions:
        if not 0 < fraction <= 1:
            raise EgolakeError(f"--ego-fractions {fraction}: a fraction lies in (0, 1]")
        plans.append(MixturePlan(f"{EGO}-frac{fraction:g}", ego_weight=1.0, ego_fraction=fraction))
    repeated = [name for name, n in Counter(p.name for p in plans).items() if n > 1]
    if repeated or not plans:
        raise EgolakeError(f"--mixtures: give each mixture once (repeated: {repeated})" if repeated else
                           "--mixtures: name at least one mixture")
    return plans


def check_ego_episodes(lake: Lake, plans: list[MixturePlan]) -> None:
    """The one clear message for a mixture that needs the ego export on a lake without kept episodes."""
    needing = [p.name for p in plans if p.needs_ego]
    if not needing:
        return
    kept = lake.read_table("episodes").column("kept")
    if not pc.sum(kept).as_py():
        raise EgolakeError(f"mixture(s) {', '.join(needing)} need the lake's kept episodes, and {lake.url} has none: "
                           f"ingest a corpus first (`egolake ingest`); {SCRATCH} and {BRIDGE} run on an empty lake")


def fingerprint(inputs: dict) -> str:
    return hashlib.sha256(json.dumps(inputs, sort_keys=True).encode()).hexdigest()[:16]


def cached_dataset(folder: Path, write: Callable[[Path], object]) -> Path:
    """`folder` when it exists (it is complete: writers rename it into place once whole), else written by `write`."""
    if not folder.is_dir():
        write(folder)
    return folder


def demos_folder(cache: Path, kind: str, tasks: tuple[str, ...], per_task: int, seed: int) -> Path:
    """The folder of a generated dataset, named by what decides its content."""
    return cache / f"{kind}-{'_'.join(tasks)}-{per_task}x-seed{seed}"


# ---- mixtures

def ego_sources(exports: list[dict], weight: float) -> list[str]:
    """merge --source specs of an ego export (one dataset per trajectory fps), sharing `weight` by frames."""
    frames = sum(e["frames"] for e in exports)
    names = [EGO] if len(exports) == 1 else [f"{EGO}_{e['fps']}fps" for e in exports]
    return [f"{name}={e['root']}:{weight * e['frames'] / frames:g}" for name, e in zip(names, exports)]


def mixture_sources(plan: MixturePlan, exports: dict[str, list[dict]], bridge_root: str | None) -> list[str]:
    sources = ego_sources(exports[plan.ego_key], plan.ego_weight) if plan.needs_ego else []
    if plan.bridge_weight:
        sources.append(f"{BRIDGE}={bridge_root}:{plan.bridge_weight:g}")
    return sources


def recorded_matches(manifest: dict, sources: list[str], ego_fraction: float | None, seed: int) -> bool:
    """Whether a recorded mixture is what merging `sources` would record: same names, roots, weights, dataset
    contents, and the same ego subset."""
    def identity(name, root, weight, fingerprint_, fraction, seed_):
        return name, str(Path(root).resolve()), float(weight), fingerprint_, fraction, seed_

    recorded = [identity(s["name"], s["root"], s["weight"], s["fingerprint"], s["ego_fraction"], s["seed"])
                for s in manifest["sources"]]
    wanted = []
    for spec in sources:
        source = parse_merge_source(spec)
        subset = ego_fraction is not None and source.name != BRIDGE  # merge subsets egolake exports only
        wanted.append(identity(source.name, source.root, source.weight, dataset_fingerprint(Path(source.root)),
                               ego_fraction if subset else None, seed if subset else None))
    return recorded == wanted


def ego_episodes(manifest: dict) -> tuple[int, list[float]]:
    """(episodes, delta_BGTS thresholds) of a mixture's ego sources (those with curation records)."""
    ego = [s for s in manifest["sources"] if s["curation"]]
    return sum(s["episodes"] for s in ego), sorted({c["delta_bgts"] for s in ego for c in s["curation"]})


# ---- in-memory re-curation

def recurated_export(lake: Lake, out: Path, delta_bgts: float) -> tuple[list[DatasetPlan], dict[str, dict]]:
    """The export plans of the committed trajectories curated at `delta_bgts` (each dataset's delta_TD as the lake
    curated it), without writing the lake; (plans, clips by id)."""
    trajectories, clips = lake.read_table("trajectories"), lake.read_table("clips")
    if not trajectories.num_rows:
        raise EgolakeError(f"--bgts {delta_bgts:g}: re-curating needs committed trajectories, {lake.url} has none")
    lake_td = {e["dataset"]: e["delta_td"] for e in lake.read_table("episodes").select(
        ["dataset", "delta_td"]).to_pylist()}
    kept = []
    for dataset in sorted(set(trajectories.column("dataset").to_pylist())):
        params = CurationParams(delta_td=lake_td.get(dataset, CurationParams.delta_td), delta_bgts=delta_bgts)
        episodes = curate(trajectories.filter(pc.equal(trajectories.column("dataset"), dataset)), clips, params)
        kept += [e for e in episodes.to_pylist() if e["kept"]]
    if not kept:
        raise EgolakeError(f"--bgts {delta_bgts:g} keeps no episode of {lake.url}")
    # the committed inputs and the thresholds pin the episodes' content
    basis = [*lake.committed_files("trajectories"), *lake.committed_files("clips"),
             json.dumps(sorted({(e["dataset"], e["delta_td"], e["delta_bgts"]) for e in kept}))]
    by_id = {c["clip_id"]: c for c in clips.to_pylist()}
    return plan_datasets(kept, by_id, basis, out, ExportParams()), by_id


# ---- training and evaluation caches

def pretrain_inputs(manifest: dict, settings: Settings) -> dict:
    return {"flow": "pretrain", "mixture": manifest["mixture"], "mixture_fingerprint": manifest["fingerprint"],
            "steps": settings.pretrain_steps, **settings.fingerprinted()}


def posttrain_inputs(mixture: str, init_checkpoint: str | None, demos_fingerprint: str, settings: Settings) -> dict:
    # the mixture's name too: two mixtures whose pre-training gave equal weights (equal data) would otherwise share
    # one post-training, whose manifest and evaluation rows name only the first
    return {"flow": "posttrain", "mixture": mixture, "init_checkpoint": init_checkpoint,
            "demos_fingerprint": demos_fingerprint, "steps": settings.posttrain_steps, **settings.fingerprinted()}


def run_folder(out: Path, mixture: str, inputs: dict) -> Path:
    return out / "runs" / lake_key(mixture) / f"{inputs['flow']}-{fingerprint(inputs)}"


def find_checkpoint(lake: Lake, folder: Path, steps: int) -> dict | None:
    """The lake's checkpoint of a finished run with these inputs: a run folder of the same name (wherever a
    compare put it), at the final step, whose weights are still there and hash to the recorded id."""
    from tasks.policy.checkpoint import checkpoint_id  # torch: loaded by the training steps only

    for row in lake.read_table("checkpoints").to_pylist():
        path = Path(row["path"])
        if (path.parent.name == folder.name and row["step"] == steps and (path / "model.safetensors").is_file()
                and checkpoint_id(path) == row["checkpoint_id"]):
            return row
    return None


def evaluation_rows(lake: Lake, mixture: str, checkpoint: str, settings: Settings) -> list[dict] | None:
    """The eval_results rows of `checkpoint` evaluated as `mixture`, for every (task, rollout) of the settings, from
    evaluate runs with the same rollouts, evaluation seed and no policy options; None while any is missing."""
    wanted = {"options": {}, "rollouts": settings.rollouts, "seed": settings.evaluation_seed}
    same = {r["run_id"] for r in lake.runs().to_pylist() if r["flow"] == "evaluate" and r["status"] == "succeeded"
            and {k: json.loads(r["parameters"]).get(k) for k in wanted} == wanted}
    table = lake.read_table("eval_results")
    rows = table.filter(pc.and_(pc.equal(table.column("checkpoint"), checkpoint),
                                pc.equal(table.column("mixture"), mixture))).to_pylist()
    chosen = {}
    for row in sorted(rows, key=lambda r: r["run_id"]):  # the latest run's row of a (task, rollout)
        if row["run_id"] in same and row["task"] in settings.tasks and row["rollout"] < settings.rollouts:
            chosen[row["task"], row["rollout"]] = row
    if len(chosen) < len(settings.tasks) * settings.rollouts:
        return None
    return [chosen[key] for key in sorted(chosen)]
