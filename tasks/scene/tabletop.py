"""A kitchen-table scene for egocentric rendering: room, table with objects, a hand, a head-mounted camera.

Everything that moves (objects, hand, head) is posed kinematically each frame; nothing is simulated, so poses
are exact ground truth and rendering is deterministic. Objects keep their free joints (set through qpos) so the
same bodies from `assets.py` serve the physics-based robot evaluation unchanged.
"""
from __future__ import annotations

from dataclasses import dataclass

from tasks.scene.assets import OBJECTS, assets_xml, object_body_xml

TABLE_TOP_Z = 0.75
TABLE_HALF = (0.45, 0.6)  # x (depth away from the person), y (width)
HAND_BODY = "hand"
HEAD_BODY = "head"
HEAD_CAMERA = "head_camera"

# skin-coloured palm, fingers and forearm; sizes of an adult hand
_HAND_GEOMS = """
  <geom name="hand_palm" type="box" size="0.045 0.04 0.012" rgba="0.87 0.67 0.55 1"/>
  <geom name="hand_finger0" type="capsule" fromto="0.045 0.027 0 0.115 0.030 -0.025" size="0.0095" rgba="0.85 0.65 0.53 1"/>
  <geom name="hand_finger1" type="capsule" fromto="0.045 0.009 0 0.125 0.010 -0.028" size="0.0100" rgba="0.85 0.65 0.53 1"/>
  <geom name="hand_finger2" type="capsule" fromto="0.045 -0.009 0 0.120 -0.010 -0.027" size="0.0100" rgba="0.85 0.65 0.53 1"/>
  <geom name="hand_finger3" type="capsule" fromto="0.045 -0.027 0 0.100 -0.031 -0.022" size="0.0090" rgba="0.85 0.65 0.53 1"/>
  <geom name="hand_thumb" type="capsule" fromto="0.010 0.040 -0.004 0.060 0.070 -0.030" size="0.0110" rgba="0.85 0.65 0.53 1"/>
  <geom name="hand_forearm" type="capsule" fromto="-0.040 0 0.005 -0.300 0 0.080" size="0.030" rgba="0.30 0.35 0.55 1"/>
"""


@dataclass(frozen=True)
class SceneConfig:
    objects: tuple[str, ...]
    width: int
    height: int
    fovy_deg: float


def scene_xml(config: SceneConfig) -> str:
    """MJCF of the room, the table with `config.objects` (posed later), the hand and the head camera."""
    missing = [n for n in config.objects if n not in OBJECTS]
    if missing:
        raise KeyError(f"unknown objects {missing}; known: {sorted(OBJECTS)}")
    bodies = "\n".join(
        object_body_xml(n, (0.0, 0.3 * i, TABLE_TOP_Z + OBJECTS[n].half_height)) for i, n in enumerate(config.objects)
    )
    tx, ty = TABLE_HALF
    return f"""
<mujoco model="egolake_tabletop">
  <visual>
    <global offwidth="{config.width}" offheight="{config.height}"/>
    <quality shadowsize="1024"/>
    <map znear="0.01" zfar="50"/>
  </visual>
  <statistic extent="2" center="0 0 1"/>
  <asset>
    <texture name="tex_floor" type="2d" builtin="checker" width="256" height="256" rgb1="0.45 0.42 0.38" rgb2="0.32 0.30 0.27" mark="random" random="0.05" markrgb="0.2 0.2 0.2"/>
    <material name="mat_floor" texture="tex_floor" texrepeat="8 8"/>
    <texture name="tex_wall" type="2d" builtin="checker" width="256" height="256" rgb1="0.82 0.80 0.74" rgb2="0.70 0.68 0.62" mark="edge" markrgb="0.55 0.53 0.5"/>
    <material name="mat_wall" texture="tex_wall" texrepeat="10 4"/>
    <texture name="tex_table" type="2d" builtin="flat" width="48" height="48" rgb1="0.62 0.45 0.30" mark="random" random="0.3" markrgb="0.36 0.24 0.14"/>
    <material name="mat_table" texture="tex_table" texrepeat="10 10"/>
    <texture name="tex_shelf" type="cube" builtin="checker" width="64" height="64" rgb1="0.25 0.35 0.30" rgb2="0.55 0.60 0.50" mark="random" random="0.2" markrgb="0.1 0.1 0.1"/>
    <material name="mat_shelf" texture="tex_shelf"/>
    {assets_xml(list(config.objects))}
  </asset>
  <worldbody>
    <light name="ceiling" pos="0.2 0 2.6" dir="0 0 -1" diffuse="0.75 0.75 0.72" specular="0.15 0.15 0.15" castshadow="false"/>
    <light name="window" pos="-0.8 1.2 2.0" dir="0.5 -0.6 -0.6" diffuse="0.35 0.35 0.38" castshadow="false" directional="true"/>
    <geom name="floor" type="plane" size="4 4 0.1" material="mat_floor"/>
    <geom name="wall_back" type="box" size="0.02 2.5 1.4" pos="1.05 0 1.4" material="mat_wall"/>
    <geom name="wall_left" type="box" size="2.5 0.02 1.4" pos="0 1.6 1.4" material="mat_wall"/>
    <geom name="wall_right" type="box" size="2.5 0.02 1.4" pos="0 -1.6 1.4" material="mat_wall"/>
    <geom name="table_top" type="box" size="{tx} {ty} 0.02" pos="0.1 0 {TABLE_TOP_Z - 0.02}" material="mat_table"/>
    <geom name="table_leg0" type="box" size="0.03 0.03 {(TABLE_TOP_Z - 0.04) / 2:.3f}" pos="{0.1 + tx - 0.05} {ty - 0.05} {(TABLE_TOP_Z - 0.04) / 2:.3f}" material="mat_table"/>
    <geom name="table_leg1" type="box" size="0.03 0.03 {(TABLE_TOP_Z - 0.04) / 2:.3f}" pos="{0.1 + tx - 0.05} {-ty + 0.05} {(TABLE_TOP_Z - 0.04) / 2:.3f}" material="mat_table"/>
    <geom name="shelf" type="box" size="0.12 0.5 0.25" pos="0.9 0.3 {TABLE_TOP_Z + 0.25}" material="mat_shelf"/>
    <geom name="crate" type="box" size="0.1 0.12 0.1" pos="0.45 -0.45 {TABLE_TOP_Z + 0.1}" material="mat_shelf"/>
    {bodies}
    <body name="{HAND_BODY}" mocap="true" pos="-0.5 -0.3 0.6">
      {_HAND_GEOMS}
    </body>
    <body name="{HEAD_BODY}" mocap="true" pos="-0.6 0 1.45">
      <camera name="{HEAD_CAMERA}" pos="0 0 0" quat="1 0 0 0" fovy="{config.fovy_deg:.4f}"/>
    </body>
  </worldbody>
</mujoco>
"""
