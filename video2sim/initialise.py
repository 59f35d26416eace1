"""Motion-axis initialisation per segmented part (paper Sec. 4.3).

For each rigid group: the frame pair of largest motion, robust registration (Kabsch +
RANSAC on the track correspondences), the screw axis from (R, t) by Chasles' theorem,
the theta_min rule (below it the part translates: axis from the centroid's displacement,
position at the part centroid), then one axis fitted to every tracked frame at once with
per-frame joint values, the motion type by the paper's rule, and the pitch of RT parts."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from video2sim.geometry import screw_transform
from video2sim.screw import apply, fit_axis_to_transforms, motion_type, ransac_rigid, screw_from_transform
from video2sim.tracks import Tracks


@dataclass
class AxisConfig:
    theta_min_deg: float = 10.0  # paper Sec. 5.4
    phi_min: float = 0.05 * np.pi  # motion-type rule (paper Sec. 5.4)
    alpha_min_frac: float = 0.1  # x radius of the part's enclosing sphere
    max_fit_tracks: int = 250
    occam_ratio: float = 1.5  # R or T instead of RT if its track residual (75th percentile) is within this factor
    pitch_rms_frac: float = 0.1  # helical if |alpha - pitch*phi| rms <= this x max|alpha| (and <= 1 cm)


@dataclass
class PartMotion:
    motion_type: str | None
    direction: np.ndarray  # [3]
    point: np.ndarray  # [3]
    phi: np.ndarray  # [N] rad from frame 0
    alpha: np.ndarray  # [N] m from frame 0
    pitch: float | None
    radius: float

    def transforms(self) -> np.ndarray:
        """[N, 4, 4] part transform from frame 0 to each frame."""
        return np.stack([screw_transform(self.direction, self.point, p, a) for p, a in zip(self.phi, self.alpha)])

    def as_json(self, part_id: int, mask_pixels: int) -> dict:
        mt = self.motion_type or "RT"
        return {
            "id": part_id, "motion_type": mt,
            "axis_direction": [float(x) for x in self.direction / np.linalg.norm(self.direction)],
            "axis_point": [float(x) for x in self.point],
            "rotation": [float(x) for x in (self.phi if mt in ("R", "RT") else np.zeros_like(self.phi))],
            "translation": [float(x) for x in (self.alpha if mt in ("T", "RT") else np.zeros_like(self.alpha))],
            "pitch": self.pitch if mt == "RT" else None,
            "mask_pixels_frame0": int(mask_pixels),
        }


def _normals_at(cloud, K, c2w, pts: np.ndarray) -> np.ndarray:
    """Normals [P, 3] of frame-0 surface points pts [P, 3] from the frame's depth normals."""
    from video2sim.geometry import project

    _, N, _ = cloud
    h, w = N.shape[:2]
    uv, _ = project(pts, K, c2w)
    x = np.clip(np.floor(uv[:, 0]).astype(int), 0, w - 1)
    y = np.clip(np.floor(uv[:, 1]).astype(int), 0, h - 1)
    n = N[y, x]
    cam = c2w[:3, 3]
    flip = np.einsum("ij,ij->i", n, cam - pts) < 0
    n[flip] *= -1
    return n


def _depth_of(cloud, c2w) -> np.ndarray:
    """z-depth [H, W] of a frame_cloud (0 where invalid)."""
    P, _, valid = cloud
    z = (P - c2w[:3, 3]) @ c2w[:3, 2]
    return np.where(valid, z, 0.0)


def _track_residual(tr: Tracks, idx: np.ndarray, d, q, phi: dict, alpha: dict) -> float:
    """75th percentile of the distances between tracked points and the screw model's prediction, over the
    tracked frames."""
    X0 = tr.xyz[idx, 0]
    res = []
    for t in phi:
        ok = np.isfinite(tr.xyz[idx, t, 0])
        T = screw_transform(d, q, phi[t], alpha[t])
        res.append(np.linalg.norm(apply(T, X0[ok]) - tr.xyz[idx[ok], t], axis=1))
    return float(np.quantile(np.concatenate(res), 0.75)) if res else np.inf


def _fill_frames(values: np.ndarray, frames: list[int], n: int) -> np.ndarray:
    """Joint values known at ``frames`` (and 0 at frame 0) -> all frames by interpolation."""
    known = [0] + list(frames)
    return np.interp(np.arange(n), known, np.r_[0.0, values[frames]])


def init_part(tr: Tracks, idx: np.ndarray, T: dict, z0: np.ndarray, cfg: AxisConfig, clouds=None, K=None, c2w=None,
              seed: int = 0) -> PartMotion:
    """Initial motion of one rigid group of frame-0 tracks ``idx`` with per-frame transforms ``T``
    (frames where the tracks survive). With ``clouds`` (frame_cloud per frame), the joint
    values of every frame are then registered along the axis to that frame's depth."""
    rng = np.random.default_rng(seed)
    n = tr.xyz.shape[1]
    X0 = tr.xyz[idx, 0]
    c = np.median(X0, axis=0)
    radius = float(np.percentile(np.linalg.norm(X0 - c, axis=1), 95))
    # the frame of largest motion and a robust pair registration decide R-like vs T (theta_min)
    mag = {t: float(np.median(np.linalg.norm(apply(Tt, X0) - X0, axis=1))) for t, Tt in T.items() if t}
    j = max(mag, key=mag.get)
    m = np.isfinite(tr.xyz[idx, j, 0])
    Tj, _ = ransac_rigid(X0[m], tr.xyz[idx[m], j], 0.01 + 0.01 * z0[idx[m]], iters=300, rng=rng)
    sc = screw_from_transform(Tj, c)
    kind = "T" if np.degrees(abs(sc.angle)) < cfg.theta_min_deg else "RT"
    # one axis for every tracked frame (closed form), then the paper's type rule
    d, q, phi_d, alpha_d = fit_axis_to_transforms(T, c, kind)
    mt = motion_type(max(abs(v) for v in phi_d.values()), max(abs(v) for v in alpha_d.values()), radius,
                     cfg.phi_min, cfg.alpha_min_frac)
    if mt is None:
        return PartMotion(None, d, q, np.zeros(n), np.zeros(n), None, radius)
    if mt == "RT":  # model selection: a slide (or turn) must explain the tracks, not just appear in the fit
        res = {k: _track_residual(tr, idx, d, q, phi_d if k != "T" else {t: 0.0 for t in phi_d},
                                  alpha_d if k != "R" else {t: 0.0 for t in alpha_d}) for k in ("R", "T", "RT")}
        simple = [k for k in ("R", "T") if res[k] <= cfg.occam_ratio * res["RT"]]
        if simple:
            mt = min(simple, key=res.get)
    frames = sorted(phi_d)
    phi = _fill_frames(np.array([0.0] + [phi_d.get(t, 0.0) for t in range(1, n)]), frames, n)
    alpha = _fill_frames(np.array([0.0] + [alpha_d.get(t, 0.0) for t in range(1, n)]), frames, n)
    if mt == "R":
        alpha[:] = 0.0
    elif mt == "T":
        phi[:] = 0.0
    if clouds is not None:
        from video2sim.icp import joint_search, refine_screw

        ok = np.isfinite(X0).all(1)
        src = X0[ok] if ok.sum() <= 2000 else X0[ok][rng.choice(ok.sum(), 2000, replace=False)]
        src_n = _normals_at(clouds[0], K, c2w[0], src)
        last_tracked = max(T)
        for t in range(last_tracked + 1, n):  # tracks lost: search along the axis
            x_prev = {"R": [phi[t - 1]], "T": [alpha[t - 1]], "RT": [phi[t - 1], alpha[t - 1]]}[mt]
            x, _ = joint_search(src, src_n, d, q, mt, x_prev, _depth_of(clouds[t], c2w[t]),
                                K, c2w[t])
            if mt in ("R", "RT"):
                phi[t] = x[0]
            if mt in ("T", "RT"):
                alpha[t] = x[-1]
        d, q = refine_screw(src, src_n, d, q, mt, phi, alpha, clouds, K, c2w)
    # orient: positive joint values for the opening direction (the larger excursion)
    main = phi if mt in ("R", "RT") else alpha
    if main[np.argmax(np.abs(main))] < 0:
        d, phi, alpha = -d, -phi, -alpha
    pitch = None
    if mt == "RT" and np.abs(phi).max() > 1e-6:
        p = float(phi @ alpha / (phi @ phi))
        rms = float(np.sqrt(np.mean((alpha - p * phi) ** 2)))
        if rms <= min(0.01, cfg.pitch_rms_frac * np.abs(alpha).max()):
            pitch = p
    return PartMotion(mt, d, q, phi, alpha, pitch, radius)
