"""The sim-pretrained VLM: a preset's PaliGemma that learned to see the evaluation scenes and to find the objects an
instruction names, saved as a local folder that `--vlm PATH` loads and keeps frozen, as the paper keeps PaliGemma
frozen.

Why: the paper's VLM comes pre-trained; none can be downloaded here. A random-initialized VLM's frozen features
carry too little for the action expert to find an object, and training its tower along with the expert
(`--train-vision`) learns vision from a few thousand demo frames, slowly (docs/policy.md). This stand-in is trained
once, on labelled renders of the scenes (tasks/vlm/scene_views.py), with two heads that are dropped afterwards:
- seeing: on every image token (the projector's output), each class's share of its patch (soft cross-entropy)
  and the mean image position of that class's pixels in it (squared error weighted by the share);
- grounding, as PaliGemma's detection pre-training: given both cameras and the task's instruction, the LM's last
  layer's value vector at the prompt's last token predicts where the instruction's object and target are in each
  camera and whether they are in view. The expert attends to exactly these values (pi0's shared attention), so
  what the VLM found is there for it to read.
With `locate`, a third head (SpatialSoftmax) places every object in view in each image from the image tokens. With
`tower_steps`, the tower and projector first train alone on seeing and locating, the LM left out of the step.
"""
from __future__ import annotations

import json
import shutil
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, replace
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F

from egolake.errors import EgolakeError
from tasks.evaluate.task import resolve_suite
from tasks.policy.config import preset
from tasks.policy.data import to_model_images
from tasks.policy.tokenizer import make_tokenizer
from tasks.policy.model import VLM_RECORD, Pi0
from tasks.vlm.scene_views import BACKGROUND, CLASSES, ROBOT, render_views

VALIDATION_SHARE = 0.1


@dataclass(frozen=True)
class VisionPretrainConfig:
    preset: str = "small"
    suite: str = "all"  # the evaluation suite whose scenes are rendered
    episodes_per_task: int = 10
    views_per_episode: int = 0  # 0: a view every 2 steps; k: k views at random steps (many layouts, cheaply)
    free_arm_share: float = 0.0  # with k > 0: the share of layouts seen at their start with the arm anywhere
    image_size: int = 0  # the tower's input and patch size; 0: the preset's. A VLM keeps its own (config_for_vlm),
    patch_size: int = 0  # so a finer grid reaches every policy that loads it
    stem: str | None = None  # 'patch' or 'conv' (VisionConfig.stem); None: the preset's. Kept by the VLM as well
    locate: bool = False  # also read every object's position from the image tokens (SpatialSoftmax) and train it
    tower_steps: int = 0  # steps that train the tower alone (seeing, locating) before `steps` of all heads
    steps: int = 1500
    batch: int = 64
    lr: float = 1e-3
    seed: int = 0


@dataclass
class VisionPretrainResult:
    out: str
    views: int  # moments, each seen by both cameras
    episodes: int
    render_s: float
    train_s: float
    # (step, class, position, grounding, locating loss) on held-out moments; locating 0 unless `locate`
    val_loss: list[tuple[int, float, float, float, float]]
    label_entropy: float  # the class loss's floor: the labels' own entropy
    object_accuracy: float  # held-out patches whose majority class is an object or the robot, classified right
    position_rms: float  # held-out RMS error of the classes' mean pixel positions (image coordinates, [-1, 1])


POSITION_WEIGHT = 10.0  # squared position errors (seeing, locating) of ~0.1 (a twentieth of the image) weigh as a class
VISIBLE_SHARE = 1e-3  # an object is in view when at least this share of the image's pixels shows it


def _soft_cross_entropy(logits: torch.Tensor, shares: torch.Tensor) -> torch.Tensor:
    return -(shares * F.log_softmax(logits, dim=-1)).sum(-1).mean()


def _view_loss(outputs: torch.Tensor, labels: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """(class loss, position loss) of patch-head outputs (..., T, 3C) against labels (..., T, 3, C)."""
    classes = len(CLASSES)
    shares, positions = labels[..., 0, :], labels[..., 1:, :]
    predicted = outputs[..., classes:].unflatten(-1, (2, classes))
    position = ((predicted - positions) ** 2).sum(-2) * shares
    return _soft_cross_entropy(outputs[..., :classes], shares), position.sum(-1).mean()


class SpatialSoftmax(torch.nn.Module):
    """Where each of K objects is, read from a grid of tokens: per object, every token gives a logit and an offset
    within its patch, and the position is the softmax-weighted patch centre plus offset (a spatial softmax over
    tokens, as the reference policy's CNN reads keypoints)."""

    def __init__(self, width: int, grid: int, objects: int):
        super().__init__()
        self.objects, self.grid = objects, grid
        self.head = torch.nn.Linear(width, objects * 3)
        centres = (torch.arange(grid) + 0.5) * 2 / grid - 1  # patch centres in image coordinates [-1, 1]
        y, x = torch.meshgrid(centres, centres, indexing="ij")
        self.register_buffer("centres", torch.stack([x.flatten(), y.flatten()], -1))  # (tokens, 2), row-major

    def forward(self, tokens: torch.Tensor) -> torch.Tensor:
        """(B, grid * grid, width) -> (B, K, 2)."""
        out = self.head(tokens).unflatten(-1, (self.objects, 3))
        weight = F.softmax(out[..., 0], dim=1)
        position = self.centres[None, :, None] + torch.tanh(out[..., 1:]) / self.grid
        return (weight[..., None] * position).sum(1)


def grounding_targets(labels: torch.Tensor, objects: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Where each named object is in each camera: labels (N, cameras, T, 3, C), objects (N, K) class indices ->
    positions (N, K, cameras, 2) (the mean image position of its pixels) and in-view flags (N, K, cameras)."""
    picked = torch.gather(labels, 4, objects[:, None, None, None, :].expand(*labels.shape[:4], objects.shape[1]))
    share = picked[:, :, :, 0]  # (N, cameras, T, K)
    total = share.sum(2)  # the object's share of the whole image, times the number of patches
    position = (picked[:, :, :, 1:] * share[:, :, :, None]).sum(2) / total[:, :, None].clamp(min=1e-9)
    visible = total / labels.shape[2] >= VISIBLE_SHARE
    return position.permute(0, 3, 1, 2), visible.permute(0, 2, 1)


def pretrain_vision(cfg: VisionPretrainConfig, out: str | Path,
                    on_progress: Callable[[str, int, int], None] | None = None) -> VisionPretrainResult:
    """Render the views, train the VLM on them, save it under `out` (which must not exist)."""
    out = Path(out)
    if out.exists():
        raise EgolakeError(f"{out} exists; choose a new --out folder")
    policy = preset(cfg.preset)
    image_size, patch_size = cfg.image_size or policy.vision.image_size, cfg.patch_size or policy.vision.patch_size
    if image_size % patch_size:
        raise EgolakeError(f"image size {image_size} is not a multiple of the patch size {patch_size}")
    policy = replace(policy, vision=replace(policy.vision, image_size=image_size, patch_size=patch_size,
                                            stem=cfg.stem or policy.vision.stem))
    grid = image_size // patch_size
    tasks = resolve_suite(cfg.suite)
    progress = on_progress or (lambda *_: None)

    start = time.perf_counter()
    rendered = 0

    def one_episode() -> None:
        nonlocal rendered
        rendered += 1
        progress("render", rendered, cfg.episodes_per_task * len(tasks))

    views = render_views(tasks, cfg.episodes_per_task, cfg.seed, policy.vision.image_size, grid, one_episode,
                         cfg.views_per_episode, cfg.free_arm_share)
    render_s = time.perf_counter() - start
    images = torch.from_numpy(to_model_images(views.images))  # (N, cameras, 3, S, S)
    labels = torch.from_numpy(views.labels)
    tokenizer = make_tokenizer(policy.tokenizer, policy.max_tokens)
    prompts = [tokenizer.encode(task.instruction) for task in views.tasks]
    tokens = torch.from_numpy(np.stack([prompts[i][0] for i in views.task_index]))
    token_mask = torch.from_numpy(np.stack([prompts[i][1] for i in views.task_index]))
    objects = torch.tensor([[CLASSES.index(views.tasks[i].food), CLASSES.index(views.tasks[i].container)]
                            for i in views.task_index])
    target_xy, target_visible = grounding_targets(labels, objects)
    every_object = torch.arange(ROBOT + 1, len(CLASSES)).expand(len(labels), -1)
    object_xy, object_visible = grounding_targets(labels, every_object) if cfg.locate else (None, None)

    generator = torch.Generator().manual_seed(cfg.seed)
    torch.manual_seed(cfg.seed)
    model = Pi0(replace(policy, train_vision=True))  # its prefix (prefix_cache) then runs with gradients in training
    model.vlm.requires_grad_(True)
    cameras = images.shape[1]
    patch_head = torch.nn.Linear(policy.lm.width, 3 * len(CLASSES))  # per class: share logit, mean x, mean y
    kv_width = policy.lm.num_kv_heads * policy.lm.head_dim
    outputs_per_object = cameras * 3  # per camera: x, y, in-view logit
    grounding_head = torch.nn.Linear(kv_width, objects.shape[1] * outputs_per_object)
    locating_head = SpatialSoftmax(policy.lm.width, grid, every_object.shape[1]) if cfg.locate else None
    trained = [*model.vlm.parameters(), *patch_head.parameters(), *grounding_head.parameters(),
               *(locating_head.parameters() if locating_head is not None else ())]
    optimizer = torch.optim.AdamW(trained, lr=cfg.lr, weight_decay=1e-4)
    order = torch.randperm(len(images), generator=generator)
    split = max(1, int(len(order) * VALIDATION_SHARE))
    held_out, train_rows = order[:split], order[split:]
    if len(train_rows) == 0:
        raise EgolakeError(f"{len(images)} views are too few to train on; raise --episodes-per-task")

    def losses(rows: torch.Tensor, ground: bool = True) -> tuple[torch.Tensor, ...]:
        """(class, position, grounding, locating) losses of the moments `rows`; grounding 0 without `ground`, which
        then leaves the LM out of the forward pass."""
        b = len(rows)
        image_tokens = model.embed_images(images[rows])  # once for every head: the grounding's prefix reuses them
        per_image = image_tokens.unflatten(1, (cameras, -1)).flatten(0, 1)  # (B * cameras, tokens, width)
        class_loss, position_loss = _view_loss(patch_head(per_image), labels[rows].flatten(0, 1))
        locating = torch.zeros(())
        if locating_head is not None:  # every object in view, whatever the instruction: none is found by another
            located = locating_head(per_image).unflatten(0, (b, cameras)).transpose(1, 2)  # (B, K, cameras, 2)
            seen = object_visible[rows]
            locating = (((located - object_xy[rows]) ** 2).sum(-1) * seen).sum() / seen.sum().clamp(min=1)
        if not ground:
            return class_loss, position_loss, torch.zeros(()), locating
        kv, valid = model.prefix_cache(images[rows], torch.ones(b, cameras, dtype=torch.bool), tokens[rows],
                                       token_mask[rows], image_tokens)
        last_token = valid.long().cumsum(1).argmax(1)  # the prompt's last real token
        values = kv[-1][1].transpose(1, 2).flatten(2)[torch.arange(b), last_token]  # (B, kv heads * head dim)
        out = grounding_head(values).unflatten(-1, (objects.shape[1], cameras, 3))
        visible = target_visible[rows]
        xy_error = ((out[..., :2] - target_xy[rows]) ** 2).sum(-1)
        grounding = ((xy_error * visible).sum() / visible.sum().clamp(min=1)
                     + F.binary_cross_entropy_with_logits(out[..., 2], visible.float()))
        return class_loss, position_loss, grounding, locating

    val_loss: list[tuple[int, float, float, float, float]] = []

    def validate(step: int) -> None:
        model.eval()
        with torch.no_grad():
            val_loss.append((step, *(float(x) for x in losses(held_out))))

    start = time.perf_counter()
    validate(0)
    total_steps = cfg.tower_steps + cfg.steps
    for step in range(1, total_steps + 1):
        rows = train_rows[torch.randint(len(train_rows), (cfg.batch,), generator=generator)]
        model.train()
        # the tower first learns to see, as PaliGemma's SigLIP is trained before it is joined to the LM: the
        # grounding then starts from tokens that place the objects rather than from random ones
        class_loss, position_loss, grounding, locating = losses(rows, ground=step > cfg.tower_steps)
        optimizer.zero_grad(set_to_none=True)
        (class_loss + POSITION_WEIGHT * (position_loss + locating) + grounding).backward()
        optimizer.step()
        progress("train", step, total_steps)
        if step % max(1, total_steps // 10) == 0 or step == total_steps:
            validate(step)
    train_s = time.perf_counter() - start

    model.eval()
    with torch.no_grad():
        outputs = patch_head(model.embed_images(images[held_out]))  # (N, cameras * tokens, 3C)
        predicted = outputs[..., : len(CLASSES)].argmax(-1).view(-1, grid * grid)  # per image, as the labels
    shares = labels[held_out].flatten(0, 1)[..., 0, :]
    majority = shares.argmax(-1)
    objects_shown = majority != BACKGROUND
    accuracy = (float((predicted[objects_shown] == majority[objects_shown]).float().mean()) if objects_shown.any()
                else float("nan"))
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

