"""End-effector delta control: an action moves the `ee` site target, damped-least-squares inverse kinematics turns
the target into arm joint targets, and the position servos track them over the physics substeps."""
from __future__ import annotations

import mujoco
import numpy as np

from tasks.evaluate.robot import ARM_JOINTS, EE_SITE

IK_ITERATIONS = 30
IK_DAMPING = 1e-2
IK_TOLERANCE = 1e-4


def rotvec_to_mat(rotvec: np.ndarray) -> np.ndarray:
    quat = np.zeros(4)
    mujoco.mju_axisAngle2Quat(quat, rotvec / max(np.linalg.norm(rotvec), 1e-12), float(np.linalg.norm(rotvec)))
    mat = np.zeros(9)
    mujoco.mju_quat2Mat(mat, quat)
    return mat.reshape(3, 3)


def rotation_error(target: np.ndarray, current: np.ndarray) -> np.ndarray:
    """Rotation vector (world axes) that turns `current` into `target`."""
    q_target, q_current, err = np.zeros(4), np.zeros(4), np.zeros(3)
    mujoco.mju_mat2Quat(q_target, target.reshape(9))
    mujoco.mju_mat2Quat(q_current, current.reshape(9))
    mujoco.mju_subQuat(err, q_target, q_current)  # expressed in the current frame
    return current @ err


def mat_to_rpy(mat: np.ndarray) -> np.ndarray:
    """Extrinsic x-y-z (roll, pitch, yaw) angles of a rotation matrix, as Bridge's end-effector state."""
    pitch = np.arcsin(-np.clip(mat[2, 0], -1.0, 1.0))
    roll = np.arctan2(mat[2, 1], mat[2, 2])
    yaw = np.arctan2(mat[1, 0], mat[0, 0])
    return np.array([roll, pitch, yaw])


class ArmIK:
    """Inverse kinematics on a scratch MjData so that solving never disturbs the simulation state."""

    def __init__(self, model: mujoco.MjModel):
        self.model = model
        self.scratch = mujoco.MjData(model)
        self.site_id = model.site(EE_SITE).id
        joint_ids = [model.joint(j).id for j in ARM_JOINTS]
        self.qpos_index = np.array([model.jnt_qposadr[j] for j in joint_ids])
        self.dof_index = np.array([model.jnt_dofadr[j] for j in joint_ids])
        self.lower = model.jnt_range[joint_ids, 0]
        self.upper = model.jnt_range[joint_ids, 1]
        self._jacp = np.zeros((3, model.nv))
        self._jacr = np.zeros((3, model.nv))

    def solve(self, qpos: np.ndarray, target_pos: np.ndarray, target_mat: np.ndarray) -> np.ndarray:
        """Arm joint positions that put the ee site at the target pose, starting from the full `qpos`."""
        d = self.scratch
        d.qpos[:] = qpos
        q = qpos[self.qpos_index].copy()
        for _ in range(IK_ITERATIONS):
            d.qpos[self.qpos_index] = q
            mujoco.mj_kinematics(self.model, d)
            mujoco.mj_comPos(self.model, d)
            pos_err = target_pos - d.site_xpos[self.site_id]
            rot_err = rotation_error(target_mat, d.site_xmat[self.site_id].reshape(3, 3))
            err = np.concatenate([pos_err, rot_err])
            if np.linalg.norm(err) < IK_TOLERANCE:
                break
            mujoco.mj_jacSite(self.model, d, self._jacp, self._jacr, self.site_id)
            jac = np.vstack([self._jacp[:, self.dof_index], self._jacr[:, self.dof_index]])
            dq = jac.T @ np.linalg.solve(jac @ jac.T + IK_DAMPING**2 * np.eye(6), err)
            q = np.clip(q + dq, self.lower, self.upper)
        return q
