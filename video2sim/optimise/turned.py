"""Joint values of the frames where a hinged part has turned its frame-0 surface away from
the camera (a door opened past edge-on shows its inner face, a fridge door swung wide).

The scene's Gaussians of a part come from frame 0, so once the camera sees only the part's
other side no rendered pixel and no frame-0 track says where the part is: the optimisation
leaves those frames where the initialisation put them, and the initialisation held the
last value its tracks gave. The label maps and the depth still show the other side, so here
each such frame's angle is the previous frame's plus the rotation about the part's axis
that best carries the previous frame's labelled points onto this frame's (a 1-D search,
trimmed nearest-neighbour distance), chained from the last frame that still faced the
camera. Only R parts; the axis is kept."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
from scipy.spatial import cKDTree

from video2sim.geometry import backproject, rotation_about
from video2sim.initialise import PartMotion


def facing_share(X0: np.ndarray, N0: np.ndarray, pm: PartMotion, c2w: np.ndarray) -> np.ndarray:
    """[N] share of a part's frame-0 surface points X0 [M, 3] (normals N0 [M, 3], facing the
    frame-0 camera) that face each frame's camera (c2w [N, 4, 4]) under the motion ``pm``."""
    T = pm.transforms()  # [N, 4, 4]
    out = np.zeros(len(T))
    for t in range(len(T)):
        X = X0 @ T[t, :3, :3].T + T[t, :3, 3]
        n = N0 @ T[t, :3, :3].T
        out[t] = float(np.mean(np.einsum("ij,ij->i", n, c2w[t, :3, 3] - X) > 0))
    return out


def label_points(depth: np.ndarray, K: np.ndarray, c2w: np.ndarray, mask: np.ndarray, max_pts: int = 1500,
                 seed: int = 0) -> np.ndarray:
    """World points [P, 3] of the mask [H, W] pixels with depth [H, W] (at most max_pts, evenly drawn)."""
    ok = mask & (depth > 0)
    P = backproject(depth, K, c2w)[ok]
    if len(P) > max_pts:
        P = P[np.random.default_rng(seed).choice(len(P), max_pts, replace=False)]
    return P


def _spin(P: np.ndarray, d: np.ndarray, q: np.ndarray, angle: float) -> np.ndarray:
    R = rotation_about(d, angle)
    return (P - q) @ R.T + q


def step_angle(P_prev: np.ndarray, P_next: np.ndarray, d: np.ndarray, q: np.ndarray, span: float = np.radians(12),
               keep: float = 0.7) -> float:
    """The rotation (rad) about the line (d, q) that best carries points P_prev [A, 3] onto
    P_next [B, 3]: mean of the ``keep`` smallest nearest-neighbour distances, both ways;
    a grid of 0.5 deg over +-span, then 0.05 deg around the best."""
    tree_next, tree_prev = cKDTree(P_next), cKDTree(P_prev)

    def cost(a: float) -> float:
        fwd = tree_next.query(_spin(P_prev, d, q, a))[0]
        bwd = tree_prev.query(_spin(P_next, d, q, -a))[0]
        return float(sum(np.sort(x)[: max(1, int(keep * len(x)))].mean() for x in (fwd, bwd)))

    best = 0.0
    for grid in (np.arange(-span, span + 1e-9, np.radians(0.5)), None):
        if grid is None:
            grid = best + np.arange(-np.radians(0.5), np.radians(0.5) + 1e-9, np.radians(0.05))
        best = float(grid[int(np.argmin([cost(a) for a in grid]))])
    return best


def refit_turned_away(pm: PartMotion, share: np.ndarray, points: list[np.ndarray], min_share: float = 0.5,
                      min_points: int = 100) -> tuple[PartMotion, list[int]]:
    """For an R part: each run of frames whose share of camera-facing frame-0 surface is
    below ``min_share`` takes its angles by chaining step_angle over the labelled points
    (points: each frame's world points [P_t, 3]) from the facing frame before the run, and,
    where a facing frame follows the run (the camera came round), also back from that one,
    the two chains blended linearly over the run (so the drift of neither piles up at its
    far end). A chain stops at a frame with fewer than ``min_points`` points; those frames
    keep their value. Returns the part and the frames changed."""
    if pm.motion_type != "R":
        return pm, []
    phi = pm.phi.copy()
    n = len(phi)
    d = pm.direction / np.linalg.norm(pm.direction)
    low = share < min_share
    low[0] = False
    enough = np.array([len(p) >= min_points for p in points])

    def chain(start: int, frames: range) -> dict:
        out, prev, val = {}, start, phi[start]
        for t in frames:
            if not (enough[prev] and enough[t]):
                break
            val = val + step_angle(points[prev], points[t], d, pm.point)
            out[t], prev = val, t
        return out

    changed, t = [], 1
    while t < n:
        if not low[t]:
            t += 1
            continue
        a = t
        while t < n and low[t]:
            t += 1
        b = t - 1  # the run a..b; a - 1 faces the camera
        fwd = chain(a - 1, range(a, b + 1))
        bwd = chain(b + 1, range(b, a - 1, -1)) if b + 1 < n else {}
        for f in range(a, b + 1):
            if f in fwd and f in bwd:
                w = (f - a + 1) / (b - a + 2)  # 0 near the run's start, 1 near its end
                phi[f] = (1 - w) * fwd[f] + w * bwd[f]
            elif f in fwd or f in bwd:
                phi[f] = fwd.get(f, bwd.get(f))
            else:
                continue
            changed.append(f)
    return replace(pm, phi=phi), changed
