"""MJCF of the evaluation robot: a 6-DoF revolute arm with a parallel-jaw gripper, position-servoed.

Kinematics: base yaw, shoulder pitch, elbow pitch, then a spherical wrist (pitch, roll, yaw about the tool axis) so
that any end-effector pose in the workspace is reachable and a top-down grasp keeps the wrist far from its
singularity (the wrist roll joint near zero). Link bodies use gravity compensation (`gravcomp`), as a real arm's
controller does, so the position servos track without a steady-state sag.

Collision groups (contype/conaffinity bits): bit 1 = table, objects, gripper; bit 2 = arm links. Objects accept both
bits, so the links can knock objects over but never collide with the table or each other, and the gripper (bit 1)
touches objects and the table.

The `ee` site sits between the finger pads where an object is held; at the home pose (all joints zero) its frame is
aligned with the world frame with the tool pointing down, so the reported orientation is near zero in normal use.
"""
from __future__ import annotations

ARM_JOINTS = ("shoulder_pan", "shoulder_lift", "elbow", "wrist_pitch", "wrist_roll", "wrist_yaw")
FINGER_JOINTS = ("finger_left", "finger_right")
FINGER_GEOMS = ("finger_left_pad", "finger_right_pad")
GRIPPER_GEOMS = ("palm", "finger_left_link", "finger_right_link", *FINGER_GEOMS)
EE_SITE = "ee"
FINGER_TRAVEL = 0.045  # metres each finger moves from closed (touching) to fully open
# A home posture with the gripper pointing down above the workspace centre (shoulder and elbow bent).
HOME_QPOS = (0.0, -0.35, 0.75, -0.4, 0.0, 0.0)

ROBOT_DEFAULTS = """
<default class="arm">
  <joint damping="2" armature="0.05"/>
  <position kp="4000" kv="150" forcerange="-300 300"/>
  <geom contype="2" conaffinity="0" material="robot_metal" density="800"/>
</default>
<default class="gripper">
  <geom contype="1" conaffinity="1" material="robot_dark" friction="1.5 0.05 0.001" condim="4" solref="0.004 1"/>
</default>
<default class="finger">
  <joint type="slide" damping="10" armature="0.01" range="0 0.045"/>
  <position kp="1500" kv="40" forcerange="-25 25" ctrlrange="0 0.045"/>
</default>
"""

ROBOT_ASSETS = """
<material name="robot_metal" rgba="0.82 0.83 0.86 1" specular="0.5" shininess="0.5"/>
<material name="robot_dark" rgba="0.18 0.19 0.22 1" specular="0.3"/>
"""


def robot_body_xml(base_pos: tuple[float, float, float] = (0.0, 0.0, 0.0)) -> str:
    """The arm as one `<body>` tree rooted at `base_pos` on the table top."""
    x, y, z = base_pos
    return f"""
<body name="robot_base" pos="{x} {y} {z}" childclass="arm">
  <geom name="base_geom" type="cylinder" size="0.08 0.04" pos="0 0 0.04"/>
  <body name="link1" pos="0 0 0.08" gravcomp="1">
    <joint name="shoulder_pan" axis="0 0 1" range="-2.9 2.9"/>
    <geom type="cylinder" size="0.055 0.05" pos="0 0 0.05"/>
    <body name="link2" pos="0 0 0.1" gravcomp="1">
      <joint name="shoulder_lift" axis="0 1 0" range="-2.0 2.0"/>
      <geom type="capsule" fromto="0 0 0 0 0 0.4" size="0.045"/>
      <body name="link3" pos="0 0 0.4" gravcomp="1">
        <joint name="elbow" axis="0 1 0" range="-1.5 2.7"/>
        <geom type="capsule" fromto="0 0 0 0.36 0 0" size="0.038"/>
        <body name="link4" pos="0.36 0 0" gravcomp="1">
          <joint name="wrist_pitch" axis="0 1 0" range="-2.6 2.6"/>
          <geom type="sphere" size="0.04"/>
          <body name="link5" gravcomp="1">
            <joint name="wrist_roll" axis="1 0 0" range="-1.6 1.6"/>
            <inertial pos="0 0 0" mass="0.2" diaginertia="2e-4 2e-4 2e-4"/>
            <body name="link6" gravcomp="1">
              <joint name="wrist_yaw" axis="0 0 1" range="-3.1 3.1"/>
              <geom type="cylinder" size="0.035 0.03" pos="0 0 -0.06"/>
              <camera name="wrist" pos="0.06 0 -0.115" xyaxes="0 -1 0 0.968 0 -0.25" fovy="80"/>
              <body name="gripper" pos="0 0 -0.1" gravcomp="1" childclass="gripper">
                <geom name="palm" type="box" size="0.02 0.065 0.012"/>
                <body name="finger_left_body" pos="0 0 -0.012" gravcomp="1">
                  <joint name="finger_left" class="finger" axis="0 1 0"/>
                  <geom name="finger_left_link" type="box" size="0.012 0.005 0.03" pos="0 0.011 -0.03"/>
                  <geom name="finger_left_pad" type="box" size="0.012 0.003 0.022" pos="0 0.003 -0.038"/>
                </body>
                <body name="finger_right_body" pos="0 0 -0.012" gravcomp="1">
                  <joint name="finger_right" class="finger" axis="0 -1 0"/>
                  <geom name="finger_right_link" type="box" size="0.012 0.005 0.03" pos="0 -0.011 -0.03"/>
                  <geom name="finger_right_pad" type="box" size="0.012 0.003 0.022" pos="0 -0.003 -0.038"/>
                </body>
                <site name="{EE_SITE}" pos="0 0 -0.05" size="0.006" rgba="1 0 0 0.0"/>
              </body>
            </body>
          </body>
        </body>
      </body>
    </body>
  </body>
</body>
"""


def robot_actuators_xml() -> str:
    arm = "\n".join(f'<position name="{j}" joint="{j}" class="arm" ctrlrange="-3.1 3.1"/>' for j in ARM_JOINTS)
    fingers = "\n".join(f'<position name="{j}" joint="{j}" class="finger"/>' for j in FINGER_JOINTS)
    return f"{arm}\n{fingers}"


ROBOT_EXCLUDES = '<exclude body1="finger_left_body" body2="finger_right_body"/>'
