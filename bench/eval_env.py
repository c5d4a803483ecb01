"""Evaluation-environment benchmark: control steps per second with and without rendering (two 224x224 cameras),
their ratio, and rollouts per minute of a policy (the scripted expert, or e.g. a post-trained checkpoint) with 1 and 2
worker processes, and their ratio.
Usage: MUJOCO_GL=egl python bench/eval_env.py [--steps 300] [--rollouts 200] [--task carrot-pot]
       [--policy checkpoint:RUN/step-006000]"""
from __future__ import annotations

import argparse
import os
import time

import numpy as np

os.environ.setdefault("MUJOCO_GL", "egl")

from tasks.evaluate.env import PickPlaceEnv  # noqa: E402
from tasks.evaluate.rollout import plan_rollouts, run_rollouts  # noqa: E402
from tasks.evaluate.task import TASKS, TASKS_BY_NAME  # noqa: E402


def steps_per_second(task: str, render: bool, steps: int) -> float:
    """Random-walk actions with the gripper opening and closing; the env is reset whenever an episode ends."""
    env = PickPlaceEnv(TASKS_BY_NAME[task], render_observations=render)
    rng = np.random.default_rng(0)
    env.reset(seed=0)
    env.step(env.action_space.sample())  # warm up (renderer creation)
    start = time.perf_counter()
    for i in range(steps):
        action = rng.uniform(env.action_space.low, env.action_space.high)
        _, _, terminated, truncated, _ = env.step(action)
        if terminated or truncated:
            env.reset(seed=i)
    elapsed = time.perf_counter() - start
    env.close()
    return steps / elapsed


def rollouts_per_minute(policy: str, rollouts: int, workers: int) -> tuple[float, float]:
    specs = plan_rollouts([t.name for t in TASKS], max(1, rollouts // len(TASKS)), run_seed=0)
    start = time.perf_counter()
    results = run_rollouts(policy, specs, workers=workers)
    elapsed = time.perf_counter() - start
    return len(results) / elapsed * 60, float(np.mean([r.score for r in results]))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=300)
    parser.add_argument("--rollouts", type=int, default=200, help="expert rollouts per measurement (all tasks)")
    parser.add_argument("--task", default="carrot-pot")
    parser.add_argument("--policy", default="expert", help="any evaluator policy (default %(default)s)")
    args = parser.parse_args()
    physics = steps_per_second(args.task, render=False, steps=args.steps)
    rendered = steps_per_second(args.task, render=True, steps=args.steps)
    print(f"control steps/s, physics only (10 Hz control, 50 substeps): {physics:8.1f}")
    print(f"control steps/s, rendering image + wrist_image 224x224:       {rendered:8.1f}")
    print(f"ratio rendered / physics-only:                                 {rendered / physics:8.3f}")
    print(f"os.cpu_count() = {os.cpu_count()}; worker start-up (spawn) is included below")
    rates = {}
    for workers in (1, 2):
        rates[workers], score = rollouts_per_minute(args.policy, args.rollouts, workers)
        print(f"{args.policy} rollouts/min, {workers} worker(s): {rates[workers]:8.1f}  (mean score {score:.3f})")
    print(f"ratio 2 workers / 1:                                           {rates[2] / rates[1]:8.3f}")


if __name__ == "__main__":
    main()
