"""Render depth, per-body segmentation and colour of a MuJoCo model from a capture
camera (OpenCV pose + pinhole K, continuous pixel coordinates).

Backends: MuJoCo's OpenGL renderer (``MUJOCO_GL=egl``, shadows off) or, where no GL
context can be made, ray casting one ray per pixel centre with ``mj_multiRay``. Both
return z-depth in metres (0 where nothing of the model is hit) and the body id per pixel
(-1 for none). Only the visual geom groups 0-2 are drawn (collision geoms are group 3).

Camera: R_mj = R_cv diag(1, -1, -1); the intrinsics go into the camera's sensor model
(``cam_intrinsic`` = [fx, fy, W/2 - cx, H/2 - cy] x pixel size, the sign convention of
MuJoCo's principal-point offset, verified by tests/test_sim_check_render.py).
"""

from __future__ import annotations

import os

import numpy as np

os.environ.setdefault("MUJOCO_GL", "egl")
import mujoco  # noqa: E402
from scipy.spatial.transform import Rotation  # noqa: E402

from sim_checks.mj import PIXEL  # noqa: E402
from video2sim.errors import UserError  # noqa: E402

CAMERA = "v2s_check_cam"
GEOMGROUP = np.array([1, 1, 1, 0, 0, 0], np.uint8)
# errors MuJoCo / PyOpenGL raise when no GL context can be created
_GL_ERRORS = (RuntimeError, ImportError, OSError, AttributeError, mujoco.FatalError)


def mj_quat_from_cv(R_cv: np.ndarray) -> np.ndarray:
    R_mj = np.asarray(R_cv, float)[:3, :3] @ np.diag([1.0, -1.0, -1.0])
    x, y, z, w = Rotation.from_matrix(R_mj).as_quat()
    return np.array([w, x, y, z])


class FrameRenderer:
    def __init__(self, m: mujoco.MjModel, width: int, height: int, backend: str = "auto"):
        if backend not in ("auto", "gl", "raycast"):
            raise UserError(f"renderer {backend!r} is not one of auto, gl, raycast")
        self.m, self.W, self.H = m, int(width), int(height)
        self.cam = m.camera(CAMERA).id
        self.gl = None
        self.gl_error = None
        if backend in ("auto", "gl"):
            try:
                self.gl = mujoco.Renderer(m, self.H, self.W)
            except _GL_ERRORS as exc:
                self.gl_error = f"{type(exc).__name__}: {exc}"
                if backend == "gl":
                    raise UserError(f"no OpenGL context ({self.gl_error}): set MUJOCO_GL=egl (or osmesa), "
                                    "or pass --renderer raycast")
        self.backend = "gl" if self.gl is not None else "raycast"
        if self.gl is not None:
            self.gl.scene.flags[mujoco.mjtRndFlag.mjRND_SHADOW] = 0
            self.gl.scene.flags[mujoco.mjtRndFlag.mjRND_REFLECTION] = 0
            self.opt = mujoco.MjvOption()
            self.opt.geomgroup[:] = GEOMGROUP
        self._rays_for = None

    def close(self) -> None:
        if self.gl is not None:
            self.gl.close()
            self.gl = None

    # ------------------------------------------------------------------ camera
    def set_camera(self, d: mujoco.MjData, c2w_cv: np.ndarray, K: np.ndarray) -> None:
        m, c = self.m, self.cam
        m.cam_pos[c] = c2w_cv[:3, 3]
        m.cam_quat[c] = mj_quat_from_cv(c2w_cv[:3, :3])
        m.cam_intrinsic[c] = np.array([K[0, 0], K[1, 1], self.W / 2 - K[0, 2], self.H / 2 - K[1, 2]]) * PIXEL
        mujoco.mj_camlight(m, d)
        self._c2w, self._K = np.asarray(c2w_cv, float), np.asarray(K, float)

    # ------------------------------------------------------------------ render
    def render(self, d: mujoco.MjData, rgb: bool = False):
        """-> (depth [H, W] float32 m, 0 = no hit; body [H, W] int32, -1 = none; rgb [H, W, 3] or None)."""
        if self.gl is not None:
            return self._render_gl(d, rgb)
        return self._render_rays(d, rgb)

    def _render_gl(self, d, rgb):
        r = self.gl
        r.update_scene(d, camera=self.cam, scene_option=self.opt)
        r.enable_segmentation_rendering()
        seg = r.render()
        r.disable_segmentation_rendering()
        r.enable_depth_rendering()
        depth = r.render()
        r.disable_depth_rendering()
        col = r.render() if rgb else None
        hit = (seg[..., 1] == int(mujoco.mjtObj.mjOBJ_GEOM)) & (seg[..., 0] >= 0)
        body = np.full(seg.shape[:2], -1, np.int32)
        body[hit] = self.m.geom_bodyid[seg[..., 0][hit]]
        depth = np.where(hit, depth, 0).astype(np.float32)
        return depth, body, col

    def _render_rays(self, d, rgb):
        K = self._K
        key = tuple(K.ravel())
        if self._rays_for != key:
            v, u = np.mgrid[0:self.H, 0:self.W].astype(np.float64)
            dirs = np.stack([(u + 0.5 - K[0, 2]) / K[0, 0], (v + 0.5 - K[1, 2]) / K[1, 1], np.ones_like(u)], -1)
            dirs = dirs.reshape(-1, 3)
            self._dirs = dirs / np.linalg.norm(dirs, axis=1, keepdims=True)
            self._rays_for = key
        n = len(self._dirs)
        vec = np.ascontiguousarray(self._dirs @ self._c2w[:3, :3].T)
        geomid = np.full(n, -1, np.int32)
        dist = np.full(n, -1.0)
        normal = np.zeros(3 * n) if rgb else None
        mujoco.mj_multiRay(self.m, d, self._c2w[:3, 3].copy(), vec.ravel(), GEOMGROUP, 1, -1, geomid, dist,
                           normal, n, 1e3)
        hit = geomid >= 0
        depth = np.where(hit, dist * self._dirs[:, 2], 0).astype(np.float32).reshape(self.H, self.W)
        body = np.full(n, -1, np.int32)
        body[hit] = self.m.geom_bodyid[geomid[hit]]
        col = None
        if rgb:
            shade = np.abs(np.einsum("ij,ij->i", normal.reshape(-1, 3), vec))
            c = np.zeros((n, 3))
            c[hit] = self.m.geom_rgba[geomid[hit], :3] * (0.35 + 0.65 * shade[hit, None])
            col = (np.clip(c, 0, 1) * 255).astype(np.uint8).reshape(self.H, self.W, 3)
        return depth, body.reshape(self.H, self.W), col
