"""Constructed states for the evaluation tests: put the gripper where we want it and objects where we want them,
then let real physics (contacts, friction, gravity) decide what happens."""
from __future__ import annotations

import numpy as np

from tasks.evaluate.env import PickPlaceEnv
from tasks.evaluate.expert import rot_z
from tasks.scene.assets import OBJECTS

OPEN, CLOSED = 1.0, 0.0
HOLD_AT = np.array([0.22, 0.0, 0.25])  # above the robot's own base: never over an object


def hold_still(env: PickPlaceEnv, gripper: float, steps: int) -> dict:
    info = {}
    for _ in range(steps):
        _, _, _, _, info = env.step(np.array([0, 0, 0, 0, 0, 0, gripper], dtype=np.float32))
    return info


def place_gripper(env: PickPlaceEnv, pos, yaw: float = 0.0, opening: float = OPEN) -> None:
    """Teleport the arm (via inverse kinematics) so the ee site is at `pos`, pointing down. The IK is solved along
    a straight path from the current pose: like the controller, it is only trusted for short moves."""
    start, _ = env.ee_pose()
    qpos = env.data.qpos.copy()
    for fraction in np.linspace(0.1, 1.0, 10):
        qpos[env.arm_qpos] = env.ik.solve(qpos, start + fraction * (np.asarray(pos) - start), rot_z(yaw))
    q = qpos[env.arm_qpos]
    env.data.qpos[env.arm_qpos] = q
    env.data.ctrl[env.arm_actuators] = q
    env.data.qvel[:] = 0.0
    env.data.qpos[env.finger_qpos] = opening * 0.045
    env.data.ctrl[env.finger_actuators] = opening * 0.045
    env.set_object_pose(env.task.food, env.object_pose(env.task.food)[0])  # re-runs forward kinematics


def grasp_in_air(env: PickPlaceEnv, food: str) -> dict:
    """Put `food` between the open fingers high above the table and close them on it."""
    place_gripper(env, HOLD_AT)
    env.set_object_pose(food, HOLD_AT)  # a carrot's axis (body x) lies across the closing direction (y)
    return hold_still(env, CLOSED, 8)


def drop_into(env: PickPlaceEnv, food: str, container: str) -> dict:
    """Open the fingers, then put `food` just above the floor of `container` and let it settle."""
    hold_still(env, OPEN, 4)
    pos, _ = env.object_pose(container)
    wall = OBJECTS[container].size[2]
    env.set_object_pose(food, (pos[0], pos[1], pos[2] + wall + OBJECTS[food].half_height + 0.01))
    return hold_still(env, OPEN, 10)
