"""Rollouts of a policy on the tasks, in this process or spread over worker processes.

Each rollout's seed derives from (run seed, task, rollout index) alone, so results do not depend on the number of
workers or on scheduling. Workers are spawned (not forked): MuJoCo rendering contexts do not survive a fork.
"""
from __future__ import annotations

import multiprocessing
import os
import sys
from collections.abc import Callable, Iterable
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass

import numpy as np

from tasks.evaluate.task import BRIDGE_TASKS, SIMPLER_TASKS, TASKS, TASKS_BY_NAME

# a task's seed stream is picked by its place here: a new task goes last, so that no task's seeds ever change
SEEDED_TASKS = [t.name for t in (*TASKS, *BRIDGE_TASKS, *SIMPLER_TASKS)]

VIDEO_SIZE = 320


@dataclass(frozen=True)
class RolloutSpec:
    task: str
    rollout: int
    seed: int
    video_path: str | None = None


@dataclass(frozen=True)
class RolloutResult:
    task: str
    instruction: str
    rollout: int
    seed: int
    score: float
    grasped: bool
    placed: bool
    wrong_object: bool
    wrong_container: bool
    steps: int


def rollout_seed(run_seed: int, task_name: str, rollout: int) -> int:
    task_index = SEEDED_TASKS.index(task_name)
    return int(np.random.SeedSequence([run_seed, task_index, rollout]).generate_state(1, dtype=np.uint32)[0])


def plan_rollouts(task_names: Iterable[str], rollouts: int, run_seed: int, video_dir: str | None = None,
                  videos_per_task: int = 1) -> list[RolloutSpec]:
    specs = []
    for name in task_names:
        for i in range(rollouts):
            video = os.path.join(video_dir, f"{name}_{i:04d}.mp4") if video_dir and i < videos_per_task else None
            specs.append(RolloutSpec(name, i, rollout_seed(run_seed, name, i), video))
    return specs


class RolloutRunner:
    """Holds one policy and one env per task (built on first use, from the task's name: any task of
    `TASKS_BY_NAME`, whatever its suite, with that task's scene, scorer and step budget), and runs rollouts."""

    def __init__(self, policy_name: str, policy_options: dict[str, str] | None = None):
        from tasks.evaluate.policies import make_policy

        self.policy = make_policy(policy_name, policy_options)
        self.envs: dict[str, object] = {}

    def _env(self, task: str):
        from tasks.evaluate.env import PickPlaceEnv

        if task not in self.envs:
            # steps render nothing: the policy's observations are rendered when it acts (rendering every step
            # cost 2 camera renders per control step for 1 in n_action_steps read)
            self.envs[task] = PickPlaceEnv(TASKS_BY_NAME[task], render_observations=False)
        return self.envs[task]

    def run(self, spec: RolloutSpec, on_step: Callable[[object, np.ndarray], None] | None = None) -> RolloutResult:
        """One rollout; `on_step(env, action)` is called before each action is applied (diagnostics)."""
        env = self._env(spec.task)
        observation, info = env.reset(seed=spec.seed)
        self.policy.reset(env, spec.seed)
        frames = [env.render("image", VIDEO_SIZE)] if spec.video_path else None
        done = False
        while not done:
            if self.policy.needs_images:
                observation = env.observation(images=True)
            chunk = np.asarray(self.policy.act(observation, env.task.instruction), dtype=np.float32).reshape(-1, 7)
            for action in chunk:
                if on_step is not None:
                    on_step(env, action)
                observation, _, terminated, truncated, info = env.step(action)
                if frames is not None:
                    frames.append(env.render("image", VIDEO_SIZE))
                done = terminated or truncated
                if done:
                    break
        if frames is not None:
            from tasks.video.encode import write_mp4

            write_mp4(spec.video_path, frames, fps=env.metadata["render_fps"])
        return RolloutResult(
            task=spec.task, instruction=env.task.instruction, rollout=spec.rollout, seed=spec.seed,
            score=float(info["score"]), grasped=bool(info["grasped"]), placed=bool(info["placed"]),
            wrong_object=bool(info["wrong_object"]), wrong_container=bool(info["wrong_container"]),
            steps=int(info["steps"]),
        )


_worker_runner: RolloutRunner | None = None


def _init_worker(policy_name: str, policy_options: dict[str, str] | None, threads: int) -> None:
    global _worker_runner
    os.environ.setdefault("MUJOCO_GL", "egl")
    _worker_runner = RolloutRunner(policy_name, policy_options)
    if "torch" in sys.modules:
        # a learned policy: torch would take every core in every worker, and n workers on n cores then spend
        # their time contending for them
        sys.modules["torch"].set_num_threads(threads)


def _run_in_worker(spec: RolloutSpec) -> RolloutResult:
    assert _worker_runner is not None, "worker initializer did not run"
    return _worker_runner.run(spec)


def run_rollouts(policy_name: str, specs: list[RolloutSpec], *, workers: int = 1,
                 policy_options: dict[str, str] | None = None,
                 on_result: Callable[[RolloutResult], None] | None = None) -> list[RolloutResult]:
    """All rollouts of `specs`, returned in spec order whatever the number of workers."""
    results: dict[int, RolloutResult] = {}
    if workers <= 1:
        runner = RolloutRunner(policy_name, policy_options)
        for i, spec in enumerate(specs):
            results[i] = runner.run(spec)
            if on_result:
                on_result(results[i])
    else:
        context = multiprocessing.get_context("spawn")
        threads = max(1, len(os.sched_getaffinity(0)) // workers)
        with ProcessPoolExecutor(workers, mp_context=context, initializer=_init_worker,
                                 initargs=(policy_name, policy_options, threads)) as pool:
            futures = {pool.submit(_run_in_worker, spec): i for i, spec in enumerate(specs)}
            for future in as_completed(futures):
                results[futures[future]] = future.result()
                if on_result:
                    on_result(results[futures[future]])
    return [results[i] for i in range(len(specs))]
