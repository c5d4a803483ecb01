"""Scripted-expert demonstrations, recorded for post-training (the paper collected 25 successful rollouts per task)
as a LeRobotDataset v3.0 with Bridge-like features (`lerobot-v3.0`, through lerobot's API, at the env's 10 Hz), or
as the Bridge-format fixture (`bridge-v2.0`: the IPEC BridgeData V2 port's v2.0 layout at 5 fps, tasks/evaluate/
bridge.py). Only successful episodes are kept; each frame pairs the observation before an action with that action,
and carries the task's instruction as its LeRobot task string. A paper task's episode ends at its success; a
SIMPLER task's (judged at its last step, so the env runs on) ends once the expert has retreated with the object on
its target, so that a demo is not padded with seconds of holding still."""
from __future__ import annotations

import contextlib
import os
import shutil
import uuid
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from egolake.errors import EgolakeError
from tasks.evaluate.bridge import IMAGE_SIZE as BRIDGE_IMAGE_SIZE
from tasks.evaluate.bridge import BridgeV2Writer
from tasks.evaluate.env import ACTION_NAMES, CONTROL_HZ, STATE_NAMES, PickPlaceEnv
from tasks.evaluate.expert import ExpertNoise, ScriptedExpert
from tasks.evaluate.rollout import rollout_seed
from tasks.evaluate.task import Task

IMAGE_KEYS = {"image": "observation.images.image", "wrist_image": "observation.images.wrist_image"}
ROBOT_TYPE = "egolake_sim_arm6"
ATTEMPTS_PER_DEMO = 3  # give up on a task after this many attempts per requested demo
FORMATS = ("lerobot-v3.0", "bridge-v2.0")
IMAGE_SIZES = {"lerobot-v3.0": 224, "bridge-v2.0": BRIDGE_IMAGE_SIZE}


def demo_features(image_size: int = 224, cameras: tuple[str, ...] = tuple(IMAGE_KEYS)) -> dict:
    image = {"dtype": "video", "shape": (image_size, image_size, 3), "names": ["height", "width", "channels"]}
    return {
        **{IMAGE_KEYS[camera]: dict(image) for camera in cameras},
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
    """One expert rollout with rendered observations: (frames {'observation', 'action', 'task'}, success)."""
    observation, _ = env.reset(seed=seed)
    expert = ScriptedExpert(ExpertNoise(scale=noise))
    expert.reset(env, seed)
    frames, done = [], False
    while not done:
        action = expert.act()
        frames.append({"observation": observation, "action": action.astype(np.float32), "task": env.task.instruction})
        observation, _, terminated, truncated, _ = env.step(action)
        done = terminated or truncated or (expert.finished and env.score.success)
    return frames, env.score.success


class LeRobotV3Writer:
    """Episodes through lerobot's own writer, at the env's rate."""

    def __init__(self, root: Path, cameras: tuple[str, ...], image_size: int, repo_id: str, vcodec: str):
        import datasets
        from lerobot.datasets.lerobot_dataset import LeRobotDataset

        datasets.disable_progress_bars()  # one progress bar for the recording, not one per saved episode
        self.cameras = cameras
        self.dataset = LeRobotDataset.create(repo_id=repo_id, fps=CONTROL_HZ, root=root, robot_type=ROBOT_TYPE,
                                             features=demo_features(image_size, cameras), use_videos=True,
                                             vcodec=vcodec)

    def add_episode(self, frames: list[dict]) -> int:
        for frame in frames:
            self.dataset.add_frame({**{IMAGE_KEYS[c]: frame["observation"][c] for c in self.cameras},
                                    "observation.state": frame["observation"]["state"], "action": frame["action"],
                                    "task": frame["task"]})
        self.dataset.save_episode()
        return len(frames)

    def finalize(self) -> None:
        self.dataset.finalize()


def record_demos(root: str | Path, tasks: list[Task], per_task: int, seed: int, *, noise: float = 1.0,
                 format: str = "lerobot-v3.0", cameras: tuple[str, ...] = tuple(IMAGE_KEYS),
                 image_size: int | None = None, repo_id: str = "egolake/sim_pick_place", vcodec: str = "libsvtav1",
                 on_episode: Callable[[str, bool], None] | None = None) -> DemoSummary:
    """`image_size` defaults to the format's (224 px for lerobot-v3.0, 256 px for bridge-v2.0, as the port)."""
    os.environ.setdefault("SVT_LOG", "1")  # the AV1 encoder otherwise prints its configuration for every video
    root = Path(root)
    if root.exists():
        raise EgolakeError(f"{root} exists; choose a new --out folder (or pass --overwrite)")
    if format not in FORMATS:
        raise EgolakeError(f"unknown demo format {format!r}; choose from {', '.join(FORMATS)}")
    unknown = [c for c in cameras if c not in IMAGE_KEYS]
    if unknown or not cameras:
        raise EgolakeError(f"unknown camera(s) {unknown or cameras!r}; choose from {', '.join(IMAGE_KEYS)}")
    image_size = image_size or IMAGE_SIZES[format]
    # Written aside and renamed into place once whole: a killed recording leaves no dataset that a later
    # post-training would read as complete (lerobot writes its episode index at finalize).
    root.parent.mkdir(parents=True, exist_ok=True)
    staging = root.with_name(f".{root.name}.tmp-{uuid.uuid4().hex[:8]}")
    summary = DemoSummary(str(root))
    writer = None
    try:
        writer = (BridgeV2Writer(staging, cameras, image_size, vcodec) if format == "bridge-v2.0"
                  else LeRobotV3Writer(staging, cameras, image_size, repo_id, vcodec))
        for task in tasks:
            env = PickPlaceEnv(task, render_observations=True, image_size=image_size, cameras=cameras)
            kept = attempt = 0
            while kept < per_task:
                if attempt >= ATTEMPTS_PER_DEMO * per_task:
                    raise EgolakeError(f"{task.name}: only {kept}/{per_task} successful demos in {attempt} attempts")
                frames, success = expert_episode(env, rollout_seed(seed, task.name, attempt), noise)
                attempt += 1
                if success:
                    summary.frames += writer.add_episode(frames)
                    kept += 1
                if on_episode:
                    on_episode(task.name, success)
            summary.episodes[task.name], summary.attempts[task.name] = kept, attempt
            env.close()
        writer.finalize()
        os.replace(staging, root)
    except BaseException:
        with contextlib.suppress(Exception):
            if writer is not None:
                writer.finalize()  # lerobot's open meta writers would write their files into the folder at exit
        shutil.rmtree(staging, ignore_errors=True)
        raise
    return summary
