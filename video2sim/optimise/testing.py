"""Ground-truth initial states for tests and benchmarks: the true masks as segmentation,
the true axes perturbed by a known angle / offset, zero (or true) joint values, and track
correspondences from the true part motion (frame-0 depth points, visible in frame t)."""

from __future__ import annotations

import numpy as np

from video2sim.geometry import backproject, project, rotation_about, screw_transform
from video2sim.initialise import PartMotion


def perturb_direction(d: np.ndarray, deg: float, rng: np.random.Generator) -> np.ndarray:
    """d [3] rotated by exactly ``deg`` degrees about a random perpendicular axis."""
    d = np.asarray(d, float) / np.linalg.norm(d)
    a = np.cross(d, rng.normal(size=3))
    a /= np.linalg.norm(a)
    return rotation_about(a, np.radians(deg)) @ d


def gt_state(cap, perturb_deg: float = 0.0, offset_m: float = 0.0, seed: int = 0, track_points: int = 400,
             extra_static_box: tuple | None = None):
    """-> (parts [PartMotion], labels [N] x [H, W], tracks {id: {"X0", "Xt"}}, gt parts).
    ``extra_static_box`` (x0, y0, x1, y1) in pixels adds a fake part (last id) on static
    surface of every frame, whose tracks do not move (a mis-segmented static region)."""
    rng = np.random.default_rng(seed)
    gt = cap.ground_truth["parts"]
    n = cap.num_frames
    labels = [cap.gt_mask(i) for i in range(n)]
    d0 = cap.depth(0)
    c2w = cap.c2w_cv
    P0 = backproject(d0, cap.K, c2w[0])
    depths = [cap.depth(i) for i in range(n)]
    parts, tracks = [], {}

    def tracks_of(mask0, Ts):
        ys, xs = np.nonzero(mask0 & (d0 > 0))
        pick = rng.choice(len(ys), min(track_points, len(ys)), replace=False)
        X0 = P0[ys[pick], xs[pick]]
        Xt = np.full((len(X0), n, 3), np.nan)
        for t in range(n):
            X = X0 @ Ts[t][:3, :3].T + Ts[t][:3, 3]
            uv, z = project(X, cap.K, c2w[t])
            h, w = d0.shape
            ok = (z > 0) & (uv[:, 0] >= 0) & (uv[:, 0] < w) & (uv[:, 1] >= 0) & (uv[:, 1] < h)
            px = np.floor(uv[ok]).astype(int)
            vis = np.zeros(len(X), bool)
            vis[ok] = np.abs(depths[t][px[:, 1], px[:, 0]] - z[ok]) < 0.02 + 0.02 * z[ok]
            Xt[vis, t] = X[vis]
        return {"X0": X0, "Xt": Xt}

    for p in gt:
        d = np.asarray(p["axis_direction"], float)
        q = np.asarray(p["axis_point"], float)
        phi = np.asarray(p["rotation"], float)
        alpha = np.asarray(p["translation"], float)
        Ts = [screw_transform(d, q, a, b) for a, b in zip(phi, alpha)]
        tracks[p["id"]] = tracks_of(labels[0] == p["id"], Ts)
        dp = perturb_direction(d, perturb_deg, rng) if perturb_deg else d
        off = np.cross(dp, rng.normal(size=3))
        qp = q + offset_m * off / np.linalg.norm(off)
        parts.append(PartMotion(p["motion_type"], dp, qp, phi, alpha, p.get("pitch"), 0.0))
    if extra_static_box is not None:
        x0, y0, x1, y1 = extra_static_box
        k = len(gt) + 1
        for lab in labels:
            box = np.zeros_like(lab, bool)
            box[y0:y1, x0:x1] = True
            lab[box & (lab == 0)] = k
        tracks[k] = tracks_of(labels[0] == k, [np.eye(4)] * n)
        c = np.nanmedian(tracks[k]["X0"], axis=0)
        parts.append(PartMotion("RT", perturb_direction(np.array([0.0, 0, 1]), 30, rng), c, np.zeros(n), np.zeros(n),
                                None, 0.0))
    return parts, labels, tracks, gt
