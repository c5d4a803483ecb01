"""Poses of objects, the hand and the head camera as continuous functions of video time.

Continuous time lets the same plan be sampled at the video frame rate for rendering and at 1 kHz for the MPS-style
device trajectory, with no resampling error between them.
"""
from __future__ import annotations

import numpy as np

from tasks.scene.assets import OBJECTS
from tasks.synth.geometry import CV_FROM_GL, axis_angle, min_jerk, rot_z
from tasks.synth.plan import ActionPlan, VideoPlan

# below the camera, out of view: where a hand hangs between actions
HAND_REST = {"right": np.array([-0.55, -0.28, 0.5]), "left": np.array([-0.55, 0.28, 0.5])}
# horizontal direction from the hand to the object at grasp: hands come from the near side
_APPROACH = {"right": np.array([0.55, 0.83, 0.0]), "left": np.array([0.55, -0.83, 0.0])}


def _top(name: str) -> float:
    spec = OBJECTS[name]
    if spec.shape == "container":
        return spec.size[1] + spec.size[2]
    if spec.shape in ("capsule", "sphere"):
        return spec.size[0]
    if spec.shape == "cylinder":
        return spec.size[1]
    return spec.size[2]


def _footprint_along(name: str) -> float:
    spec = OBJECTS[name]
    if spec.shape == "container":
        return spec.size[0] + spec.size[2]
    return max(spec.size[:2]) if spec.shape in ("box", "ellipsoid", "capsule") else spec.size[0]


def _bump(s: float) -> float:
    """0 at both ends, 1 in the middle third: lift, hold, lower."""
    return float(min_jerk(min(1.0, 3.0 * s)) * min_jerk(min(1.0, 3.0 * (1.0 - s))))


def object_pose_in_action(a: ActionPlan, t: float) -> tuple[np.ndarray, np.ndarray]:
    """World position and rotation of the manipulated object at time t within [t_start, t_end]."""
    s = (t - a.t_start) / (a.t_end - a.t_start)
    m = float(min_jerk(s))
    pos = (1 - m) * a.start_pos + m * a.end_pos
    rot = rot_z(a.yaw_change * m) @ a.start_rot
    b = _bump(s)
    if a.motion == "slide":
        b = 0.0
    pos = pos + np.array([0.0, 0.0, a.lift_height * b])
    if a.bend:
        d = a.end_pos[:2] - a.start_pos[:2]
        n = np.linalg.norm(d)
        if n > 1e-6:
            perp = np.array([-d[1], d[0], 0.0]) / n
            pos = pos + perp * a.bend * np.sin(np.pi * m)
    if a.motion == "flip":
        rot = axis_angle(a.tilt_axis, np.pi * float(min_jerk((s - 0.2) / 0.6))) @ rot
    elif a.motion in ("tilt", "transfer", "lift", "rotate"):
        rot = axis_angle(a.tilt_axis, a.tilt_angle * b) @ rot
    elif a.motion == "shake":
        phase = np.sin(2 * np.pi * a.shake_hz * (t - a.t_start)) * b
        pos = pos + np.cross([0.0, 0.0, 1.0], a.tilt_axis) * 0.03 * phase
        rot = axis_angle(a.tilt_axis, 0.25 * phase) @ rot
    return pos, rot


class Motion:
    def __init__(self, plan: VideoPlan):
        self.plan = plan
        self._grasp = {a.index: self._grasp_offset(a) for a in plan.actions}

    def _grasp_offset(self, a: ActionPlan) -> tuple[np.ndarray, np.ndarray]:
        """Hand pose in the object's frame at grasp: beside the object, fingers over its near edge, so that the
        hand occludes only part of it (as real grasps do)."""
        d = _APPROACH[a.hand]
        yaw = np.arctan2(d[1], d[0])
        hand_rot = rot_z(yaw)
        hand_pos = a.start_pos + np.array([0, 0, _top(a.obj) + 0.012]) - d * (_footprint_along(a.obj) * 0.6 + 0.045)
        return a.start_rot.T @ (hand_pos - a.start_pos), a.start_rot.T @ hand_rot

    def object_poses(self, t: float) -> dict[str, tuple[np.ndarray, np.ndarray]]:
        poses = {n: (self.plan.initial_pos[n], self.plan.initial_rot[n]) for n in self.plan.objects}
        for a in self.plan.actions:
            if t >= a.t_end:
                poses[a.obj] = (a.end_pos, a.end_rot)
            elif t > a.t_start:
                poses[a.obj] = object_pose_in_action(a, t)
                break
            else:
                break
        return poses

    def hand_pose(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        for a in self.plan.actions:
            if not (a.t_reach <= t < a.t_free):
                continue
            offset_pos, offset_rot = self._grasp[a.index]
            if t < a.t_start:
                obj_pos, obj_rot = a.start_pos, a.start_rot
            elif t < a.t_end:
                obj_pos, obj_rot = object_pose_in_action(a, t)
            else:
                obj_pos, obj_rot = a.end_pos, a.end_rot
            held_pos, held_rot = obj_pos + obj_rot @ offset_pos, obj_rot @ offset_rot
            rest = HAND_REST[a.hand]
            if t < a.t_start - 0.15:  # reaching: minimum-jerk with a small arc
                s = (t - a.t_reach) / (a.t_start - 0.15 - a.t_reach)
                m = float(min_jerk(s))
                return (1 - m) * rest + m * held_pos + np.array([0, 0, 0.06 * np.sin(np.pi * m)]), held_rot
            if t < a.t_end + 0.15:
                return held_pos, held_rot
            s = (t - a.t_end - 0.15) / (a.t_free - a.t_end - 0.15)
            m = float(min_jerk(s))
            return (1 - m) * held_pos + m * rest + np.array([0, 0, 0.05 * np.sin(np.pi * m)]), held_rot
        side = self._active_side(t)
        return HAND_REST[side], rot_z(np.arctan2(_APPROACH[side][1], _APPROACH[side][0]))

    def _active_side(self, t: float) -> str:
        side = self.plan.actions[0].hand if self.plan.actions else "right"
        for a in self.plan.actions:
            if a.t_reach <= t:
                side = a.hand
        return side

    def camera_pose(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        """World position and rotation of the camera with OpenCV axes (columns: x right, y down, z forward).

        Head motion = a body sway and slow gaze drift (sums of low-frequency sinusoids), gaze that follows the
        working hand with a lag, and small fast turns (saccade-like head turns held for a moment, then returned).
        """
        h = self.plan.head
        eye = h.eye.copy()
        for amp, freq, phase, axis in h.sway:
            eye[int(axis)] += amp * np.sin(2 * np.pi * freq * t + phase)
        # gaze follows the working hand with ~0.3 s lag (mean over a short window keeps it smooth), and only
        # while it works: the weight rises as the hand reaches out and falls as it returns to rest
        hand = np.mean([self.hand_pose(max(0.0, t - lag))[0] for lag in (0.2, 0.3, 0.4, 0.5)], axis=0)
        engaged = max(
            (float(min_jerk((t - a.t_reach) / 0.6) * (1.0 - min_jerk((t - a.t_end) / 0.6))) for a in self.plan.actions),
            default=0.0,
        )
        focus = np.array([hand[0] + 0.05, hand[1], max(hand[2] - 0.1, h.target[2])])
        target = (1 - h.follow * engaged) * h.target + h.follow * engaged * focus
        forward = target - eye
        forward /= np.linalg.norm(forward)
        right = np.cross(forward, [0.0, 0.0, 1.0])
        right /= np.linalg.norm(right)
        up = np.cross(right, forward)
        rot_gl = np.stack([right, up, -forward], axis=1)
        angles = [0.0, 0.0, 0.0]
        for amp, freq, phase, axis in h.drift:
            angles[int(axis)] += amp * np.sin(2 * np.pi * freq * t + phase)
        yaw, pitch, roll = angles
        for start, dur, hold, dyaw, dpitch in h.turns:
            w = float(min_jerk((t - start) / dur) - min_jerk((t - start - dur - hold) / dur))
            yaw += dyaw * w
            pitch += dpitch * w
        for a in self.plan.actions:
            if a.abrupt is not None:
                when, dyaw, dpitch = a.abrupt
                # a fast head jerk (0.12 s out, 0.4 s back): the camera motion registration must cope or fail
                w = float(min_jerk((t - when) / 0.12) - min_jerk((t - when - 0.3) / 0.4))
                yaw += dyaw * w
                pitch += dpitch * w
        # head-local rotation: yaw about the world vertical, pitch about the camera's right axis, roll about its axis
        rot_gl = rot_z(yaw) @ rot_gl @ axis_angle((1, 0, 0), pitch) @ axis_angle((0, 0, 1), roll)
        return eye, rot_gl @ CV_FROM_GL
