"""Can a preset's vision tower find the food in the third-person image? The tower is trained from random
initialization with a direct read-out, once per stem (`--stems patch,conv`; tasks/policy/model.py, ConvStem), on one
view of each of many layouts (as `egolake vlm-pretrain --views-per-episode 1` renders them), and tested on the expert
episodes of fresh layouts: the RMS error of the food's mean image position in pixels, over all moments, at an
episode's first steps (the arm still at home) and later.

The read-out is a spatial softmax over the tower's tokens: per food, each token gives a logit and an offset within
its patch, and the position is the softmax-weighted patch centre plus offset. Both foods are read in every view,
so the gripper over one of them does not give the other away. This measures what a tower of this shape resolves
when it is trained for it, not a VLM's grounding (bench/vlm_grounding_probe.py; docs/experiments.md, session 20).

Usage: MUJOCO_GL=egl python bench/tower_localization.py [--preset small] [--stems patch,conv]
       [--layouts-per-task 1500] [--test-episodes-per-task 10] [--steps 2000] [--batch 64] [--seed 0]
Prints, per stem: seconds per training step, the last 100 steps' mean loss, the held-out errors, and the at-start
error and step time as ratios to the first stem's (the baseline, trained in the same process on the same views)."""
from __future__ import annotations

import argparse
import os
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import torch
from rich.progress import Progress
from torch import nn

os.environ.setdefault("MUJOCO_GL", "egl")
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from tasks.evaluate.task import resolve_suite  # noqa: E402
from tasks.policy.config import preset  # noqa: E402
from tasks.policy.data import to_model_images  # noqa: E402
from tasks.policy.model import STEMS, build_vlm  # noqa: E402
from tasks.vlm.pretrain import SpatialSoftmax, grounding_targets  # noqa: E402
from tasks.vlm.scene_views import CLASSES, HOME_STEPS, SceneViews, render_views  # noqa: E402

THIRD_PERSON = 0  # the camera slot read


def food_targets(views: SceneViews, foods: list[str]) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """The third-person images in [-1, 1], every food's mean position (N, foods, 2) and whether it is in view."""
    labels = torch.from_numpy(views.labels[:, THIRD_PERSON:THIRD_PERSON + 1])
    classes = torch.tensor([CLASSES.index(f) for f in foods]).expand(len(labels), -1)
    xy, visible = grounding_targets(labels, classes)
    images = torch.from_numpy(to_model_images(views.images[:, THIRD_PERSON:THIRD_PERSON + 1]))[:, 0]
    return images, xy[:, :, 0], visible[:, :, 0]


def train_tower(stem: str, args, train: tuple, progress: Progress) -> tuple[nn.Module, float, float]:
    """(tower with its read-out, seconds per step, mean loss of the last 100 steps)."""
    base = preset(args.preset)
    cfg = replace(base, vision=replace(base.vision, stem=stem))
    torch.manual_seed(args.seed)
    grid = cfg.vision.image_size // cfg.vision.patch_size
    tower = build_vlm(cfg).model.vision_tower
    readout = SpatialSoftmax(cfg.vision.hidden_size, grid, train[1].shape[1])
    net = nn.Sequential(tower, readout)
    optimizer = torch.optim.AdamW(net.parameters(), lr=args.lr)
    generator = torch.Generator().manual_seed(args.seed)
    images, xy, visible = train
    losses = []
    bar = progress.add_task(f"train {stem}", total=args.steps)
    start = time.perf_counter()
    for _ in range(args.steps):
        rows = torch.randint(len(images), (args.batch,), generator=generator)
        predicted = readout(tower(pixel_values=images[rows]).last_hidden_state)
        error = ((predicted - xy[rows]) ** 2).sum(-1) * visible[rows]
        loss = error.sum() / visible[rows].sum().clamp(min=1)
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        optimizer.step()
        losses.append(loss.item())
        progress.advance(bar)
    return net.eval(), (time.perf_counter() - start) / args.steps, float(np.mean(losses[-100:]))


def held_out_errors(net: nn.Module, test: tuple, views: SceneViews, foods: list[str], image_size: int) -> dict:
    """RMS x and y error in pixels of the task's own food, over moments where it is in view: all, start, later."""
    images, xy, visible = test
    tower, readout = net
    with torch.no_grad():
        predicted = torch.cat([readout(tower(pixel_values=images[i:i + 256]).last_hidden_state)
                               for i in range(0, len(images), 256)])
    food = torch.tensor([foods.index(views.tasks[t].food) for t in views.task_index])
    rows = torch.arange(len(food))
    pixels = ((predicted[rows, food] - xy[rows, food]) * image_size / 2).numpy()
    shown = visible[rows, food].numpy()
    at_start = views.step < HOME_STEPS
    parts = {"all": shown, "at start": shown & at_start, "later": shown & ~at_start}
    return {name: np.sqrt((pixels[mask] ** 2).mean(0)) if mask.any() else np.full(2, np.nan)
            for name, mask in parts.items()}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--preset", default="small")
    p.add_argument("--stems", default="patch,conv", help=f"comma-separated, the first is the baseline: {STEMS}")
    p.add_argument("--layouts-per-task", type=int, default=1500, help="training layouts, one view each")
    p.add_argument("--test-episodes-per-task", type=int, default=10, help="fresh layouts, a view every 2 steps")
    p.add_argument("--steps", type=int, default=2000)
    p.add_argument("--batch", type=int, default=64)
    p.add_argument("--lr", type=float, default=1e-3)
    p.add_argument("--seed", type=int, default=0, help="training layouts and initialization; test layouts: seed + 999")
    args = p.parse_args(argv)
    stems = args.stems.split(",")
    unknown = sorted(set(stems) - set(STEMS))
    if unknown:
        raise SystemExit(f"--stems: unknown {unknown}; choose from {', '.join(STEMS)}")

    vision = preset(args.preset).vision
    grid = vision.image_size // vision.patch_size
    tasks = resolve_suite("aloha")
    foods = sorted({task.food for task in tasks})
    with Progress() as progress:
        start = time.perf_counter()
        bar = progress.add_task("render", total=(args.layouts_per_task + args.test_episodes_per_task) * len(tasks))
        tick = lambda: progress.advance(bar)  # noqa: E731
        train_views = render_views(tasks, args.layouts_per_task, args.seed, vision.image_size, grid, tick,
                                   views_per_episode=1)
        test_views = render_views(tasks, args.test_episodes_per_task, args.seed + 999, vision.image_size, grid, tick)
        render_s = time.perf_counter() - start
        train, test = food_targets(train_views, foods), food_targets(test_views, foods)
        results = {}
        for stem in stems:
            net, step_s, loss = train_tower(stem, args, train, progress)
            results[stem] = (step_s, loss, held_out_errors(net, test, test_views, foods, vision.image_size))

    starts = int((test_views.step < HOME_STEPS).sum())
    print(f"{len(train_views.images)} training views of {args.layouts_per_task} layouts per task and "
          f"{len(test_views.images)} test moments ({starts} at start) of {args.test_episodes_per_task} fresh episodes "
          f"per task rendered in {render_s:.0f} s; {args.preset} tower, {args.steps} steps at batch {args.batch}")
    print("food third-person, held-out RMS px (x / y); ratios: at-start error and step time to the first stem's")
    print(f"{'stem':6s} {'s/step':>7s} {'loss':>8s} {'all':>11s} {'at start':>11s} {'later':>11s} "
          f"{'start ratio':>11s} {'time ratio':>10s}")
    base_step, _, base_errors = results[stems[0]]
    for stem in stems:
        step_s, loss, errors = results[stem]
        cells = " ".join(f"{errors[part][0]:5.1f} {errors[part][1]:5.1f}" for part in ("all", "at start", "later"))
        start_ratio = float(np.linalg.norm(errors["at start"]) / np.linalg.norm(base_errors["at start"]))
        print(f"{stem:6s} {step_s:7.3f} {loss:8.4f} {cells} {start_ratio:11.2f} {step_s / base_step:10.2f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
