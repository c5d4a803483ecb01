"""The sim-pretrained VLM: a preset's PaliGemma whose vision tower and projector learned to see the evaluation scenes,
saved as a local folder that `--vlm PATH` loads and keeps frozen, as the paper keeps PaliGemma frozen.

Why: the paper's VLM comes pre-trained; none can be downloaded here, and a random-initialized one's frozen image
features carry too little for the action expert to find an object (docs/policy.md). Training the tower along
with the expert (`--train-vision`) learns vision from a few thousand demo frames, slowly, and changes what the
mixtures being compared pre-train. This stand-in pre-trains the tower once, on labelled renders of the scenes
(tasks/vlm/scene_views.py): for every image token, a linear head predicts each class's share of its patch (soft
cross-entropy) and the mean image position of that class's pixels in it (squared error, weighted by the share). The
head is dropped; the LM stays as initialized (the prompt's tokens reach the expert through
it as they do through a random one). Every mixture then post-trains its expert on the same frozen VLM.
"""
from __future__ import annotations

import json
import shutil
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path

import torch
import torch.nn.functional as F

from egolake.errors import EgolakeError
from tasks.evaluate.task import resolve_suite
from tasks.policy.config import preset
from tasks.policy.data import to_model_images
from tasks.policy.model import VLM_RECORD, Pi0
from tasks.vlm.scene_views import BACKGROUND, CLASSES, render_views

VALIDATION_SHARE = 0.1


@dataclass(frozen=True)
class VisionPretrainConfig:
    preset: str = "small"
    suite: str = "all"  # the evaluation suite whose scenes are rendered
    episodes_per_task: int = 10
    steps: int = 1500
    batch: int = 64
    lr: float = 1e-3
    seed: int = 0


@dataclass
class VisionPretrainResult:
    out: str
    views: int
    episodes: int
    render_s: float
    train_s: float
    val_loss: list[tuple[int, float, float]]  # (step, class loss, position loss) on held-out views
    label_entropy: float  # the class loss's floor: the labels' own entropy
    object_accuracy: float  # held-out patches whose majority class is an object or the robot, classified right
    position_rms: float  # held-out RMS error of the classes' mean pixel positions (image coordinates, [-1, 1])


POSITION_WEIGHT = 10.0  # a patch's positions err by ~0.1 (a twentieth of the image) when its classes are right


def _soft_cross_entropy(logits: torch.Tensor, shares: torch.Tensor) -> torch.Tensor:
    return -(shares * F.log_softmax(logits, dim=-1)).sum(-1).mean()


def _view_loss(outputs: torch.Tensor, labels: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """(class loss, position loss) of head outputs (B, T, 3C) against labels (B, T, 3, C)."""
    classes = len(CLASSES)
    shares, positions = labels[:, :, 0], labels[:, :, 1:]
    predicted = outputs[..., classes:].unflatten(-1, (2, classes))
    position = ((predicted - positions) ** 2).sum(2) * shares
    return _soft_cross_entropy(outputs[..., :classes], shares), position.sum(-1).mean()


def pretrain_vision(cfg: VisionPretrainConfig, out: str | Path,
                    on_progress: Callable[[str, int, int], None] | None = None) -> VisionPretrainResult:
    """Render the views, train the tower on them, save the VLM under `out` (which must not exist)."""
    out = Path(out)
    if out.exists():
        raise EgolakeError(f"{out} exists; choose a new --out folder")
    policy = preset(cfg.preset)
    grid = policy.vision.image_size // policy.vision.patch_size
    tasks = resolve_suite(cfg.suite)
    progress = on_progress or (lambda *_: None)

    start = time.perf_counter()
    rendered = 0

    def one_episode() -> None:
        nonlocal rendered
        rendered += 1
        progress("render", rendered, cfg.episodes_per_task * len(tasks))

    views = render_views(tasks, cfg.episodes_per_task, cfg.seed, policy.vision.image_size, grid, one_episode)
    render_s = time.perf_counter() - start
    images = torch.from_numpy(to_model_images(views.images))
    labels = torch.from_numpy(views.labels)

    generator = torch.Generator().manual_seed(cfg.seed)
    torch.manual_seed(cfg.seed)
    model = Pi0(policy)
    tower, projector = model.vlm.model.vision_tower, model.vlm.model.multi_modal_projector
    head = torch.nn.Linear(policy.lm.width, 3 * len(CLASSES))  # per class: share logit, mean x, mean y
    trained = [*tower.parameters(), *projector.parameters(), *head.parameters()]
    for parameter in trained:
        parameter.requires_grad_(True)
    optimizer = torch.optim.AdamW(trained, lr=cfg.lr, weight_decay=1e-4)
    order = torch.randperm(len(images), generator=generator)
    split = max(1, int(len(order) * VALIDATION_SHARE))
    held_out, train_rows = order[:split], order[split:]
    if len(train_rows) == 0:
        raise EgolakeError(f"{len(images)} views are too few to train on; raise --episodes-per-task")

    def outputs(rows: torch.Tensor) -> torch.Tensor:
        return head(projector(tower(pixel_values=images[rows]).last_hidden_state))

    val_loss: list[tuple[int, float, float]] = []

    def validate(step: int) -> None:
        tower.eval()
        with torch.no_grad():
            class_loss, position_loss = _view_loss(outputs(held_out), labels[held_out])
        tower.train()
        val_loss.append((step, float(class_loss), float(position_loss)))

    start = time.perf_counter()
    tower.train()
    validate(0)
    for step in range(1, cfg.steps + 1):
        rows = train_rows[torch.randint(len(train_rows), (cfg.batch,), generator=generator)]
        class_loss, position_loss = _view_loss(outputs(rows), labels[rows])
        optimizer.zero_grad(set_to_none=True)
        (class_loss + POSITION_WEIGHT * position_loss).backward()
        optimizer.step()
        progress("train", step, cfg.steps)
        if step % max(1, cfg.steps // 10) == 0 or step == cfg.steps:
            validate(step)
    train_s = time.perf_counter() - start

    tower.eval()
    with torch.no_grad():
        predicted = outputs(held_out)[..., : len(CLASSES)].argmax(-1)
    shares = labels[held_out][:, :, 0]
    majority = shares.argmax(-1)
    objects = majority != BACKGROUND
    accuracy = float((predicted[objects] == majority[objects]).float().mean()) if objects.any() else float("nan")
    entropy = float(-(shares * shares.clamp(min=1e-12).log()).sum(-1).mean())
    # the RMS position error over the pixels of all classes: sqrt(weighted squared error / pixels)
    position_rms = (val_loss[-1][2] / float(shares.sum(-1).mean())) ** 0.5

    tmp = out.with_name(out.name + ".partial")  # renamed into place once whole: a killed run leaves no VLM
    shutil.rmtree(tmp, ignore_errors=True)
    model.vlm.save_pretrained(tmp)
    result = VisionPretrainResult(str(out), len(images), views.episodes, render_s, train_s, val_loss, entropy,
                                  accuracy, position_rms)
    (tmp / VLM_RECORD).write_text(json.dumps({"tokenizer": policy.tokenizer, "classes": list(CLASSES),
                                          "settings": asdict(cfg), "result": asdict(result)}, indent=2))
    tmp.rename(out)
    return result

