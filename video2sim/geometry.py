"""Camera and rigid-motion geometry shared by every stage.

Conventions (DESIGN.md):
- World frame: metres, z up (the synthetic scenes), right-handed.
- Poses in a capture's `transforms.json` are camera-to-world in OpenGL axes
  (x right, y up, z backwards). Internally we use OpenCV axes (x right, y down,
  z forward): ``c2w_cv = c2w_gl @ GL_TO_CV``.
- Intrinsics follow nerfstudio/COLMAP: continuous pixel coordinates, the centre of
  pixel (row j, column i) is at (u, v) = (i + 0.5, j + 0.5). A centred principal point
  is therefore cx = W / 2.
- Screw motion of a part from frame 0 to frame t: rotate by phi about the axis line
  (direction d, through point q), then translate by a along d (the two commute).
"""

from __future__ import annotations

import numpy as np

GL_TO_CV = np.diag([1.0, -1.0, -1.0, 1.0])  # flips y and z; its own inverse


def gl_to_cv(c2w: np.ndarray) -> np.ndarray:
    """[..., 4, 4] camera-to-world OpenGL axes -> OpenCV axes (and back: same matrix)."""
    return c2w @ GL_TO_CV


def intrinsic_matrix(fx: float, fy: float, cx: float, cy: float) -> np.ndarray:
    """3x3 K for continuous pixel coordinates (pixel centres at +0.5)."""
    return np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])


def pixel_grid(h: int, w: int) -> tuple[np.ndarray, np.ndarray]:
    """Continuous coordinates of the pixel centres: u [H, W], v [H, W]."""
    v, u = np.mgrid[0:h, 0:w].astype(np.float64)
    return u + 0.5, v + 0.5


def backproject(depth: np.ndarray, K: np.ndarray, c2w_cv: np.ndarray | None = None) -> np.ndarray:
    """z-depth [H, W] (metres) -> points [H, W, 3] in the camera frame, or the world
    frame when ``c2w_cv`` [4, 4] is given. Invalid depth (0) gives points at the camera."""
    h, w = depth.shape
    u, v = pixel_grid(h, w)
    x = (u - K[0, 2]) / K[0, 0] * depth
    y = (v - K[1, 2]) / K[1, 1] * depth
    pts = np.stack([x, y, depth.astype(np.float64)], axis=-1)
    if c2w_cv is not None:
        pts = pts @ c2w_cv[:3, :3].T + c2w_cv[:3, 3]
    return pts


def project(points: np.ndarray, K: np.ndarray, c2w_cv: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """World points [N, 3] -> continuous pixel coordinates uv [N, 2] and z-depth [N]."""
    w2c = np.linalg.inv(c2w_cv)
    pc = points @ w2c[:3, :3].T + w2c[:3, 3]
    z = pc[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        u = K[0, 0] * pc[:, 0] / z + K[0, 2]
        v = K[1, 1] * pc[:, 1] / z + K[1, 2]
    return np.stack([u, v], axis=-1), z


def skew(v) -> np.ndarray:
    """Cross-product matrix [3, 3] of v [3]: skew(v) @ x = v x x."""
    return np.array([[0, -v[2], v[1]], [v[2], 0, -v[0]], [-v[1], v[0], 0]])


def rotation_about(axis: np.ndarray, angle: float) -> np.ndarray:
    """Rodrigues: 3x3 rotation by ``angle`` (rad, right-handed) about unit ``axis``."""
    a = np.asarray(axis, dtype=np.float64)
    a = a / np.linalg.norm(a)
    kx = skew(a)
    return np.eye(3) + np.sin(angle) * kx + (1 - np.cos(angle)) * (kx @ kx)


def perpendicular_basis(d: np.ndarray) -> np.ndarray:
    """[3, 2] orthonormal basis (columns) of the plane perpendicular to unit d [3]."""
    a = np.array([1.0, 0.0, 0.0]) if abs(d[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    u = np.cross(d, a)
    u /= np.linalg.norm(u)
    return np.stack([u, np.cross(d, u)], 1)


def screw_transform(direction, point, phi: float, alpha: float) -> np.ndarray:
    """4x4 transform of a part from frame 0: rotate ``phi`` about the line
    (``direction``, ``point``), then translate ``alpha`` along ``direction``."""
    d = np.asarray(direction, dtype=np.float64)
    d = d / np.linalg.norm(d)
    q = np.asarray(point, dtype=np.float64)
    R = rotation_about(d, phi)
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = q - R @ q + alpha * d
    return T


def screw_transforms(direction, point, phi, alpha) -> np.ndarray:
    """screw_transform for many joint values at once: phi, alpha [C] -> [C, 4, 4]."""
    d = np.asarray(direction, dtype=np.float64)
    d = d / np.linalg.norm(d)
    q = np.asarray(point, dtype=np.float64)
    phi, alpha = np.broadcast_arrays(np.asarray(phi, np.float64), np.asarray(alpha, np.float64))
    kx = skew(d)
    R = np.eye(3) + np.sin(phi)[:, None, None] * kx + (1 - np.cos(phi))[:, None, None] * (kx @ kx)  # [C, 3, 3]
    T = np.tile(np.eye(4), (len(phi), 1, 1))
    T[:, :3, :3] = R
    T[:, :3, 3] = q - R @ q + alpha[:, None] * d
    return T


def look_at(eye: np.ndarray, target: np.ndarray, up=(0.0, 0.0, 1.0), roll: float = 0.0) -> np.ndarray:
    """Camera-to-world [4, 4] in OpenCV axes looking from ``eye`` at ``target``."""
    z = np.asarray(target, float) - np.asarray(eye, float)
    z /= np.linalg.norm(z)
    x = np.cross(z, np.asarray(up, float))
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    R = np.stack([x, y, z], axis=1)
    if roll:
        R = R @ rotation_about(np.array([0.0, 0.0, 1.0]), roll)
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = eye
    return T
