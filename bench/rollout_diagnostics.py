"""Where a policy's rollouts go wrong: for each rollout of a checkpoint (or any evaluator policy) on the paper's
four tasks, the closest horizontal approach of the end effector to the food, the ee height above the food there,
and where the ee was when the policy first commanded the gripper closed. A policy that finds the food but closes
too early or too high differs from one that never goes to it (a blind one closes on the demos' timetable wherever
it is); the success rate alone does not tell them apart.

Usage: MUJOCO_GL=egl python bench/rollout_diagnostics.py --policy checkpoint:RUN/step-001500 [--rollouts 5]
       [--seed 100] [--policy-arg n_action_steps=2]
Prints one line per rollout and per task: score, grasps, median closest approach, rollouts within 2 cm of the
food, and closes commanded more than 5 cm away from it."""
from __future__ import annotations

import argparse
import os
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np

os.environ.setdefault("MUJOCO_GL", "egl")
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from tasks.evaluate.rollout import RolloutRunner, plan_rollouts  # noqa: E402
from tasks.evaluate.task import TASKS  # noqa: E402

NEAR_M, FAR_CLOSE_M, CLOSED_BELOW = 0.02, 0.05, 0.5


@dataclass
class ApproachTracker:
    """Fed each (env, action) of one rollout: the closest xy approach to the food and the first close command."""
    closest_xy: float = np.inf
    height_at_closest: float = np.nan
    close_step: int | None = None
    close_xy: float = np.nan
    close_height: float = np.nan

    def __call__(self, env, action: np.ndarray) -> None:
        ee, _ = env.ee_pose()
        food, _ = env.object_pose(env.task.food)
        xy, height = float(np.linalg.norm(ee[:2] - food[:2])), float(ee[2] - food[2])
        if xy < self.closest_xy:
            self.closest_xy, self.height_at_closest = xy, height
        if self.close_step is None and action[6] < CLOSED_BELOW:
            self.close_step, self.close_xy, self.close_height = env.steps, xy, height


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--policy", required=True, help="an evaluator policy, e.g. checkpoint:RUN/step-001500 or expert")
    p.add_argument("--policy-arg", action="append", default=[], metavar="KEY=VALUE")
    p.add_argument("--rollouts", type=int, default=5, help="rollouts per task")
    p.add_argument("--seed", type=int, default=100)
    args = p.parse_args()
    options = dict(a.split("=", 1) for a in args.policy_arg)
    runner = RolloutRunner(args.policy, options)
    rows = []
    for spec in plan_rollouts([t.name for t in TASKS], args.rollouts, args.seed):
        tracker = ApproachTracker()
        result = runner.run(spec, on_step=tracker)
        rows.append((spec.task, result, tracker))
        close = ("never" if tracker.close_step is None else
                 f"step {tracker.close_step} at {tracker.close_xy * 100:.1f} cm, {tracker.close_height * 100:+.1f} cm")
        print(f"{spec.task:12s} #{spec.rollout:<3d} score {result.score:.2f} grasped {result.grasped!s:5s} "
              f"closest {tracker.closest_xy * 100:5.1f} cm ({tracker.height_at_closest * 100:+.1f} cm high)  "
              f"first close: {close}", flush=True)
    print(f"\n{'task':12s} {'score':>6s} {'grasps':>7s} {'closest (median)':>17s} {'within 2 cm':>12s} "
          f"{'far closes':>11s}")
    for task in [t.name for t in TASKS] + ["all"]:
        picked = [r for r in rows if task in ("all", r[0])]
        closest = np.array([t.closest_xy for _, _, t in picked])
        far = sum(t.close_step is not None and t.close_xy > FAR_CLOSE_M for _, _, t in picked)
        print(f"{task:12s} {np.mean([r.score for _, r, _ in picked]):6.3f} "
              f"{sum(r.grasped for _, r, _ in picked):3d}/{len(picked):<3d} {np.median(closest) * 100:14.1f} cm "
              f"{int((closest <= NEAR_M).sum()):8d}/{len(picked):<3d} {far:7d}/{len(picked)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
