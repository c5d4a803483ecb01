"""The trainer, top to bottom: data, model, optimizer, (resume), the loop, checkpoints.

Single process: `train(TrainConfig(...))`. Data-parallel: launched by torchrun, each rank runs this same
function; `WORLD_SIZE` > 1 turns on torch.distributed DDP (gloo on CPU, NCCL on CUDA). `batch` is the global
batch of one optimizer step, split over ranks and gradient-accumulation micro-batches; because every sample is
decided by (seed, sample number) alone (tasks/policy/data.py), N ranks at batch B see exactly the samples one
process sees at batch B.

Pre-training and post-training are the same loop: post-training starts from `init` (a checkpoint: weights in,
fresh optimizer, step 0, its own data and normalization). `resume` continues this run's latest checkpoint in
`out` exactly: weights, optimizer, step, and the sample order (a function of the step).
"""
from __future__ import annotations

import json
import math
import os
import time
from collections.abc import Callable
from contextlib import nullcontext
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path

import torch
import torch.distributed as dist

from egolake.errors import EgolakeError
from tasks.policy import checkpoint as ckpt_io
from tasks.policy.config import preset
from tasks.policy.data import (MixtureDataset, PrefixTable, SampleOrder, load_source, manifest, mixture_sources,
                               parse_source, prefix_table)
from tasks.policy.model import Pi0, config_for_vlm, load_vlm
from tasks.policy.tokenizer import make_tokenizer


@dataclass
class TrainConfig:
    data: list[str]  # LeRobot dataset roots, each optionally ':WEIGHT' and '@MAPPING'; empty with `mixture`
    out: str  # run folder: checkpoints step-XXXXXX/ and the loss curve
    preset: str = "small"
    init: str | None = None  # checkpoint to start from (post-training)
    vlm: str | None = None  # local PaliGemma folder (the paper preset)
    steps: int = 1000
    batch: int = 8  # global batch per optimizer step
    grad_accum: int = 1
    lr: float = 5e-5  # peak learning rate (paper: 5e-5, constant)
    # 'constant' (the paper's fine-tuning), or 'cosine': linear warm-up over `warmup_steps`, then a cosine decay
    # to 0 at `steps` (openpi's pre-training schedule)
    lr_schedule: str = "constant"
    warmup_steps: int = 0
    betas: tuple[float, float] = (0.9, 0.95)
    weight_decay: float = 1e-10
    clip: float = 1.0
    seed: int = 0
    save_every: int = 0  # 0: only at the end
    workers: int = 1  # DataLoader workers per rank
    device: str = "auto"
    chunk: int | None = None  # override the preset's action horizon
    train_vision: bool = False  # a new expert: also train the VLM's vision tower (tasks/policy/config.py)
    shift: int = 0  # image augmentation: random translation by up to this many pixels (tasks/policy/data.py)
    # run the frozen prefix once per frame before the loop instead of once per sample (when it is the same at every
    # step: the VLM frozen, no shift, and the tables within PREFIX_TABLE_BUDGET); the same losses up to rounding
    prefix_once: bool = True
    resume: bool = False
    # a mixture manifest file (egolake merge): its sources, weights, mappings, episodes and stats are the data
    mixture: str | None = None

    def settings(self) -> dict:
        """What decides the run's losses, as JSON stores it (a resume must match them)."""
        kept = {k: v for k, v in asdict(self).items() if k not in ("out", "resume", "workers", "device", "prefix_once")}
        return json.loads(json.dumps(kept))


def learning_rate(cfg: TrainConfig, step: int) -> float:
    """The learning rate of optimizer step `step` (0-based)."""
    if cfg.lr_schedule not in ("constant", "cosine"):
        raise EgolakeError(f"unknown --lr-schedule '{cfg.lr_schedule}'; choose constant or cosine")
    warm = min(1.0, (step + 1) / cfg.warmup_steps) if cfg.warmup_steps else 1.0
    if cfg.lr_schedule == "constant":
        return cfg.lr * warm
    progress = min(1.0, max(0, step - cfg.warmup_steps) / max(1, cfg.steps - cfg.warmup_steps))
    return cfg.lr * warm * 0.5 * (1.0 + math.cos(math.pi * progress))


PREFIX_TABLE_BUDGET = 6 * 2**30  # bytes; the small preset needs 123 kB a frame, the paper preset about 10 MB


@dataclass
class TrainResult:
    out: str
    losses: list[float] = field(default_factory=list)  # one per optimizer step, from step `start_step`
    start_step: int = 0
    checkpoints: list[ckpt_io.Checkpoint] = field(default_factory=list)
    samples_per_s: float = 0.0
    world_size: int = 1
    prefix_s: float | None = None  # seconds to run every frame through the frozen prefix; None: it ran per batch


def _distributed() -> tuple[int, int]:
    world = int(os.environ.get("WORLD_SIZE", "1"))
    if world > 1 and not dist.is_initialized():
        dist.init_process_group("nccl" if torch.cuda.is_available() else "gloo")
    return (dist.get_rank(), world) if world > 1 else (0, 1)


def _device(name: str) -> torch.device:
    if name == "auto":
        if torch.cuda.is_available():
            return torch.device("cuda", int(os.environ.get("LOCAL_RANK", "0")))
        return torch.device("cpu")
    return torch.device(name)


def _mean_over_ranks(value: torch.Tensor, world: int) -> float:
    if world > 1:
        value = value.detach().clone()
        dist.all_reduce(value)
        value /= world
    return float(value)


def build_model(cfg: TrainConfig):
    """(model, policy config, tokenizer): from `init`, or a new expert on the preset's VLM."""
    if cfg.init:
        if cfg.vlm:
            raise EgolakeError("--vlm is for a new expert: the checkpoint of --init brings its own VLM")
        model, init = ckpt_io.load_model(cfg.init)
        policy_cfg = model.cfg if cfg.chunk is None else replace(model.cfg, chunk=cfg.chunk)
        if policy_cfg.chunk != model.cfg.chunk:
            raise EgolakeError(f"--chunk {cfg.chunk} differs from the checkpoint's {model.cfg.chunk}")
    else:
        policy_cfg = preset(cfg.preset, train_vision=cfg.train_vision, **({"chunk": cfg.chunk} if cfg.chunk else {}))
        vlm = None
        if cfg.vlm:
            vlm = load_vlm(os.path.abspath(cfg.vlm))
            policy_cfg = config_for_vlm(policy_cfg, vlm, os.path.abspath(cfg.vlm))
        torch.manual_seed(cfg.seed)
        model = Pi0(policy_cfg, vlm=vlm)
    tokenizer = make_tokenizer(policy_cfg.tokenizer, policy_cfg.max_tokens, policy_cfg.vlm_path)
    return model, policy_cfg, tokenizer


def train(cfg: TrainConfig, on_step: Callable[[dict], None] | None = None,
          on_checkpoint: Callable[[ckpt_io.Checkpoint, list[dict]], None] | None = None) -> TrainResult:
    rank, world = _distributed()
    device = _device(cfg.device)
    if cfg.batch % (world * cfg.grad_accum):
        raise EgolakeError(f"--batch {cfg.batch} must divide by ranks x accumulation = {world * cfg.grad_accum}")
    local_batch = cfg.batch // (world * cfg.grad_accum)

    # ---- model and data
    model, policy_cfg, tokenizer = build_model(cfg)
    mixture = json.loads(Path(cfg.mixture).read_text()) if cfg.mixture else None
    if mixture and cfg.data:
        raise EgolakeError("a mixture is the whole training data: give --data mixture:NAME alone")
    specs = mixture_sources(mixture) if mixture else [parse_source(spec) for spec in cfg.data]
    sources = [load_source(spec, policy_cfg, tokenizer) for spec in specs]
    # the pre-training mixture this run descends from (evaluation lineage): its own, else its init checkpoint's
    lineage = mixture["mixture"] if mixture else ckpt_io.read(cfg.init).manifest.get("mixture") if cfg.init else None
    data_manifest = manifest(sources, lineage)
    norm_stats = {s.source.name: {**s.stats, "mapping": asdict(s.mapping), "fps": s.fps} for s in sources}
    model.to(device).train()
    optimizer = torch.optim.AdamW(model.trainable_parameters(), lr=cfg.lr, betas=cfg.betas,
                                  weight_decay=cfg.weight_decay)

    # ---- resume: weights, optimizer and step from this run's latest checkpoint
    start_step, history = 0, []
    previous = ckpt_io.latest(cfg.out) if cfg.resume else None
    if previous is not None:
        saved = ckpt_io.read(previous)
        if saved.trainer_state["settings"] != cfg.settings():
            raise EgolakeError(f"{previous}: cannot resume with other settings than the run's: "
                               f"{saved.trainer_state['settings']}")
        ckpt_io.load_weights(previous, model)  # the VLM is the run's own: same preset and seed, or the same init
        ckpt_io.load_optimizer(previous, optimizer)
        start_step, history = saved.trainer_state["step"], saved.trainer_state["history"]

    prefixes, prefix_s = _prefix_tables(cfg, model, sources, device, rank)
    net = torch.nn.parallel.DistributedDataParallel(model) if world > 1 else model
    loader = torch.utils.data.DataLoader(
        MixtureDataset(sources, policy_cfg, cfg.seed, cfg.shift, prefixes), batch_size=local_batch,
        sampler=SampleOrder(start_step, cfg.steps, cfg.grad_accum, local_batch, rank, world),
        num_workers=cfg.workers, persistent_workers=False, pin_memory=device.type == "cuda")
    batches = iter(loader)
    autocast = torch.autocast("cuda", dtype=torch.bfloat16) if device.type == "cuda" else torch.autocast(
        "cpu", enabled=False)

    # ---- the loop
    result = TrainResult(out=cfg.out, start_step=start_step, world_size=world, prefix_s=prefix_s)
    progress = _progress(rank, cfg.steps, start_step)
    t_start = time.perf_counter()
    for step in range(start_step, cfg.steps):
        t0 = time.perf_counter()
        lr = learning_rate(cfg, step)
        for group in optimizer.param_groups:
            group["lr"] = lr
        step_loss = torch.zeros((), device=device)
        for micro in range(cfg.grad_accum):
            batch = {k: v.to(device, non_blocking=True) for k, v in next(batches).items()}
            sync = micro == cfg.grad_accum - 1 or world == 1
            with autocast, (nullcontext() if sync else net.no_sync()):
                loss = net(batch) / cfg.grad_accum
                loss.backward()
            step_loss += loss.detach()
        grad_norm = torch.nn.utils.clip_grad_norm_(model.trainable_parameters(), cfg.clip)
        optimizer.step()
        optimizer.zero_grad(set_to_none=True)
        loss_value = _mean_over_ranks(step_loss, world)
        if not math.isfinite(loss_value):
            raise EgolakeError(f"loss became {loss_value} at step {step + 1}; lower --lr or check the data")
        elapsed = time.perf_counter() - t0
        record = {"step": step + 1, "loss": loss_value, "lr": lr, "grad_norm": float(grad_norm),
                  "samples_per_s": cfg.batch / elapsed, "elapsed_s": time.perf_counter() - t_start}
        history.append(record)
        result.losses.append(loss_value)
        if rank == 0:
            progress.update(loss_value, record["samples_per_s"] / cfg.batch)
            if on_step:
                on_step(record)
        last = step + 1 == cfg.steps
        if last or (cfg.save_every and (step + 1) % cfg.save_every == 0):
            if rank == 0:
                saved = ckpt_io.save(Path(cfg.out) / ckpt_io.step_folder(step + 1), model, norm_stats=norm_stats,
                                     manifest=data_manifest, optimizer=optimizer,
                                     trainer_state={"step": step + 1, "history": history, "settings": cfg.settings(),
                                                    "world_size": world})
                result.checkpoints.append(saved)
                if on_checkpoint:
                    on_checkpoint(saved, history)
            if world > 1:
                dist.barrier()
    progress.close()
    trained = len(result.losses)
    result.samples_per_s = trained * cfg.batch / max(time.perf_counter() - t_start, 1e-9)
    return result


def _prefix_tables(cfg: TrainConfig, model: Pi0, sources, device,
                   rank: int) -> tuple[list[PrefixTable] | None, float | None]:
    """(tables, seconds): every frame through the frozen prefix once, when the prefix is the same at every step;
    (None, None) otherwise, and the loop runs it per batch: with the vision tower training, image shifts,
    `prefix_once` off, or tables that would exceed PREFIX_TABLE_BUDGET."""
    if not cfg.prefix_once or model.cfg.train_vision or cfg.shift:
        return None, None
    frames = sum(len(s) for s in sources)
    if frames * PrefixTable.bytes_per_frame(model.cfg) > PREFIX_TABLE_BUDGET:
        if rank == 0:
            print(f"prefix: {frames} frames would need more than {PREFIX_TABLE_BUDGET / 2**30:.0f} GiB of keys and "
                  f"values; running it per batch instead", flush=True)
        return None, None
    from rich.progress import Progress

    start = time.perf_counter()
    model.eval()  # the prefix has no dropout, but a table must not depend on the mode
    with Progress(disable=rank != 0) as bar:
        task = bar.add_task("prefix", total=frames)
        tables = [prefix_table(source, model.cfg, model.prefix_cache, device,
                               advance=lambda n: bar.advance(task, n)) for source in sources]
    model.train()
    seconds = time.perf_counter() - start
    if rank == 0:
        print(f"prefix: {frames} frames through the frozen VLM once, in {seconds:.1f} s "
              f"({frames * PrefixTable.bytes_per_frame(model.cfg) / 2**20:.0f} MiB of keys and values)", flush=True)
    return tables, seconds


class _progress:
    """A rich progress bar with the loss and steps/s, on rank 0 only; without a terminal (a log file, a worker) a
    plain line every 5 % of the run instead, since a live bar would print nothing there."""

    def __init__(self, rank: int, steps: int, start: int):
        from rich.console import Console
        from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn

        self.bar, self.step, self.steps = None, start, steps
        self.every = max(1, steps // 20)
        self.plain = rank == 0 and not Console().is_terminal
        if rank == 0 and not self.plain:
            self.bar = Progress(TextColumn("train"), BarColumn(), MofNCompleteColumn(),
                                TextColumn("loss {task.fields[loss]:.4f}  {task.fields[rate]:.2f} steps/s"),
                                TimeRemainingColumn())
            self.bar.start()
            self.task = self.bar.add_task("train", total=steps, completed=start, loss=float("nan"), rate=0.0)

    def update(self, loss: float, rate: float) -> None:
        self.step += 1
        if self.bar:
            self.bar.update(self.task, advance=1, loss=loss, rate=rate)
        elif self.plain and (self.step % self.every == 0 or self.step == self.steps):
            print(f"train {self.step}/{self.steps}: loss {loss:.4f}, {rate:.2f} steps/s", flush=True)

    def close(self) -> None:
        if self.bar:
            self.bar.stop()
