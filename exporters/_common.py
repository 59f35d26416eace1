"""Helpers shared by the exporters: the mesh files of an asset and number formatting.

Layout (DESIGN.md "Asset"): ``meshes/<link>.obj`` visual mesh per link (link frame,
vertex colours), ``meshes/collision/<link>_<i>.stl`` convex pieces per link (link
frame), ``meshes/environment.obj`` the static scene (world frame) with ``--with-scene``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from video2sim.articulation import ArticulatedModel, Link


@dataclass
class MeshFiles:
    """Paths relative to the asset folder."""

    visual: dict[str, str] = field(default_factory=dict)
    collision: dict[str, list[str]] = field(default_factory=dict)
    environment: str | None = None


def write_meshes(model: ArticulatedModel, out_dir: str | Path) -> MeshFiles:
    """Write every link's visual and collision meshes under ``out_dir/meshes``."""
    out_dir = Path(out_dir)
    (out_dir / "meshes" / "collision").mkdir(parents=True, exist_ok=True)
    files = MeshFiles()
    for lk in model.links:
        if lk.visual is not None and len(lk.visual.faces):
            rel = f"meshes/{lk.name}.obj"
            lk.visual.export(out_dir / rel, file_type="obj", include_normals=False)
            files.visual[lk.name] = rel
        rels = []
        for i, piece in enumerate(lk.collision):
            rel = f"meshes/collision/{lk.name}_{i}.stl"
            piece.export(out_dir / rel, file_type="stl")
            rels.append(rel)
        files.collision[lk.name] = rels
    if model.environment is not None and len(model.environment.faces):
        files.environment = "meshes/environment.obj"
        model.environment.export(out_dir / files.environment, file_type="obj", include_normals=False)
    return files


def f(x: float) -> str:
    """A float as text that round-trips to well below 1e-9."""
    x = float(x)
    if x == 0:
        return "0"
    return f"{x:.12g}"


def vec(v) -> str:
    return " ".join(f(x) for x in np.asarray(v, float).ravel())


def rpy(R: np.ndarray) -> np.ndarray:
    """URDF/SDF roll-pitch-yaw (fixed axes X, Y, Z: R = Rz(y) Ry(p) Rx(r))."""
    return Rotation.from_matrix(np.asarray(R, float)[:3, :3]).as_euler("xyz")


def quat_wxyz(R: np.ndarray) -> np.ndarray:
    x, y, z, w = Rotation.from_matrix(np.asarray(R, float)[:3, :3]).as_quat()
    q = np.array([w, x, y, z])
    return q if w >= 0 else -q


def rotation_x_to(axis) -> np.ndarray:
    """A rotation taking +X onto unit ``axis`` (minimal angle; exact for ±X)."""
    a = np.asarray(axis, float)
    a = a / np.linalg.norm(a)
    x = np.array([1.0, 0.0, 0.0])
    c = float(np.dot(x, a))
    if c > 1 - 1e-12:
        return np.eye(3)
    if c < -1 + 1e-12:
        return np.diag([-1.0, -1.0, 1.0])  # 180 deg about Z
    v = np.cross(x, a)
    s = np.linalg.norm(v)
    return Rotation.from_rotvec(v / s * np.arctan2(s, c)).as_matrix()


def link_rgba(lk: Link) -> np.ndarray:
    """Mean vertex colour of the visual mesh (RGBA in [0, 1]), grey without one."""
    m = lk.visual
    if m is not None and m.visual is not None and getattr(m.visual, "kind", None) == "vertex":
        c = np.asarray(m.visual.vertex_colors, float)[:, :4] / 255.0
        if len(c):
            out = c.mean(0)
            out[3] = 1.0
            return out
    return np.array([0.7, 0.7, 0.7, 1.0])


def ensure_dir(out_dir: str | Path) -> Path:
    p = Path(out_dir)
    p.mkdir(parents=True, exist_ok=True)
    return p
