"""Does a frozen VLM of `egolake vlm-pretrain` tell where the instruction's objects are? A linear probe on what the
action expert is meant to read: the last LM layer's value vector at the prompt's last token (the vector the
pretraining's grounding head, dropped afterwards, was linear on), refitted by ridge regression to the food's and the
container's mean image position in each camera, on labelled expert episodes of the four-task suite
(tasks/vlm/scene_views.py). Printed: per target, the RMS error on the fitted moments and on held-out later episodes,
as a share of the target's own spread (1.0: the vector says nothing about it; 0: exact).

Usage: MUJOCO_GL=egl python bench/vlm_grounding_probe.py --vlm DIR [--episodes-per-task 8] [--seed 999] [--ridge 1]
(--seed 0 with the VLM's own seed probes the layouts it was trained on; another seed, fresh layouts)."""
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
from tasks.policy.data import to_model_images  # noqa: E402
from tasks.policy.model import Pi0, config_for_vlm, load_vlm  # noqa: E402
from tasks.policy.tokenizer import make_tokenizer  # noqa: E402
from tasks.vlm.pretrain import grounding_targets  # noqa: E402
from tasks.vlm.scene_views import CLASSES, render_views  # noqa: E402

FIT_SHARE = 0.75  # moments are in episode order: the first episodes fit the probe, the later ones test it
TARGETS = [f"{o} {c} {a}" for o in ("food", "container") for c in ("third-person", "wrist") for a in ("x", "y")]


def grounding_values(model: Pi0, views, batch: int = 32) -> np.ndarray:
    """(N, kv width) last-layer values at each moment's prompt's last token."""
    cfg = model.cfg
    tokenizer = make_tokenizer(cfg.tokenizer, cfg.max_tokens, cfg.vlm_path)
    prompts = [tokenizer.encode(task.instruction) for task in views.tasks]
    tokens = torch.from_numpy(np.stack([prompts[i][0] for i in views.task_index]))
    token_mask = torch.from_numpy(np.stack([prompts[i][1] for i in views.task_index]))
    images = torch.from_numpy(to_model_images(views.images))
    out = []
    with torch.no_grad():
        for s in range(0, len(images), batch):
            part = slice(s, s + batch)
            n = len(images[part])
            kv, valid = model.prefix_cache(images[part], torch.ones(n, images.shape[1], dtype=torch.bool),
                                           tokens[part], token_mask[part])
            last = valid.long().cumsum(1).argmax(1)
            out.append(kv[-1][1].transpose(1, 2).flatten(2)[torch.arange(n), last])
    return torch.cat(out).numpy().astype(np.float64)


def probe_errors(x: np.ndarray, y: np.ndarray, visible: np.ndarray, ridge: float) -> dict[str, np.ndarray]:
    """Relative RMS error per target column on the fit and held-out moments, over moments where the object is in
    view. x (N, D), y (N, K), visible (N, K) bool."""
    x = np.concatenate([x, np.ones((len(x), 1))], axis=1)
    split = int(len(x) * FIT_SHARE)
    parts = {"fit": np.arange(split), "held out": np.arange(split, len(x))}
    fit = parts["fit"]
    weights = np.linalg.solve(x[fit].T @ x[fit] + ridge * np.eye(x.shape[1]), x[fit].T @ y[fit])
    errors = {}
    for name, rows in parts.items():
        residual, target, seen = x[rows] @ weights - y[rows], y[rows], visible[rows]
        errors[name] = np.array([np.sqrt(np.mean(residual[seen[:, j], j] ** 2))
                                 / max(np.std(target[seen[:, j], j]), 1e-9) for j in range(y.shape[1])])
    return errors


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--vlm", required=True, help="a folder of `egolake vlm-pretrain`")
    p.add_argument("--preset", default="small")
    p.add_argument("--episodes-per-task", type=int, default=8)
    p.add_argument("--seed", type=int, default=999, help="episode seed (the VLM's own seed: its training layouts)")
    p.add_argument("--ridge", type=float, default=1.0)
    args = p.parse_args()
    torch.manual_seed(0)
    vlm = load_vlm(args.vlm)
    cfg = config_for_vlm(preset(args.preset), vlm, args.vlm)
    model = Pi0(cfg, vlm).eval()
    start = time.perf_counter()
    views = render_views(resolve_suite("aloha"), args.episodes_per_task, args.seed, cfg.vision.image_size,
                         cfg.vision.image_size // cfg.vision.patch_size)
    objects = torch.tensor([[CLASSES.index(views.tasks[i].food), CLASSES.index(views.tasks[i].container)]
                            for i in views.task_index])
    xy, visible = grounding_targets(torch.from_numpy(views.labels), objects)  # (N, 2, cameras, 2), (N, 2, cameras)
    y = xy.reshape(len(xy), -1).numpy().astype(np.float64)
    seen = np.repeat(visible.reshape(len(xy), -1).numpy(), 2, axis=1)
    errors = probe_errors(grounding_values(model, views), y, seen, args.ridge)
    print(f"{len(views.images)} moments of {args.episodes_per_task} episodes per task (seed {args.seed}) in "
          f"{time.perf_counter() - start:.0f} s; RMS error / target spread (1.0 = no information), "
          f"ridge {args.ridge:g}")
    print(f"{'target':24s} {'fit':>6s} {'held out':>9s}")
    for j, name in enumerate(TARGETS):
        print(f"{name:24s} {errors['fit'][j]:6.2f} {errors['held out'][j]:9.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
