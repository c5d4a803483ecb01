"""Labelled views of the evaluation scenes, the data of the sim-pretrained VLM (tasks/vlm/pretrain.py).

Along scripted-expert episodes of the evaluation tasks (the layouts, arm poses and grasps a policy will see), both
cameras are rendered with MuJoCo's segmentation pass beside the RGB image; every pixel's geom is mapped to a class
(its object, the robot, else background) and the classes' pixel shares are pooled over the vision tower's patch
grid, with where each class's pixels lie: their mean image coordinates in the patch (so that a token says not only
what it shows but where, finer than its patch, and the expert can read positions off the tokens' values, which
carry no position of their own). The images are resized to the policy's image size exactly as observations are at evaluation
(tasks/policy/inference.py), so the tower learns on what it will be shown."""
from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import mujoco
import numpy as np
import torch

from tasks.evaluate.env import CAMERAS, PickPlaceEnv
from tasks.evaluate.expert import ExpertNoise, ScriptedExpert, rot_z
from tasks.evaluate.rollout import rollout_seed
from tasks.evaluate.task import Task
from tasks.policy.data import resize_frames
from tasks.scene.assets import ALL_OBJECTS, body_name

BACKGROUND, ROBOT = 0, 1
CLASSES = ("background", "robot", *sorted(ALL_OBJECTS))
ROBOT_ROOT = "robot_base"
RENDER_SIZE = 224  # the env's observation size: views are rendered as observations are, then resized
EVERY = 2  # steps between two views of an episode (neighbouring control steps look nearly the same)
EPISODE_STEPS = 40  # an expert episode's length, about: where views at random steps are drawn
# where a free arm's end effector is put (x, y, z in m): over the whole table, wider than the objects' region, from
# just above the foods to well above the containers
FREE_ARM_REGION = ((0.2, 0.75), (-0.4, 0.4), (0.05, 0.3))
FREE_ARM_TRIES, FREE_ARM_SOLVES, FREE_ARM_REACHED = 10, 5, 0.01
HOME_STEPS = 4  # an expert episode's first control steps: its arm has not left home yet


@dataclass
class SceneViews:
    """N moments of expert episodes, each seen by both cameras (the policy's two image slots, in order)."""
    images: np.ndarray  # (N, cameras, S, S, 3) uint8 at the policy's image size
    labels: np.ndarray  # (N, cameras, G*G, 3, len(CLASSES)) float32: per patch and class, the share of its pixels
    # and their mean x, y (image coordinates in [-1, 1]; 0 where the class is absent)
    task_index: np.ndarray  # (N,) the moment's task in `tasks`
    episode_index: np.ndarray  # (N,) the moment's episode within its task (0 .. episodes per task - 1)
    step: np.ndarray  # (N,) the moment's control step in its episode
    tasks: list[Task]
    episodes: int


def geom_classes(model: mujoco.MjModel) -> np.ndarray:
    """The class of every geom: the object whose root body holds it, the robot, else background."""
    objects = {body_name(name): CLASSES.index(name) for name in ALL_OBJECTS}
    classes = np.full(model.ngeom, BACKGROUND, dtype=np.int64)
    for geom in range(model.ngeom):
        body = model.geom_bodyid[geom]
        while model.body_parentid[body] != 0:
            body = model.body_parentid[body]
        name = model.body(body).name
        classes[geom] = ROBOT if name == ROBOT_ROOT else objects.get(name, BACKGROUND)
    return classes


def patch_labels(pixel_classes: np.ndarray, grid: int) -> np.ndarray:
    """(H, W) class indices -> (grid*grid, 3, len(CLASSES)): per patch (row-major, as the tower's patches) and
    class, the share of the patch's pixels and their mean x, y in image coordinates [-1, 1] (0 where absent).
    A pixel belongs to the patch its centre falls in."""
    h, w = pixel_classes.shape
    rows, cols = np.divmod(np.arange(h * w), w)
    patch = (rows * grid // h) * grid + cols * grid // w
    bins = patch * len(CLASSES) + pixel_classes.ravel()
    size = grid * grid * len(CLASSES)
    counts = np.bincount(bins, minlength=size).astype(np.float64)
    x = np.bincount(bins, weights=np.linspace(-1, 1, w)[cols], minlength=size)
    y = np.bincount(bins, weights=np.linspace(-1, 1, h)[rows], minlength=size)
    per_patch = np.bincount(patch, minlength=grid * grid).astype(np.float64)
    present = np.maximum(counts, 1)
    labels = np.stack([counts / np.repeat(per_patch, len(CLASSES)), x / present, y / present])
    return labels.reshape(3, grid * grid, len(CLASSES)).transpose(1, 0, 2).astype(np.float32)


class _Segmenter:
    def __init__(self, env: PickPlaceEnv):
        self.renderer = mujoco.Renderer(env.model, RENDER_SIZE, RENDER_SIZE)
        self.renderer.enable_segmentation_rendering()
        self.classes = geom_classes(env.model)

    def __call__(self, env: PickPlaceEnv, camera: str) -> np.ndarray:
        self.renderer.update_scene(env.data, camera=CAMERAS[camera])
        geom_ids = self.renderer.render()[..., 0]  # -1 where no geom (the sky)
        return np.where(geom_ids >= 0, self.classes[np.clip(geom_ids, 0, None)], BACKGROUND)


def move_arm_anywhere(env: PickPlaceEnv, rng: np.random.Generator) -> None:
    """Put the end effector at a random point of FREE_ARM_REGION, pointing down at a random yaw, by inverse
    kinematics and forward kinematics only: a pose to be seen, not a step of the physics. A point the solver does
    not reach within FREE_ARM_REACHED is drawn again; after FREE_ARM_TRIES the last pose reached is kept (the arm
    is still over the table, only not where drawn)."""
    start, (_, down) = env.data.qpos.copy(), env.ee_pose()
    for _ in range(FREE_ARM_TRIES):
        target = np.array([rng.uniform(low, high) for low, high in FREE_ARM_REGION])
        target_mat = rot_z(rng.uniform(-np.pi / 2, np.pi / 2)) @ down
        qpos = start.copy()
        for _ in range(FREE_ARM_SOLVES):  # one solve's iterations do not reach across the table from home
            qpos[env.arm_qpos] = env.ik.solve(qpos, target, target_mat)
        env.data.qpos[:] = qpos
        mujoco.mj_forward(env.model, env.data)
        if np.linalg.norm(env.ee_pose()[0] - target) < FREE_ARM_REACHED:
            return


def render_views(tasks: list[Task], episodes_per_task: int, seed: int, image_size: int, grid: int,
                 on_episode: Callable[[], None] | None = None, views_per_episode: int = 0,
                 free_arm_share: float = 0.0) -> SceneViews:
    """Views of `episodes_per_task` scripted-expert episodes per task (each in its own layout): every EVERY-th
    step, or, with `views_per_episode` k > 0, at up to k steps drawn at random (seeded by the episode) among the
    first EPISODE_STEPS, the episode cut short after the last of them. One view of each of many layouts costs a
    few physics steps and one render instead of a whole rendered episode, and a tower trained on thousands of
    layouts must locate the objects instead of telling a few hundred layouts apart (docs/experiments.md).

    With `free_arm_share` p (and k > 0), a share p of the layouts (drawn by the episode's seed) is seen instead k
    times at its start, the arm each time at a random pose over the table (`move_arm_anywhere`): along the
    expert's episodes the gripper is over the food most of the time, and a VLM trained only on those finds the
    food by finding the gripper, which tells a policy nothing about where to go."""
    if free_arm_share and not views_per_episode:
        raise ValueError("a free arm's views need views_per_episode > 0")
    images, labels, task_index, episode_index, steps = [], [], [], [], []

    def view(env: PickPlaceEnv, segment: _Segmenter, index: int, episode: int, step: int) -> None:
        observation = env.observation(images=True)
        frames = torch.from_numpy(np.stack([observation[c] for c in env.cameras])).permute(0, 3, 1, 2)
        images.append(resize_frames(frames.float() / 255.0, image_size))
        labels.append(np.stack([patch_labels(segment(env, camera), grid) for camera in env.cameras]))
        task_index.append(index)
        episode_index.append(episode)
        steps.append(step)

    for index, task in enumerate(tasks):
        env = PickPlaceEnv(task, image_size=RENDER_SIZE, render_observations=False)
        segment = _Segmenter(env)
        for episode in range(episodes_per_task):
            episode_seed = rollout_seed(seed, task.name, episode)
            env.reset(seed=episode_seed)
            arm_rng = np.random.default_rng([episode_seed, 2]) if free_arm_share else None
            if arm_rng is not None and arm_rng.random() < free_arm_share:
                for _ in range(views_per_episode):
                    move_arm_anywhere(env, arm_rng)
                    view(env, segment, index, episode, 0)
                if on_episode:
                    on_episode()
                continue
            expert = ScriptedExpert(ExpertNoise())
            expert.reset(env, episode_seed)
            if views_per_episode:
                wanted = set(np.random.default_rng([episode_seed, 1]).integers(0, EPISODE_STEPS,
                                                                               views_per_episode).tolist())
                last = max(wanted)
            done, step = False, 0
            while True:
                if views_per_episode:  # an episode that ends before a drawn step is seen once at its end
                    due = step in wanted or (done and step < last)
                else:
                    due = not done and step % EVERY == 0
                if due:
                    view(env, segment, index, episode, step)
                if done or (views_per_episode and step == last):
                    break
                _, _, terminated, truncated, _ = env.step(expert.act())
                step += 1
                done = terminated or truncated or (expert.finished and env.score.success)
            if on_episode:
                on_episode()
        segment.renderer.close()
        env.close()
    return SceneViews(np.stack(images), np.stack(labels), np.array(task_index), np.array(episode_index),
                      np.array(steps), list(tasks), episodes_per_task * len(tasks))
