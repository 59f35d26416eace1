"""Collision geometry and inertia of a link.

- :func:`decompose`: convex decomposition of a link's visual mesh into convex pieces
  (``coacd`` by default, its parameters in :class:`CollisionConfig`; ``vhacd`` via
  vhacdx, 5-7 s a mesh; ``hull``: one convex hull, instant, for tests and previews).
- :func:`inertial_from_pieces`: mass, centre of mass and inertia tensor from the convex
  pieces (closed by construction, unlike an observed visual surface) with a density.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np
import trimesh
from scipy.spatial import QhullError

from video2sim.articulation import Inertial, box_inertial

log = logging.getLogger(__name__)

METHODS = ("coacd", "vhacd", "hull")


@dataclass
class CollisionConfig:
    method: str = "coacd"
    max_pieces: int = 16  # coacd max_convex_hull / vhacd maxConvexHulls
    max_hull_vertices: int = 64  # per piece (MuJoCo and PhysX like small hulls)
    min_piece_volume_fraction: float = 1e-4  # drop slivers below this share of the hull volume
    # coacd (https://github.com/SarahWeiii/CoACD) parameters
    coacd_threshold: float = 0.08  # concavity; lower = more, finer pieces, slower
    coacd_preprocess_resolution: int = 40
    coacd_resolution: int = 1000
    coacd_mcts_nodes: int = 20
    coacd_mcts_iterations: int = 100
    coacd_mcts_max_depth: int = 2
    coacd_seed: int = 0
    # vhacd parameters
    vhacd_resolution: int = 100_000

    def __post_init__(self):
        if self.method not in METHODS:
            raise ValueError(f"collision method {self.method!r} not in {METHODS}")


def _hull(vertices: np.ndarray, max_vertices: int) -> trimesh.Trimesh | None:
    """Convex hull of a point set with at most ``max_vertices`` vertices, or None when
    the points are degenerate (flat or collinear)."""
    pts = np.unique(np.asarray(vertices, float).round(9), axis=0)
    if len(pts) < 4:
        return None
    h = _hull_raw(pts)
    if h is None:
        return None
    if len(h.vertices) > max_vertices:
        # keep the hull vertices farthest along a Fibonacci sphere of directions
        dirs = _sphere_dirs(max_vertices * 2)
        idx = np.unique(np.argmax(h.vertices @ dirs.T, axis=0))[:max_vertices]
        if len(idx) >= 4:
            h2 = _hull_raw(h.vertices[idx])
            if h2 is not None:
                h = h2
    if h.volume <= 0 or not h.is_watertight:
        return None
    return h


def _hull_raw(pts):
    try:
        return trimesh.convex.convex_hull(pts)
    except QhullError:  # flat or collinear input
        return None


def _sphere_dirs(n: int) -> np.ndarray:
    i = np.arange(n) + 0.5
    phi = np.arccos(1 - 2 * i / n)
    theta = np.pi * (1 + 5**0.5) * i
    return np.stack([np.cos(theta) * np.sin(phi), np.sin(theta) * np.sin(phi), np.cos(phi)], axis=1)


def _thicken(mesh: trimesh.Trimesh, eps: float = 2e-3) -> trimesh.Trimesh:
    """Box hull of a flat point set (a panel seen from one side), ``eps`` thick."""
    obb = mesh.bounding_box_oriented
    ext = np.maximum(obb.primitive.extents, eps)
    return trimesh.creation.box(extents=ext, transform=obb.primitive.transform)


def decompose(mesh: trimesh.Trimesh, cfg: CollisionConfig | None = None) -> list[trimesh.Trimesh]:
    """Convex pieces (watertight, positive volume, each ≤ ``max_hull_vertices``) of ``mesh``."""
    cfg = cfg or CollisionConfig()
    if mesh is None or len(mesh.faces) == 0:
        return []
    raw: list[np.ndarray] = []
    if cfg.method == "coacd":
        import coacd

        coacd.set_log_level("error")
        m = coacd.Mesh(np.asarray(mesh.vertices, float), np.asarray(mesh.faces, np.int64))
        parts = coacd.run_coacd(
            m,
            threshold=cfg.coacd_threshold,
            max_convex_hull=cfg.max_pieces,
            preprocess_resolution=cfg.coacd_preprocess_resolution,
            resolution=cfg.coacd_resolution,
            mcts_nodes=cfg.coacd_mcts_nodes,
            mcts_iterations=cfg.coacd_mcts_iterations,
            mcts_max_depth=cfg.coacd_mcts_max_depth,
            max_ch_vertex=cfg.max_hull_vertices,
            seed=cfg.coacd_seed,
        )
        raw = [np.asarray(v, float) for v, _ in parts]
    elif cfg.method == "vhacd":
        import vhacdx

        parts = vhacdx.compute_vhacd(
            np.asarray(mesh.vertices, float),
            np.asarray(mesh.faces, np.uint32),
            maxConvexHulls=cfg.max_pieces,
            resolution=cfg.vhacd_resolution,
            maxNumVerticesPerCH=cfg.max_hull_vertices,
        )
        raw = [np.asarray(v, float) for v, _ in parts]
    else:
        raw = [np.asarray(mesh.vertices, float)]
    pieces = [h for h in (_hull(v, cfg.max_hull_vertices) for v in raw) if h is not None]
    if pieces:
        total = sum(p.volume for p in pieces)
        pieces = [p for p in pieces if p.volume >= cfg.min_piece_volume_fraction * total]
    if not pieces:  # degenerate (flat) input: one thin box around it
        h = _hull(mesh.vertices, cfg.max_hull_vertices)
        pieces = [h if h is not None else _thicken(mesh)]
    return pieces


def inertial_from_pieces(pieces: list[trimesh.Trimesh], density: float, min_mass: float = 0.0) -> Inertial:
    """Mass properties of the union of convex pieces at ``density`` kg/m^3 (overlaps are
    counted twice; coacd pieces barely overlap). Mass is floored at ``min_mass`` by
    scaling the density, which keeps the centre of mass and the tensor's shape."""
    if density <= 0:
        raise ValueError(f"density {density} must be positive")
    if not pieces:
        raise ValueError("no collision pieces to take inertia from")
    masses, coms, tensors = [], [], []
    for p in pieces:
        q = p.copy()
        q.density = density
        masses.append(q.mass)
        coms.append(q.center_mass)
        tensors.append(q.moment_inertia)  # about its own centre of mass, mesh axes
    masses = np.asarray(masses)
    M = masses.sum()
    if M <= 0:
        raise ValueError("collision pieces have no volume")
    com = (masses[:, None] * np.asarray(coms)).sum(0) / M
    I = np.zeros((3, 3))
    for m, c, Ic in zip(masses, coms, tensors):
        r = np.asarray(c) - com
        I += Ic + m * (np.dot(r, r) * np.eye(3) - np.outer(r, r))
    if M < min_mass:
        I *= min_mass / M
        M = min_mass
    I = 0.5 * (I + I.T)
    ev = np.linalg.eigvalsh(I)
    if ev.min() <= 1e-12 * max(ev.max(), 1e-12):  # flat piece: fall back to its box
        ext = np.ptp(np.vstack([p.vertices for p in pieces]), axis=0)
        fb = box_inertial(M, np.maximum(ext, 1e-3))
        return Inertial(float(M), com, fb.inertia)
    return Inertial(float(M), com, I)
