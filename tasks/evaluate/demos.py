"""Scripted-expert demonstrations recorded as a LeRobotDataset v3.0 with Bridge-like features, for post-training
(the paper collected 25 successful rollouts per task). Only successful episodes are kept; each frame pairs the
observation before an action with that action, and carries the task's instruction as its LeRobot task string."""
from __future__ import annotations

import os
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from egolake.errors import EgolakeError
from tasks.evaluate.env import ACTION_NAMES, CONTROL_HZ, STATE_NAMES, PickPlaceEnv
from tasks.evaluate.expert import ExpertNoise, ScriptedExpert
from tasks.evaluate.rollout import rollout_seed
from tasks.evaluate.task import Task

IMAGE_KEYS = {"image": "observation.images.image", "wrist_image": "observation.images.wrist_image"}
ROBOT_TYPE = "egolake_sim_arm6"
ATTEMPTS_PER_DEMO = 3  # give up on a task after this many attempts per requested demo


def demo_features(image_size: int = 224) -> dict:
    image = {"dtype": "video", "shape": (image_size, image_size, 3), "names": ["height", "width", "channels"]}
    return {
        **{key: dict(image) for key in IMAGE_KEYS.values()},
        "observation.state": {"dtype": "float32", "shape": (len(STATE_NAMES),), "names": list(STATE_NAMES)},
        "action": {"dtype": "float32", "shape": (len(ACTION_NAMES),), "names": list(ACTION_NAMES)},
    }


@dataclass
class DemoSummary:
    root: str
    episodes: dict[str, int] = field(default_factory=dict)  # task name -> successful episodes recorded
    attempts: dict[str, int] = field(default_factory=dict)
    frames: int = 0


def expert_episode(env: PickPlaceEnv, seed: int, noise: float) -> tuple[list[dict], bool]:
    """One expert rollout with rendered observations: (frames as LeRobot dicts, success)."""
    observation, _ = env.reset(seed=seed)
    expert = ScriptedExpert(ExpertNoise(scale=noise))
    expert.reset(env, seed)
    frames, done = [], False
    while not done:
        action = expert.act()
        frames.append({
            **{IMAGE_KEYS[k]: observation[k] for k in IMAGE_KEYS},
            "observation.state": observation["state"],
            "action": action.astype(np.float32),
            "task": env.task.instruction,
        })
        observation, _, terminated, truncated, _ = env.step(action)
        done = terminated or truncated
    return frames, env.score.success


def record_demos(root: str | Path, tasks: list[Task], per_task: int, seed: int, *, noise: float = 1.0,
                 repo_id: str = "egolake/sim_pick_place", vcodec: str = "libsvtav1",
                 on_episode: Callable[[str, bool], None] | None = None) -> DemoSummary:
    import datasets
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    datasets.disable_progress_bars()  # one progress bar for the recording, not one per saved episode
    os.environ.setdefault("SVT_LOG", "1")  # the AV1 encoder otherwise prints its configuration for every video
    root = Path(root)
    if root.exists():
        raise EgolakeError(f"{root} exists; choose a new --out folder (or pass --overwrite)")
    dataset = LeRobotDataset.create(repo_id=repo_id, fps=CONTROL_HZ, features=demo_features(), root=root,
                                    robot_type=ROBOT_TYPE, use_videos=True, vcodec=vcodec)
    summary = DemoSummary(str(root))
    try:
        for task in tasks:
            env = PickPlaceEnv(task, render_observations=True)
            kept = attempt = 0
            while kept < per_task:
                if attempt >= ATTEMPTS_PER_DEMO * per_task:
                    raise EgolakeError(f"{task.name}: only {kept}/{per_task} successful demos in {attempt} attempts")
                frames, success = expert_episode(env, rollout_seed(seed, task.name, attempt), noise)
                attempt += 1
                if success:
                    for frame in frames:
                        dataset.add_frame(frame)
                    dataset.save_episode()
                    kept += 1
                    summary.frames += len(frames)
                if on_episode:
                    on_episode(task.name, success)
            summary.episodes[task.name], summary.attempts[task.name] = kept, attempt
            env.close()
    finally:
        dataset.finalize()
    return summary
