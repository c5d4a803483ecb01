"""Does a frozen VLM tell where the instruction's objects are? Two readers of the food's and the container's mean
image position in each camera, on labelled expert episodes of the four-task suite (tasks/vlm/scene_views.py):

- `--reader ridge`: a linear probe on the last LM layer's value vector at the prompt's last token (the vector the
  grounding head of `egolake vlm-pretrain`, dropped afterwards, was linear on), refitted by ridge regression;
- `--reader expert`: a new action expert of the preset, trained to output the positions from the frozen prefix
  through its own attention (pi0's path, with a zero state and zero noisy actions): what the policy's expert can
  read, with the whole prefix of every layer, when it is told what to look for.

Printed: per target, the RMS error on the fitted moments and on held-out later episodes, as a share of the
target's own spread (1.0: the reader finds nothing; 0: exact), and on the held-out ones in pixels of the policy's
image: all of them, those at an episode's first steps (the arm still at home, far from the food) and the later
ones. Along the expert's episodes the gripper is over the food most of the time: a VLM that finds the food by
finding the gripper is precise later and not at the start, where a policy has to decide where to go.

Usage: MUJOCO_GL=egl python bench/vlm_grounding_probe.py [--vlm DIR] [--reader ridge|expert]
       [--episodes-per-task 8] [--seed 999] [--ridge 1] [--steps 1500]
Without --vlm the preset's random-initialized VLM is probed (seed 0). --seed 0 with the VLM's own seed probes the
layouts it was trained on; another seed, fresh layouts."""
from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

import numpy as np
import torch

os.environ.setdefault("MUJOCO_GL", "egl")
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from tasks.evaluate.task import resolve_suite  # noqa: E402
from tasks.policy.config import preset  # noqa: E402
from tasks.policy.data import PrefixTable, prefix_table_of, to_model_images  # noqa: E402
from tasks.policy.model import Pi0, config_for_vlm, load_vlm  # noqa: E402
from tasks.policy.tokenizer import make_tokenizer  # noqa: E402
from tasks.vlm.pretrain import grounding_targets  # noqa: E402
from tasks.vlm.scene_views import CLASSES, HOME_STEPS, render_views  # noqa: E402

FIT_SHARE = 0.75  # of every task's episodes: the first fit the probe, the later ones test it
TARGETS = [f"{o} {c} {a}" for o in ("food", "container") for c in ("third-person", "wrist") for a in ("x", "y")]


def views_prefix(model: Pi0, views) -> PrefixTable:
    """Every moment through the frozen prefix: both cameras and the moment's task instruction."""
    cfg = model.cfg
    tokenizer = make_tokenizer(cfg.tokenizer, cfg.max_tokens, cfg.vlm_path)
    prompts = [tokenizer.encode(task.instruction) for task in views.tasks]
    tokens = np.stack([prompts[i][0] for i in views.task_index])
    token_mask = np.stack([prompts[i][1] for i in views.task_index])

    def inputs_of(rows: np.ndarray) -> dict:
        return {"images": to_model_images(views.images[rows]),
                "image_mask": np.ones((len(rows), views.images.shape[1]), bool),
                "tokens": tokens[rows], "token_mask": token_mask[rows]}

    return prefix_table_of(len(views.images), inputs_of, model.prefix_cache, "cpu")


def grounding_values(table: PrefixTable) -> np.ndarray:
    """(N, kv width) last-layer values at each moment's prompt's last token."""
    last = table.valid.cumsum(1).argmax(1)
    values = np.swapaxes(table.values[:, -1], 1, 2)  # (N, L, KV heads, head dim)
    return values[np.arange(len(values)), last].reshape(len(values), -1).astype(np.float64)


def splits(episode_index: np.ndarray) -> dict[str, np.ndarray]:
    """The first FIT_SHARE of every task's episodes fit the reader; its later episodes, layouts it never saw,
    test it (every task on both sides, so that a task held out whole does not pass for a layout held out)."""
    episodes = int(episode_index.max()) + 1
    fit = episode_index < min(max(1, round(episodes * FIT_SHARE)), max(episodes - 1, 1))
    return {"fit": np.flatnonzero(fit), "held out": np.flatnonzero(~fit)}


def reader_errors(predicted: np.ndarray, y: np.ndarray, visible: np.ndarray,
                  episode_index: np.ndarray) -> dict[str, dict[str, np.ndarray]]:
    """Per part ("fit", "held out") and target column, over moments where the object is in view: the RMS error
    ("rms", in the targets' units) and that as a share of the target's spread there ("relative"); nan for a
    target never in view there."""
    errors = {}
    for name, rows in splits(episode_index).items():
        residual, target, seen = predicted[rows] - y[rows], y[rows], visible[rows]
        columns = [(residual[seen[:, j], j], target[seen[:, j], j]) for j in range(y.shape[1])]
        rms = np.array([np.sqrt(np.mean(r ** 2)) if len(r) else np.nan for r, _ in columns])
        spread = np.array([np.std(t) if len(t) else np.nan for _, t in columns])
        errors[name] = {"rms": rms, "relative": rms / np.maximum(spread, 1e-9)}
    return errors


def ridge_predictions(x: np.ndarray, y: np.ndarray, episode_index: np.ndarray, ridge: float) -> np.ndarray:
    """Fitted on the fit episodes of `splits` (all targets; an object out of view has position 0)."""
    x = np.concatenate([x, np.ones((len(x), 1))], axis=1)
    fit = splits(episode_index)["fit"]
    weights = np.linalg.solve(x[fit].T @ x[fit] + ridge * np.eye(x.shape[1]), x[fit].T @ y[fit])
    return x @ weights


def expert_predictions(model: Pi0, table: PrefixTable, y: np.ndarray, visible: np.ndarray,
                       episode_index: np.ndarray, steps: int, batch: int = 64, lr: float = 1e-3,
                       seed: int = 0) -> np.ndarray:
    """A new expert on the same frozen VLM, trained on the fit moments to output the standardized targets at its
    first action token; its predictions for all moments, in the targets' units."""
    fit = splits(episode_index)["fit"]
    mean, scale = y[fit].mean(0), y[fit].std(0) + 1e-9
    target = torch.from_numpy((y - mean) / scale).float()
    weight = torch.from_numpy(visible).float()
    torch.manual_seed(seed)
    reader = Pi0(model.cfg, vlm=model.vlm).train()
    optimizer = torch.optim.AdamW(reader.trainable_parameters(), lr=lr)
    cfg, k = model.cfg, y.shape[1]
    keys, values, valid = (torch.from_numpy(a) for a in (table.keys, table.values, table.valid))

    def read(rows) -> torch.Tensor:
        n = len(rows)
        zeros = torch.zeros(n, cfg.chunk, cfg.action_dim)
        kv = list(zip(keys[rows].unbind(1), values[rows].unbind(1)))
        out = reader.cached_velocity(kv, valid[rows], torch.zeros(n, cfg.state_dim), zeros, torch.full((n,), 0.5))
        return out[:, 0, :k]

    rng = np.random.default_rng(seed)
    for step in range(steps):
        rows = torch.from_numpy(rng.choice(fit, size=batch))
        loss = ((read(rows) - target[rows]) ** 2 * weight[rows]).sum() / weight[rows].sum().clamp(min=1)
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
        if (step + 1) % max(steps // 5, 1) == 0:
            print(f"  expert reader step {step + 1}/{steps}: loss {loss.item():.3f}")
    reader.eval()
    with torch.no_grad():
        out = torch.cat([read(torch.arange(s, min(s + 256, len(y)))) for s in range(0, len(y), 256)])
    return out.numpy().astype(np.float64) * scale + mean


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--vlm", help="a folder of `egolake vlm-pretrain` (default: the preset's random VLM)")
    p.add_argument("--reader", choices=("ridge", "expert"), default="ridge")
    p.add_argument("--steps", type=int, default=1500, help="training steps of the expert reader")
    p.add_argument("--preset", default="small")
    p.add_argument("--episodes-per-task", type=int, default=8)
    p.add_argument("--seed", type=int, default=999, help="episode seed (the VLM's own seed: its training layouts)")
    p.add_argument("--ridge", type=float, default=1.0)
    args = p.parse_args()
    torch.manual_seed(0)
    if args.vlm:
        vlm = load_vlm(args.vlm)
        model = Pi0(config_for_vlm(preset(args.preset), vlm, args.vlm), vlm).eval()
    else:
        model = Pi0(preset(args.preset)).eval()
    cfg = model.cfg
    start = time.perf_counter()
    views = render_views(resolve_suite("aloha"), args.episodes_per_task, args.seed, cfg.vision.image_size,
                         cfg.vision.image_size // cfg.vision.patch_size)
    objects = torch.tensor([[CLASSES.index(views.tasks[i].food), CLASSES.index(views.tasks[i].container)]
                            for i in views.task_index])
    xy, visible = grounding_targets(torch.from_numpy(views.labels), objects)  # (N, 2, cameras, 2), (N, 2, cameras)
    y = xy.reshape(len(xy), -1).numpy().astype(np.float64)
    seen = np.repeat(visible.reshape(len(xy), -1).numpy(), 2, axis=1)
    table = views_prefix(model, views)
    if args.reader == "ridge":
        predicted = ridge_predictions(grounding_values(table), y, views.episode_index, args.ridge)
        how = f"ridge {args.ridge:g}"
    else:
        predicted = expert_predictions(model, table, y, seen, views.episode_index, args.steps)
        how = f"expert, {args.steps} steps"
    errors = reader_errors(predicted, y, seen, views.episode_index)
    at_start = views.step < HOME_STEPS
    start_rms, later_rms = (
        reader_errors(predicted[rows], y[rows], seen[rows], views.episode_index[rows])["held out"]["rms"]
        for rows in (np.flatnonzero(at_start), np.flatnonzero(~at_start)))
    print(f"{len(views.images)} moments of {args.episodes_per_task} episodes per task (seed {args.seed}) in "
          f"{time.perf_counter() - start:.0f} s; RMS error / target spread (1.0 = no information), {how}")
    half = cfg.vision.image_size / 2  # positions are in [-1, 1] of the image
    print(f"{'target':24s} {'fit':>6s} {'held out':>9s} {'held out, px':>13s} {'at start':>9s} {'later':>6s}")

    def pixels(rms: float, width: int) -> str:  # "-": never in view at those moments
        return f"{rms * half:{width}.1f}" if np.isfinite(rms) else f"{'-':>{width}s}"

    for j, name in enumerate(TARGETS):
        print(f"{name:24s} {errors['fit']['relative'][j]:6.2f} {errors['held out']['relative'][j]:9.2f} "
              f"{pixels(errors['held out']['rms'][j], 13)} {pixels(start_rms[j], 9)} {pixels(later_rms[j], 6)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
