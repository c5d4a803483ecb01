"""Offscreen MuJoCo rendering of RGB, metric z-depth and per-body segmentation from one camera.

Uses the low-level mjr API so colour and depth come from the same render pass (the high-level Renderer renders
twice); segmentation needs a second pass with ID colouring. Needs an OpenGL backend: MUJOCO_GL=egl headless.
"""
from __future__ import annotations

import os

import numpy as np

os.environ.setdefault("MUJOCO_GL", "egl")

import mujoco  # noqa: E402  (MUJOCO_GL must be set before import)


class FrameRenderer:
    def __init__(self, model: mujoco.MjModel, width: int, height: int):
        self.model, self.width, self.height = model, width, height
        self._gl = mujoco.GLContext(width, height)
        self._gl.make_current()
        self._scene = mujoco.MjvScene(model, maxgeom=2000)
        self._context = mujoco.MjrContext(model, mujoco.mjtFontScale.mjFONTSCALE_150)
        mujoco.mjr_setBuffer(mujoco.mjtFramebuffer.mjFB_OFFSCREEN, self._context)
        self._viewport = mujoco.MjrRect(0, 0, width, height)
        self._option = mujoco.MjvOption()
        self._camera = mujoco.MjvCamera()
        self._camera.type = mujoco.mjtCamera.mjCAMERA_FIXED
        self._rgb = np.empty((height, width, 3), np.uint8)
        self._depth = np.empty((height, width), np.float32)
        extent = model.stat.extent
        self._near, self._far = model.vis.map.znear * extent, model.vis.map.zfar * extent

    def render(self, data: mujoco.MjData, camera_id: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """RGB (H, W, 3) uint8, z-depth in metres (H, W) float32, body id per pixel (H, W) int32 (-1: none)."""
        self._camera.fixedcamid = camera_id
        mujoco.mjv_updateScene(self.model, data, self._option, None, self._camera, mujoco.mjtCatBit.mjCAT_ALL, self._scene)
        self._scene.flags[mujoco.mjtRndFlag.mjRND_SEGMENT] = 0
        self._scene.flags[mujoco.mjtRndFlag.mjRND_IDCOLOR] = 0
        mujoco.mjr_render(self._viewport, self._scene, self._context)
        mujoco.mjr_readPixels(self._rgb, self._depth, self._viewport, self._context)
        rgb = np.flipud(self._rgb).copy()
        # OpenGL depth buffer to linear depth along the optical axis
        zbuf = np.flipud(self._depth).astype(np.float64)
        depth = (self._near / (1.0 - zbuf * (1.0 - self._near / self._far))).astype(np.float32)
        depth[zbuf >= 1.0] = 0.0

        self._scene.flags[mujoco.mjtRndFlag.mjRND_SEGMENT] = 1
        self._scene.flags[mujoco.mjtRndFlag.mjRND_IDCOLOR] = 1
        mujoco.mjr_render(self._viewport, self._scene, self._context)
        mujoco.mjr_readPixels(self._rgb, None, self._viewport, self._context)
        ids = np.flipud(self._rgb).astype(np.int32)
        segid = ids[..., 0] + ids[..., 1] * 256 + ids[..., 2] * 65536 - 1
        # segid indexes this frame's scene geoms; map each to the body that owns it
        ngeom = self._scene.ngeom
        scene_body = np.full(ngeom + 1, -1, np.int32)
        for i in range(ngeom):
            g = self._scene.geoms[i]
            if g.objtype == mujoco.mjtObj.mjOBJ_GEOM:
                scene_body[i] = self.model.geom_bodyid[g.objid]
        segid[(segid < 0) | (segid >= ngeom)] = ngeom
        return rgb, depth, scene_body[segid]

    def close(self) -> None:
        self._context.free()
        self._gl.free()
