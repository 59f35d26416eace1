"""Motion-axis initialisation per segmented part (paper Sec. 4.3).

For each rigid group: the frame pair of largest motion, robust registration (Kabsch +
RANSAC on the track correspondences), the screw axis from (R, t) by Chasles' theorem,
the theta_min rule (below it the part translates: axis from the centroid's displacement,
position at the part centroid), then one axis fitted to every tracked frame at once with
per-frame joint values, the motion type by the paper's rule, and the pitch of RT parts."""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np

from video2sim.geometry import screw_transform, screw_transforms
from video2sim.screw import (
    apply,
    fit_axis_to_transforms,
    motion_type,
    ransac_rigid,
    screw_from_transform,
)
from video2sim.tracks import Tracks


@dataclass
class AxisConfig:
    theta_min_deg: float = 10.0  # paper Sec. 5.4
    pair_min_share: float = 0.5  # the pair registration that decides slide vs turn (theta_min) at the frame of
    # largest motion is trusted alone if this share of the tracks agrees with it; otherwise the larger of its turn
    # and that of the group's own transform there (segment._per_frame_transforms, fitted to all its tracks) counts.
    # cupboard_sensor_s3_slow's door_3 (333 tracks, 40 deg open at its last tracked frame): the pair's consensus,
    # 77 of 273 tracks, turned 9.8 deg, the group's 40.4, and the door came out T (AE 86 deg). Of ~250 init
    # calls on 16 bench scenes this changes that one and a 15-track piece of liftchair_mono_s2 (shares 0.21-0.50
    # are common on turning parts: the 1 cm + 1 % threshold is tight for a 40-70 deg turn)
    phi_min: float = 0.05 * np.pi  # motion-type rule (paper Sec. 5.4)
    alpha_min_frac: float = 0.1  # x radius of the part's enclosing sphere
    max_fit_tracks: int = 250
    occam_ratio: float = 1.5  # R or T instead of RT if its track residual (75th percentile) is within this factor
    pitch_rms_frac: float = 0.1  # helical if |alpha - pitch*phi| rms <= this x max|alpha| (and <= 1 cm)
    max_reverse_area_ratio: float = 0.5  # a part found in the reversed video: its frame-0 / last-frame image area
    # above this, frame 0 shows it as well and it was the forward pass's to find (its reversed copies were duplicates
    # or occlusion slips) ...
    min_forward_chance: float = 0.25  # ... if the forward pass had its chance: it seeded at least this many tracks in
    # the part's frame-0 footprint per track the reversed pass has on it. laptop_sensor_s2's lid, dark and seen at a
    # grazing angle at frame 0, got 91 forward seeds there (33 on the lid itself) against 496 reversed tracks, at an
    # area ratio of 0.501: it was dropped and the analysis found no part at all
    # depth-score gain (per point and frame, the mean of the scores at the forward tracks' frame-0 points and at the
    # reversed tracks' last-frame points) a part found by both passes needs to take the joined motion; a veto more
    # than a test. Detections of 36 bench scenes (standard and held-out, but the two uncached extras), 7 joinable:
    # the sensor swivels' seats gain 0.45 (seed 0) and 0.58 (seed 2: at frame 0 alone it lost 0.024 and stayed R);
    # the sensor door's reversed copies lose 0.02 and 0.31; the sensor lift chair's RT seat loses 0.10 (stays RT);
    # fridge_mono_s1 gains 0.16 (RT, as at frame 0 alone); fridge_mono_s2's T door gains 0.53 (RT; same final result)
    join_min_gain: float = -0.01
    join_max_gap: int = 3  # frames between the forward tracks' last and the reversed tracks' first frame where the
    # two passes share no frame: chained through the forward part's motion there (_join_passes)
    refine_joints: bool = True  # R / RT: refine the axis and the joint values together against depth (icp.refine_screw_joints)
    # with depth, a part the tracks leave ambiguous (the RT fit passes the paper's rule, the simpler types' residuals
    # are between depth_decides_ratio and occam_ratio x RT's) takes the type whose completed motion agrees best with
    # every frame's depth; RT must beat the best simpler one by rt_min_gain (_depth_score per point and frame).
    # Measured: a mono lift chair's seat (R / RT residual 1.25; 3 cm rise over its 35 tracked frames, 7.4 cm over the
    # video) gains 0.15 with RT; sensor fridge doors' spurious slides (1.31, 1.47) 0.02 or less. Below 1.15 the tracks
    # show no slide and depth is not asked: an RT motion fitted to depth on a fragment of a sensor lift chair's seat
    # (1.04, its tracks dead after 0.6 rad) gained 0.5 and survived as a false part
    depth_decides_ratio: float = 1.15
    rt_min_gain: float = 0.05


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
        return screw_transforms(self.direction, self.point, self.phi, self.alpha)

    def relative_to(self, a: int) -> "PartMotion":
        """This motion with its joint values counted from frame a (the identity there): one
        axis, so the motion from frame a to frame t is the screw by phi[t] - phi[a],
        alpha[t] - alpha[a]."""
        return replace(self, phi=self.phi - self.phi[a], alpha=self.alpha - self.alpha[a])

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
    Tj, inl = ransac_rigid(X0[m], tr.xyz[idx[m], j], 0.01 + 0.01 * z0[idx[m]], iters=300, rng=rng)
    turn = np.degrees(abs(screw_from_transform(Tj, c).angle))
    if inl.sum() < cfg.pair_min_share * m.sum():  # a weak consensus: the group's own transform there has a say
        turn = max(turn, np.degrees(abs(screw_from_transform(T[j], c).angle)))
    kind = "T" if turn < cfg.theta_min_deg else "RT"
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
        if simple and clouds is not None and all(res[k] >= cfg.depth_decides_ratio * res["RT"] for k in simple):
            return _type_by_depth(simple, d, q, phi_d, alpha_d, X0, radius, n, cfg, clouds, K, c2w, seed)
        if simple:
            mt = min(simple, key=res.get)
    return _complete_motion(mt, d, q, phi_d, alpha_d, X0, radius, n, cfg, clouds, K, c2w, rng)


def _type_by_depth(simple: list[str], d, q, phi_d: dict, alpha_d: dict, X0: np.ndarray, radius: float, n: int,
                   cfg: AxisConfig, clouds, K, c2w, seed: int) -> PartMotion:
    """A part whose tracks fit RT, but R or T (``simple``) nearly as well: each type's motion is
    completed against depth, and the one that agrees best with every frame's depth at the
    part's frame-0 points X0 [G, 3] is kept; RT must beat the best simpler type by
    cfg.rt_min_gain. The tracks die early on a turning part (a lift chair's seat rises 3 cm
    while they live, 7 cm by the end); depth sees the whole video."""
    motions = {k: _complete_motion(k, d, q, phi_d, alpha_d, X0, radius, n, cfg, clouds, K, c2w, np.random.default_rng(seed),
                                   helical=False) for k in simple + ["RT"]}
    score = dict(zip(motions, _depth_scores_at(X0, list(motions.values()), clouds, K, c2w)))
    best = max(simple, key=score.get)
    if score["RT"] <= score[best] + cfg.rt_min_gain:
        return motions[best]
    # the type from the free search (monocular depth scores a seat's helical rise below R by a hair); the
    # motion along the tracked frames' helix where they have one
    return _complete_motion("RT", d, q, phi_d, alpha_d, X0, radius, n, cfg, clouds, K, c2w, np.random.default_rng(seed))


def _complete_motion(mt: str, d, q, phi_d: dict, alpha_d: dict, X0: np.ndarray, radius: float, n: int,
                     cfg: AxisConfig, clouds, K, c2w, rng, helical: bool = True) -> PartMotion:
    """A part's motion of type mt from the axis (d, q) fitted to its tracked frames, with joint
    values phi_d / alpha_d {t: value} there: interpolated inside gaps; with ``clouds``, searched
    along the axis in the frames after the last tracked one and the axis refined against every
    frame's depth from its frame-0 points X0 [G, 3]; oriented (opening positive); the pitch
    of an RT part when its slide follows its turn. With ``helical``, an RT part whose tracked
    frames follow a helix is searched along it after them (_tracked_pitch)."""
    frames = sorted(phi_d)
    phi = _fill_frames(np.array([0.0] + [phi_d.get(t, 0.0) for t in range(1, n)]), frames, n)
    alpha = _fill_frames(np.array([0.0] + [alpha_d.get(t, 0.0) for t in range(1, n)]), frames, n)
    if mt == "R":
        alpha[:] = 0.0
    elif mt == "T":
        phi[:] = 0.0
    if clouds is not None:
        from video2sim.icp import refine_screw

        ok = np.isfinite(X0).all(1)
        src = X0[ok] if ok.sum() <= 2000 else X0[ok][rng.choice(ok.sum(), 2000, replace=False)]
        src_n = _normals_at(clouds[0], K, c2w[0], src)
        last_tracked = max(frames)
        # the part moves on smoothly: a step after the tracks die stays within a few times the
        # fastest tracked step (a jump is noise on a surface that barely shows in depth)
        v_phi = np.abs(np.diff(phi[: last_tracked + 1])).max(initial=0.0)
        v_alpha = np.abs(np.diff(alpha[: last_tracked + 1])).max(initial=0.0)
        span = (float(np.clip(3 * v_phi, np.radians(3.0), np.radians(25.0))), float(np.clip(3 * v_alpha, 0.01, 0.06)))
        helix = _tracked_pitch(mt, phi[: last_tracked + 1], alpha[: last_tracked + 1], radius, cfg) if helical else None
        for t in range(last_tracked + 1, n):  # tracks lost: search along the axis
            _search_joint(src, src_n, d, q, mt, phi, alpha, t, t - 1, clouds, K, c2w, span=span, pitch=helix)
        if cfg.refine_joints and mt != "T":  # a drawer's front cannot tell a tilted slide from a straight one: its tracks can
            d, q, phi, alpha = _refine_with_joints(src, src_n, d, q, mt, phi, alpha, clouds, K, c2w, span, last_tracked,
                                                   helix)
        else:
            d, q = refine_screw(src, src_n, d, q, mt, phi, alpha, clouds, K, c2w)
    d, phi, alpha = _orient(d, phi, alpha, mt)
    pitch = _helix_pitch(phi, alpha, cfg) if mt == "RT" and np.abs(phi).max() > 1e-6 else None
    return PartMotion(mt, d, q, phi, alpha, pitch, radius)


def _helix_pitch(phi: np.ndarray, alpha: np.ndarray, cfg: AxisConfig) -> float | None:
    """alpha ~ pitch x phi through the origin (joint values phi, alpha [T], phi not all 0):
    the pitch where the rms residual is within cfg.pitch_rms_frac x max|alpha| and 1 cm
    (helical), else None (two independent joints)."""
    from video2sim.screw import fit_pitch

    return fit_pitch(phi, alpha, cfg.pitch_rms_frac, 0.01)[0]


def _tracked_pitch(mt: str, phi: np.ndarray, alpha: np.ndarray, radius: float, cfg: AxisConfig) -> float | None:
    """The pitch of an RT part whose tracked frames (joint values phi, alpha [T]) rise with its
    turn, by a rise the type rule counts (alpha_min_frac x radius) and within the helical
    fit's tolerance (_helix_pitch); else None. After its tracks die such a part (a
    lift chair's seat) is searched along the helix: searched free against monocular depth,
    liftchair_mono_s1's seat sank 9 cm over the last third while it rose 2.4 cm."""
    if mt != "RT" or float(phi @ phi) < 1e-12 or np.abs(alpha).max() < cfg.alpha_min_frac * radius:
        return None
    return _helix_pitch(phi, alpha, cfg)


def _refine_with_joints(src, src_n, d, q, mt: str, phi: np.ndarray, alpha: np.ndarray, clouds, K, c2w, span,
                        last_tracked: int, pitch: float | None = None):
    """Axis (d, q) and joint values phi / alpha [N] refined together against the depth of the
    frames where the part shows (icp.refine_screw_joints); the frames after the last of those
    and after the last tracked one (the part turned away or out of view, its joint values
    searched along the old axis) are searched again along the new axis (a helical part's along
    its helix: ``pitch``, _tracked_pitch). Kept only if
    every frame's depth agrees at least as well as with the axis refined alone
    (icp.refine_screw, joint values held). Returns (d, q, phi, alpha)."""
    from video2sim.icp import refine_screw, refine_screw_joints

    d1, q1, phi1, alpha1, seen, scale = refine_screw_joints(src, src_n, d, q, mt, phi, alpha, clouds, K, c2w)
    if seen:
        for t in range(max(max(seen), last_tracked) + 1, len(phi)):
            _search_joint(src, src_n, d1, q1, mt, phi1, alpha1, t, t - 1, clouds, K, c2w, span=span, pitch=pitch)
    d0, q0 = refine_screw(src, src_n, d, q, mt, phi, alpha, clouds, K, c2w)
    M1 = PartMotion(mt, d1, q1, phi1, alpha1, None, 0.0).transforms()
    M0 = PartMotion(mt, d0, q0, phi, alpha, None, 0.0).transforms()
    sigma = max(0.002, scale)  # the depth's own noise, as the refinement's residuals measure it
    if _depth_score(src, src_n, M1, clouds, K, c2w, sigma) >= _depth_score(src, src_n, M0, clouds, K, c2w, sigma):
        return d1, q1, phi1, alpha1
    return d0, q0, phi, alpha


def _search_joint(src, src_n, d, q, mt: str, phi: np.ndarray, alpha: np.ndarray, t: int, t_from: int,
                  clouds, K, c2w, **search) -> None:
    """Frame t's joint value(s) searched along the axis (d, q) near frame ``t_from``'s,
    written into phi / alpha [N] in place (``pitch=p`` in search: a helical RT part's
    alpha follows p * phi, icp.joint_search)."""
    from video2sim.icp import joint_search

    x_prev = {"R": [phi[t_from]], "T": [alpha[t_from]], "RT": [phi[t_from], alpha[t_from]]}[mt]
    x, _ = joint_search(src, src_n, d, q, mt, x_prev, _depth_of(clouds[t], c2w[t]), K, c2w[t], solid=True, **search)
    if mt in ("R", "RT"):
        phi[t] = x[0]
    if mt in ("T", "RT"):
        alpha[t] = x[-1]


def _orient(d: np.ndarray, phi: np.ndarray, alpha: np.ndarray, mt: str):
    """Axis and joint values flipped so the larger excursion (the opening) is positive."""
    main = phi if mt in ("R", "RT") else alpha
    if main[np.argmax(np.abs(main))] < 0:
        return -d, -phi, -alpha
    return d, phi, alpha


def _depth_score(src: np.ndarray, src_n: np.ndarray, M: np.ndarray, clouds, K, c2w, sigma: float | None = None,
                 ref: int = 0) -> float:
    """Agreement of the part's frame-0 points src [P, 3] (normals src_n [P, 3]) carried by the
    transforms M [N, 4, 4] with every frame's depth: front-facing points score +1 where the depth
    agrees and -2 where the frame sees through them; mean per point and frame. With ``sigma``
    (m), an agreeing point scores exp(-dz^2 / 2 sigma^2) instead of 1: the agreement tolerance
    (1.5 cm + 2 %) is wide, and within it a door over-rotated by 2 deg scored as well as the
    true motion. With ``ref``, src is the part at that frame (M[ref] the identity), which is
    left out instead of frame 0."""
    from video2sim.geometry import project

    total = 0.0
    for t in range(len(M)):
        if t == ref:
            continue
        Q = apply(M[t], src)
        nQ = src_n @ M[t][:3, :3].T
        z_img = _depth_of(clouds[t], c2w[t])
        h, w = z_img.shape
        uv, z = project(Q, K, c2w[t])
        px = np.floor(np.nan_to_num(uv, nan=-1.0)).astype(int)
        ok = (z > 0) & (px[:, 0] >= 0) & (px[:, 0] < w) & (px[:, 1] >= 0) & (px[:, 1] < h)
        ok &= np.einsum("ij,ij->i", nQ, c2w[t][:3, 3] - Q) > 0
        dz = np.zeros(len(Q))
        dz[ok] = z_img[px[ok, 1], px[ok, 0]]
        ok &= dz > 0
        tol = 0.015 + 0.02 * z
        if sigma is None:
            agree = (ok & (np.abs(dz - z) < tol)).sum()
        else:
            agree = np.where(ok & (np.abs(dz - z) < tol), np.exp(-0.5 * ((dz - z) / sigma) ** 2), 0.0).sum()
        total += agree - 2.0 * (ok & (dz > z + tol)).sum()
    return total / max(1, len(src) * (len(M) - 1))


def refit_dense(pm: PartMotion, src: np.ndarray, src_n: np.ndarray, ref: int, clouds, K, c2w, rounds: int = 2,
                span=(0.1, 0.02), min_points: int = 100) -> PartMotion:
    """Refit a part's axis and joint values to the depth of every frame from its dense points
    src [P, 3] (normals src_n [P, 3]) at frame ``ref``, e.g. its label there: alternately
    re-search each frame's joint value(s) near the current ones along the current axis, then
    refine the axis (point-to-plane) with the joint values held. The track-based fit sees only
    the tracked texture; the label covers the whole surface. Kept only if it agrees better with
    the depth of the video than the motion it starts from."""
    from video2sim.icp import refine_screw

    if len(src) < min_points:
        return pm
    M_ref = pm.transforms()[ref]
    inv = np.linalg.inv(M_ref)
    src, src_n = apply(inv, src), src_n @ inv[:3, :3].T  # where the motion puts them at frame 0
    mt = pm.motion_type
    d, q = pm.direction.copy(), pm.point.copy()
    phi, alpha = pm.phi.copy(), pm.alpha.copy()
    n = len(phi)
    for _ in range(rounds):
        for t in range(1, n):
            _search_joint(src, src_n, d, q, mt, phi, alpha, t, t, clouds, K, c2w, span=span, steps=13,
                          min_gain=0.02)
        d, q = refine_screw(src, src_n, d, q, mt, phi, alpha, clouds, K, c2w)
    d, phi, alpha = _orient(d, phi, alpha, mt)
    pitch = pm.pitch
    if mt == "RT" and pitch is not None and np.abs(phi).max() > 1e-6:
        pitch = float(phi @ alpha / (phi @ phi))
    new = PartMotion(mt, d, q, phi, alpha, pitch, pm.radius)
    if _depth_score(src, src_n, new.transforms(), clouds, K, c2w) <= _depth_score(src, src_n, pm.transforms(), clouds, K, c2w):
        return pm
    return new


def mask_points(cloud, c2w, mask: np.ndarray, max_pts: int = 2000, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Frame points [P, 3] and camera-facing normals [P, 3] inside mask [H, W] (valid depth only,
    at most max_pts, a fixed random subset)."""
    P, N, valid = cloud
    sel = mask & valid
    pts, nrm = P[sel], N[sel].copy()
    if len(pts) > max_pts:
        keep = np.random.default_rng(seed).choice(len(pts), max_pts, replace=False)
        pts, nrm = pts[keep], nrm[keep]
    flip = np.einsum("ij,ij->i", nrm, c2w[:3, 3] - pts) < 0
    nrm[flip] *= -1
    return pts, nrm


@dataclass
class Found:
    """One part found by the tracks of one seed frame, its motion given in the forward video."""

    motion: PartMotion
    ref: int  # seed frame of its tracks: 0, or N-1 for a part found in the reversed video
    uv_ref: np.ndarray  # [G, 2] its tracks' pixels at ref
    X0: np.ndarray  # [G, 3] its tracks' points carried to frame 0 by the motion (seen there or not)
    Xt: np.ndarray  # [G, N, 3] its tracks' world points per frame, NaN where not tracked
    T_ref: dict = field(default_factory=dict)  # frame -> [4, 4] transform from frame ref, where its tracks measured it


def reverse_motion(pm: PartMotion) -> PartMotion:
    """A motion found in the time-reversed video (joint values from its frame 0 = our last
    frame) -> the same screw in the forward video, joint values from our frame 0."""
    d, phi, alpha = _orient(pm.direction, pm.phi[::-1] - pm.phi[-1], pm.alpha[::-1] - pm.alpha[-1], pm.motion_type)
    return PartMotion(pm.motion_type, d, pm.point, phi, alpha, pm.pitch, pm.radius)


def same_motion(a: PartMotion, b: PartMotion, max_deg: float = 5.0, max_dist: float = 0.03,
                max_joint: float = 0.15) -> bool:
    """Two motions of one part: same type, axis and joint values over the video."""
    from video2sim.metrics import axis_angle_deg, line_distance

    if a.motion_type != b.motion_type or axis_angle_deg(a.direction, b.direction) > max_deg:
        return False
    if a.motion_type in ("R", "RT") and line_distance(a.point, a.direction, b.point, b.direction) > max_dist:
        return False
    sign = np.sign(a.direction @ b.direction)
    return bool(np.abs(a.phi - sign * b.phi).max() < max_joint and np.abs(a.alpha - sign * b.alpha).max() < max_joint / 3)


def detect_parts(images, depths, fw, bw, K, c2w, clouds, cfg, reverse: bool = True) -> list[Found]:
    """Tracks seeded at frame 0 -> moving candidates -> rigid groups -> one motion each
    (segment.py, init_part). With ``reverse``, the same on the time-reversed video (tracks
    seeded at the last frame): a part barely visible at frame 0 (a closed lid seen edge-on, a
    small lever on holey depth) is found where it is open. Parts found twice keep the forward
    copy. ``cfg`` is analyze.InitConfig; fw / bw: flows t -> t+1 / t+1 -> t."""
    from video2sim.segment import free_space_evidence, group_rigid, moving_candidates
    from video2sim.tracks import chain, depth_at, seed_grid

    n = len(depths)
    out: list[Found] = []
    passes = [False, True] if reverse else [False]
    for rev in passes:
        if rev:
            o = np.arange(n)[::-1]
            ims, dps, cw, cl = [images[i] for i in o], [depths[i] for i in o], c2w[o], [clouds[i] for i in o]
            f1, f2 = [bw[n - 2 - i] for i in range(n - 1)], [fw[n - 2 - i] for i in range(n - 1)]
        else:
            ims, dps, cw, cl, f1, f2 = images, depths, c2w, clouds, fw, bw
        tr = chain(f1, f2, dps, K, cw, {0: seed_grid(dps[0], cfg.track_stride)}, images=ims)
        if not rev:
            seeds0 = tr.uv[:, 0]  # [M, 2] the forward pass's seed pixels at frame 0
        z0 = depth_at(dps[0], tr.uv[:, 0])
        cand = moving_candidates(tr, z0, cfg.seg, free_space_evidence(tr, dps, K, cw, cfg.seg))
        found: list[tuple[PartMotion, np.ndarray, dict]] = []
        for g in group_rigid(tr, cand, z0, cfg.seg, K=K, c2w=cw):
            if len(g.T) < 3:
                continue
            Ts = [g.T] + list(g.alt_T)
            pms = [init_part(tr, g.tracks, T, z0, cfg.axis, cl, K, cw) for T in Ts]
            # with alt_T, a merged-in piece's motion explained the whole group: keep the one depth agrees with
            k = _best_by_depth(pms, tr.xyz[g.tracks, 0], cl, K, cw)
            pm = pms[k]
            if pm.motion_type is not None:
                T_fw = {n - 1 - t: M for t, M in Ts[k].items()} if rev else Ts[k]
                found.append((reverse_motion(pm) if rev else pm, g.tracks, T_fw))
        # one part split by RANSAC: fold a group into a larger one with the same motion
        kept: list[tuple[PartMotion, np.ndarray, dict]] = []
        for pm, idx, T_fw in sorted(found, key=lambda f: -len(f[1])):
            j = next((k for k, (pk, _, _) in enumerate(kept) if same_motion(pk, pm)), None)
            if j is None:
                kept.append((pm, idx, T_fw))
            else:
                kept[j] = (kept[j][0], np.concatenate([kept[j][1], idx]), kept[j][2])
        for pm, idx, T_fw in kept:
            Xt = tr.xyz[idx][:, ::-1] if rev else tr.xyz[idx]  # [G, N, 3]
            X_ref = tr.xyz[idx, 0]
            X0 = apply(np.linalg.inv(pm.transforms()[n - 1]), X_ref) if rev else X_ref
            f = Found(pm, n - 1 if rev else 0, tr.uv[idx, 0], X0, Xt, T_fw)
            dup = [k for k, g in enumerate(out) if rev and g.ref == 0 and (same_motion(g.motion, pm, 8.0, 0.05, 0.25)
                                                                          or _same_surface(g, f, n))]
            if dup:  # found forward already: the forward copy is kept, joined by what only the reversed pass saw
                out[dup[0]] = _join_passes(out[dup[0]], f, n, cfg.axis, clouds, K, c2w)
            elif not (rev and _foreshortening(X0, X_ref, K, c2w, depths[0].shape) > cfg.axis.max_reverse_area_ratio
                      and _forward_chance(X0, seeds0, len(idx), K, c2w, depths[0].shape) >= cfg.axis.min_forward_chance):
                out.append(f)  # (a reversed-pass part that frame 0 shows as well: the forward pass had its chance)
    return out


def _join_passes(g: Found, f: Found, n: int, cfg: AxisConfig, clouds, K, c2w) -> Found:
    """One part found by both passes: g by the tracks from frame 0, f by those from the last
    frame. When they moved in different ways (a swivel chair turns while the forward tracks
    live and rises after they die: R forward, RT reversed), the two sets of tracked transforms
    are chained through a frame both measured into one set from frame 0, and the part takes
    the motion type that covers both (R + T or R + RT -> RT) if that set's fit still shows it
    by the paper's rule. Where the passes share no frame but lie at most cfg.join_max_gap frames
    apart (swivel_mono_s2: forward tracks in frames 0-15, reversed ones in 17-59), they are
    chained through the reversed pass's first frame, with g's motion there (its joint values
    followed by depth once its tracks died). Otherwise g is kept as it is."""
    a, b = g.motion.motion_type, f.motion.motion_type
    union = "RT" if {a, b} in ({"R", "T"}, {"R", "RT"}, {"T", "RT"}) else None
    common = sorted(set(g.T_ref) & set(f.T_ref) - {0})
    if union is None or set(f.T_ref) <= set(g.T_ref):
        return g
    if common:
        s = common[len(common) // 2]
        T_s = g.T_ref[s]
    else:
        s = min(f.T_ref)
        if s == 0 or s - max(g.T_ref) > cfg.join_max_gap:
            return g
        T_s = g.motion.transforms()[s]
    T0 = dict(g.T_ref)  # frame -> transform from frame 0
    via = np.linalg.inv(f.T_ref[s]) @ T_s  # frame 0 -> the last frame, through frame s
    for t, M in f.T_ref.items():
        T0.setdefault(t, M @ via)
    X0 = g.X0[np.isfinite(g.X0).all(1)]
    c = np.median(X0, axis=0)
    d, q, phi_d, alpha_d = fit_axis_to_transforms(T0, c, union)
    mt = motion_type(max(abs(v) for v in phi_d.values()), max(abs(v) for v in alpha_d.values()), g.motion.radius,
                     cfg.phi_min, cfg.alpha_min_frac)
    if mt != union:
        return g
    pm = _complete_motion(mt, d, q, phi_d, alpha_d, X0, g.motion.radius, n, cfg, clouds, K, c2w,
                          np.random.default_rng(0))
    # scored at both ends: the forward tracks' points at frame 0 and the reversed ones' at the last
    # frame. The frame-0 points alone hardly see what happens after they turn away: swivel_sensor_s2's
    # true motion scored 0.333 there against 0.324 with its 8.8 cm rise left out (the forward turn
    # alone 0.340); at the last frame 0.741 against -0.453
    fw = _depth_scores_at(g.X0, [pm, g.motion], clouds, K, c2w)
    last = _depth_scores_at(f.Xt[:, n - 1], [pm, g.motion], clouds, K, c2w, ref=n - 1)
    joined, alone = ((a_ + b_) / 2.0 for a_, b_ in zip(fw, last))
    if joined <= alone + cfg.join_min_gain:
        return g  # the chained transforms carry the reversed tracks' slips (a door's): depth has the last word
    return Found(pm, g.ref, g.uv_ref, g.X0, g.Xt, T0)


def _depth_scores_at(X0: np.ndarray, motions: list, clouds, K, c2w, max_pts: int = 1000, ref: int = 0) -> list[float]:
    """_depth_score of each motion at a part's points X0 [G, 3] at frame ``ref`` (frame 0 by
    default; NaN rows skipped; at most max_pts, a fixed random subset, and their normals,
    drawn once for all the motions), each motion counted from frame ref (PartMotion.relative_to)."""
    src = X0[np.isfinite(X0).all(1)]
    if len(src) > max_pts:
        src = src[np.random.default_rng(0).choice(len(src), max_pts, replace=False)]
    src_n = _normals_at(clouds[ref], K, c2w[ref], src)
    return [_depth_score(src, src_n, (m.relative_to(ref) if ref else m).transforms(), clouds, K, c2w, ref=ref)
            for m in motions]


def _best_by_depth(motions: list, X0: np.ndarray, clouds, K, c2w, max_pts: int = 1000) -> int:
    """Of candidate motions of one part (the first is the default), the index of the one that
    agrees best with every frame's depth (_depth_score) at the part's frame-0 points X0 [G, 3]."""
    ok = [i for i, m in enumerate(motions) if m.motion_type is not None]
    if len(ok) < 2:
        return ok[0] if ok else 0
    scores = _depth_scores_at(X0, [motions[i] for i in ok], clouds, K, c2w, max_pts)
    return ok[int(np.argmax(scores))]


def _foreshortening(X0: np.ndarray, X_ref: np.ndarray, K, c2w, shape) -> float:
    """Image area of a part at frame 0 (its points X0 [G, 3] there) over its area at the last
    frame (X_ref [G, 3] there): small for a lid closed edge-on or a part hidden at frame 0."""
    import cv2

    from video2sim.segment import _footprint

    ker = np.ones((3, 3), np.uint8)  # closes the seed grid (stride 2), widens a sliver little
    a0 = (cv2.dilate(_footprint(X0, K, c2w[0], shape), ker) > 0).sum()
    a1 = (cv2.dilate(_footprint(X_ref, K, c2w[-1], shape), ker) > 0).sum()
    return float(a0) / max(float(a1), 1.0)


def _forward_chance(X0: np.ndarray, seeds0: np.ndarray, n_tracks: int, K, c2w, shape) -> float:
    """Forward-pass seed pixels seeds0 [M, 2] inside a reversed-pass part's frame-0 footprint
    (its points X0 [G, 3] carried to frame 0, the footprint closed over the seed grid) per
    track the reversed pass has on the part (n_tracks)."""
    import cv2

    from video2sim.segment import _footprint

    fp = cv2.dilate(_footprint(X0, K, c2w[0], shape), np.ones((5, 5), np.uint8)) > 0
    px = np.floor(seeds0[np.isfinite(seeds0).all(1)]).astype(int)
    h, w = shape
    px = px[(px[:, 0] >= 0) & (px[:, 0] < w) & (px[:, 1] >= 0) & (px[:, 1] < h)]
    return float(fp[px[:, 1], px[:, 0]].sum()) / max(n_tracks, 1)


def _same_surface(a: Found, b: Found, n: int, max_deg: float = 15.0, min_overlap: float = 0.5,
                  max_line_dist: float = 0.03) -> bool:
    """Could two found parts be one: overlapping extents at frame 0 (b's points carried there by
    b's motion), near-parallel axes, and moving in the same frames. Loose on purpose: the two
    seed frames see different sides of a turning part, and the copy that lost its tracks may
    have drifted in type or joint values (parts of one cabinet open one after another). Two
    turning copies whose axis lines nearly coincide may lie further apart, up to the sum of
    their radii (the front and the back of a swivel chair's seat)."""
    from video2sim.metrics import axis_angle_deg, line_distance

    ca, cb = np.nanmedian(a.X0, axis=0), np.nanmedian(b.X0, axis=0)
    dist = np.linalg.norm(ca - cb)
    if dist > max(a.motion.radius, b.motion.radius):
        turning = {a.motion.motion_type, b.motion.motion_type} <= {"R", "RT"}
        if not (turning and dist <= a.motion.radius + b.motion.radius
                and line_distance(a.motion.point, a.motion.direction, b.motion.point, b.motion.direction) <= max_line_dist):
            return False
    if axis_angle_deg(a.motion.direction, b.motion.direction) > max_deg:
        return False

    def opening(pm):  # [N] bool: frames between 10 % and 90 % of the main joint's excursion
        v = np.abs(pm.phi if pm.motion_type in ("R", "RT") else pm.alpha)
        top = max(v.max(), 1e-9)
        t0, t1 = np.argmax(v >= 0.1 * top), np.argmax(v >= 0.9 * top)
        return (np.arange(len(v)) >= t0) & (np.arange(len(v)) <= t1)

    ma, mb = opening(a.motion), opening(b.motion)
    return (ma & mb).sum() >= min_overlap * min(ma.sum(), mb.sum())
