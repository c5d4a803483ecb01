"""Scripted expert: a waypoint state machine over privileged object poses (approach, descend, close, lift, carry,
lower, release, retreat). Closed-loop: each action moves toward the current waypoint, so it corrects its own
tracking errors and any noise. Noise makes demonstrations vary: per-episode jitter of the waypoints and per-step
Gaussian action noise, both scaled by `noise` (0 = deterministic given the layout)."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from tasks.evaluate.controller import rotation_error
from tasks.evaluate.env import MAX_ROTATION, MAX_TRANSLATION, PickPlaceEnv
from tasks.scene.assets import OBJECTS

PAD_HALF_HEIGHT = 0.022  # the ee site is mid-pad: pads reach this far below it
TABLE_CLEARANCE = 0.003  # keep the pad bottoms this far above the table when grasping
HOVER_HEIGHT = 0.1  # above the food before descending
CARRY_HEIGHT = 0.24  # clears the pot rim with the food hanging below the pads
DROP_ABOVE_RIM = 0.07
CLOSE_STEPS = 4
RELEASE_STEPS = 4
REACHED = 0.008  # m
YAW_REACHED = 0.06  # rad
TRANSIT_PHASES = ("lift", "retreat")  # waypoints on the way somewhere: reaching them roughly is enough
PHASES = ("approach", "descend", "close", "lift", "carry", "lower", "release", "retreat", "done")


@dataclass(frozen=True)
class ExpertNoise:
    scale: float = 1.0
    action_std: float = 0.002  # m per step, times scale
    grasp_jitter: float = 0.004  # m, times scale
    place_jitter: float = 0.015  # m, times scale
    height_jitter: float = 0.02  # m, times scale


def rot_z(yaw: float) -> np.ndarray:
    c, s = np.cos(yaw), np.sin(yaw)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def grasp_yaw(food: str, food_mat: np.ndarray) -> float:
    """Gripper yaw that closes the fingers (gripper y axis) across the food; a carrot is grasped across its axis
    (its body x axis), a round food at yaw 0. Folded into [-pi/2, pi/2]: the two finger orders are equivalent."""
    if OBJECTS[food].shape != "capsule":
        return 0.0
    yaw = np.arctan2(food_mat[1, 0], food_mat[0, 0])
    return float((yaw + np.pi / 2) % np.pi - np.pi / 2)


class ScriptedExpert:
    def __init__(self, noise: ExpertNoise = ExpertNoise()):
        self.noise = noise

    def reset(self, env: PickPlaceEnv, seed: int) -> None:
        self.env = env
        self.rng = np.random.default_rng(seed)
        s = self.noise.scale
        self.grasp_offset = self.rng.uniform(-1, 1, 2) * self.noise.grasp_jitter * s
        self.place_offset = self.rng.uniform(-1, 1, 2) * self.noise.place_jitter * s
        self.height_offset = self.rng.uniform(0, 1) * self.noise.height_jitter * s
        self.phase = "approach"
        self.phase_steps = 0
        _, food_mat = env.object_pose(env.task.food)
        self.yaw = grasp_yaw(env.task.food, food_mat)

    def act(self) -> np.ndarray:
        goal, gripper = self._goal()
        pos, mat = self.env.ee_pose()
        dpos = np.clip(goal - pos, -MAX_TRANSLATION, MAX_TRANSLATION)
        if self.phase not in ("close", "release"):  # hold still while the fingers move
            dpos = dpos + self.rng.normal(0.0, self.noise.action_std * self.noise.scale, 3)
        # clipped to the action space so that a recorded demo action is exactly the applied one
        dpos = np.clip(dpos, -MAX_TRANSLATION, MAX_TRANSLATION)
        drot = np.clip(rotation_error(rot_z(self.yaw), mat), -MAX_ROTATION, MAX_ROTATION)
        if self._arrived(goal - pos, drot):
            self._advance()
        return np.concatenate([dpos, drot, [gripper]]).astype(np.float32)

    def _goal(self) -> tuple[np.ndarray, float]:
        task = self.env.task
        food_pos, _ = self.env.object_pose(task.food)
        box_pos, _ = self.env.object_pose(task.container)
        grasp = np.array([*(food_pos[:2] + self.grasp_offset), max(food_pos[2], PAD_HALF_HEIGHT + TABLE_CLEARANCE)])
        rim = OBJECTS[task.container].size[1] + OBJECTS[task.container].size[2]
        above_box = np.array([*(box_pos[:2] + self.place_offset), CARRY_HEIGHT + self.height_offset])
        if self.phase in ("approach", "descend"):  # follow the food until the fingers close on it
            self.grasp_hold = grasp
        if self.phase == "approach":
            return grasp + [0.0, 0.0, HOVER_HEIGHT + self.height_offset], 1.0
        if self.phase == "descend":
            return grasp, 1.0
        if self.phase == "close":
            return self.grasp_hold, 0.0
        if self.phase == "lift":
            return np.array([*self.grasp_hold[:2], CARRY_HEIGHT + self.height_offset]), 0.0
        if self.phase == "carry":
            return above_box, 0.0
        if self.phase == "lower":
            return np.array([*above_box[:2], rim + DROP_ABOVE_RIM]), 0.0
        if self.phase == "release":
            return np.array([*above_box[:2], rim + DROP_ABOVE_RIM]), 1.0
        pos, _ = self.env.ee_pose()
        return np.array([*pos[:2], CARRY_HEIGHT]), 1.0

    def _arrived(self, pos_err: np.ndarray, rot_err: np.ndarray) -> bool:
        self.phase_steps += 1
        if self.phase == "close":
            return self.phase_steps >= CLOSE_STEPS
        if self.phase == "release":
            return self.phase_steps >= RELEASE_STEPS and self.env.gripper_opening() > 0.9
        if self.phase == "done":
            return False
        tolerance = 2 * REACHED if self.phase in TRANSIT_PHASES else REACHED
        yaw_ok = abs(rot_err[2]) < YAW_REACHED or self.phase not in ("approach", "descend")
        return bool(np.linalg.norm(pos_err) < tolerance) and yaw_ok

    def _advance(self) -> None:
        self.phase = PHASES[PHASES.index(self.phase) + 1]
        self.phase_steps = 0

