"""Small moving parts (a faucet lever, a lock handle: 100-200 px at 256x192) that the main
track path (initialise.detect_parts) misses: its stride-2 seed grid puts a handful of tracks
on them, full-resolution flow does not follow them (DIS patches are as wide as the part), and
its thresholds are sized for doors (DESIGN.md "Known hard parts": small handles need their
own path, lower thresholds inside candidate regions, finer resolution).

1. Candidate regions: per-pixel evidence of motion against the static scene from depth and
   poses alone: a pixel of the seed frame (frame 0, or the last frame for the reversed video)
   whose 3D point later frames see *through* (free space where the point should be) in many
   frames; minus what the found parts explain; thin streaks along silhouettes (depth-edge
   noise) removed; small connected regions survive.
2. Inside each region (dilated): a crop that follows the region's 3D centre through the video,
   upsampled (finer resolution), optical flow between the crops, dense tracks (every pixel of
   the region) chained there and mapped back to full-resolution pixels and world points; a
   track that jumps (slipped onto the background) ends there.
3. Candidate tracks by segment.moving_candidates with lowered thresholds (SmallPartConfig);
   the free-space evidence it requires keeps static tracks out.
4. One motion per part, fitted to every tracked frame at once (fit_joint: R about one line or
   T along one direction, robust, in each camera's axes weighted by the measured track noise):
   the few tracks of a small part make per-frame Kabsch fits (segment.group_rigid,
   initialise.init_part) turn by tens of degrees on depth noise. Tracks seeded at frame 0 and
   at the last frame are joined when one motion explains both, so together they cover the
   whole motion; the region's slower tracks that follow it are gathered (the hub next to the
   axis); theta_min decides R or T as in the paper; frames no track sees are registered along
   the axis to their depth (icp.joint_search). A fit that explains the tracks little better
   than "nothing moves" is dropped (depth noise, silhouettes), unless a turn fitted to the
   tracks' pixels does better (pixel_motion, pixel_turn.py: monocular depth puts a lever's
   points as far off as it moves).
The parts found join initialise.Found; analyze.run_init's prune_parts then labels them densely
(and drops false ones) and refits each axis to the labelled depth like any other part.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import cv2
import numpy as np

from video2sim.geometry import backproject, perpendicular_basis, project
from video2sim.pixel_turn import PixelTurnConfig, front_tracks, grow_turn, pixel_gain
from video2sim.pixel_turn import rotate_frames as _rotate  # Rodrigues: points [G, 3], angles [F] -> [G, F, 3]
from video2sim.screw import apply
from video2sim.tracks import Tracks, chain, depth_at, lift


@dataclass
class SmallPartConfig:
    enabled: bool = True
    evidence_step: int = 2  # every evidence_step-th frame is checked for seeing through a seed-frame pixel
    evidence_min_frames: int = 5  # frames that must see through a pixel for it to be candidate evidence
    evidence_erode_px: int = 3  # the whole neighbourhood must lie behind the point (depth edges, pose noise)
    open_px: int = 3  # opening of the evidence mask: removes 1-2 px streaks along silhouettes
    explained_dilate_px: int = 6  # pixels this close to a found part's footprint are its own
    min_region_px: int = 8  # evidence pixels a candidate region needs (after the opening)
    max_evidence_frac: float = 0.008  # of the image: more evidence is the main path's business
    max_region_frac: float = 0.02  # of the image, the grown region
    max_explained_frac: float = 0.2  # a region whose evidence lies more than this inside a found part is its
    max_regions: int = 3  # per seed frame, the most evidence first (each costs a crop's flow and a fit)
    seed_dilate_px: int = 5  # the region is grown by this much for seeding (evidence covers part of the part)
    crop_margin_px: int = 16  # full-resolution margin around the seeded region in the tracking crop
    crop_side_px: int = 224  # side of the upsampled crop (flow runs on it)
    max_scale: float = 6.0  # upsampling factor at most
    min_scale: float = 2.0  # a region that needs less is not small
    fb_px: float = 1.5  # forward-backward flow check, full-resolution pixels (times the scale in the crop)
    # a candidate track: displaced from its seed by cand_abs + cand_rel x depth (SegConfig: 2 cm + 3 %) in
    # cand_min_frames frames that also see through its seed point (segment.free_space_evidence), which is
    # what keeps static tracks out
    cand_abs: float = 0.005  # m
    cand_rel: float = 0.005  # of depth
    cand_min_frames: int = 3
    min_group_tracks: int = 6  # candidate tracks a small part needs (SegConfig.min_group_tracks is 12)
    join_dist: float = 0.05  # m: seed regions from frame 0 and from the last frame this close may hold one part
    join_factor: float = 1.3  # ... and do when one motion fitted to both leaves residuals at most this times larger
    min_sigma: float = 0.0005  # m: floor of the measured track noise
    max_step_abs: float = 0.03  # m: a track that jumps by more between frames has slipped off (cut_slips) ...
    max_step_sigma: float = 4.0  # ... plus this many times the depth noise of the region's tracks
    occam_ratio: float = 1.0  # R is kept when its residual times this is below T's (both fitted to all frames)
    min_gain: float = 3.0  # the motion's track residual must be this many times below the static one's
    max_axis_radii: float = 15.0  # a turning part's axis passes within this many radii (at least 2 cm) of its tracks
    pixels: PixelTurnConfig = field(default_factory=PixelTurnConfig)  # the turn fitted to pixels where 3D fails


def see_through_counts(ref: int, depths: list, K: np.ndarray, c2w: np.ndarray, frames, tol_abs: float,
                       tol_rel: float, erode_px: int = 3) -> np.ndarray:
    """[H, W] int: in how many of ``frames`` the 3D point of each valid pixel of frame ``ref``
    is seen through (the frame's depth, over an erode_px neighbourhood, lies more than
    tol_abs + tol_rel * z behind it). Static surfaces are seen where they are; a part that
    moved away leaves free space behind. Being occluded is no evidence."""
    d = depths[ref]
    sel = d > 0
    X = backproject(d, K, c2w[ref])[sel]  # [P, 3]
    cnt = np.zeros(len(X), np.int32)
    ker = np.ones((erode_px, erode_px), np.uint8)
    h, w = d.shape
    for t in frames:
        if t == ref:
            continue
        lo = cv2.erode(np.where(depths[t] > 0, depths[t], 1e4).astype(np.float32), ker)  # [H, W]
        uv, z = project(X, K, c2w[t])
        x, y = np.floor(uv[:, 0]).astype(int), np.floor(uv[:, 1]).astype(int)
        ok = (z > 0) & (x >= 0) & (x < w) & (y >= 0) & (y < h)
        behind = np.zeros(len(X), bool)
        lz = lo[y[ok], x[ok]]
        behind[ok] = (lz < 1e3) & (lz > z[ok] + tol_abs + tol_rel * z[ok])
        cnt += behind
    out = np.zeros(d.shape, np.int32)
    out[sel] = cnt
    return out


def explained_mask(found: list, ref: int, K, c2w, shape, dilate_px: int) -> np.ndarray:
    """[H, W] bool: frame ``ref`` pixels near the found parts (initialise.Found): their frame-0
    points carried by their motions, dilated (the tracks lie on a seed grid)."""
    from video2sim.segment import _footprint

    out = np.zeros(shape, np.uint8)
    for f in found:
        out |= _footprint(apply(f.motion.transforms()[ref], f.X0), K, c2w[ref], shape)
    ker = np.ones((2 * dilate_px + 1,) * 2, np.uint8)
    return cv2.dilate(out, ker) > 0


def candidate_regions(counts: np.ndarray, explained: np.ndarray, cfg: SmallPartConfig) -> list[np.ndarray]:
    """Seed regions [H, W] bool of small candidate parts: pixels seen through in enough frames,
    opened (silhouette streaks go), grown by cfg.seed_dilate_px; one region per connected piece
    with enough evidence, small enough, and mostly outside ``explained`` [H, W] bool (the found
    parts: where their tracks leave holes, on a dark door, the evidence of the door's motion
    continues into them). At most cfg.max_regions, the most evidence first."""
    ev = cv2.morphologyEx((counts >= cfg.evidence_min_frames).astype(np.uint8), cv2.MORPH_OPEN,
                          np.ones((cfg.open_px, cfg.open_px), np.uint8)) > 0
    grown = cv2.dilate(ev.astype(np.uint8), np.ones((2 * cfg.seed_dilate_px + 1,) * 2, np.uint8))
    k, cc = cv2.connectedComponents(grown, connectivity=8)
    max_px = cfg.max_evidence_frac * counts.size
    out = []
    for c in range(1, k):
        m = cc == c
        a = int((ev & m).sum())
        free = int((ev & m & ~explained).sum())
        if free < (1.0 - cfg.max_explained_frac) * a or not cfg.min_region_px <= free <= max_px \
                or m.sum() > cfg.max_region_frac * counts.size:
            continue
        out.append((free, m))
    return [m for _, m in sorted(out, key=lambda x: -x[0])[: cfg.max_regions]]


def crop_tracks(images: list, depths: list, K: np.ndarray, c2w: np.ndarray, region: np.ndarray,
                cfg: SmallPartConfig, flow) -> Tracks | None:
    """Dense tracks seeded at every pixel of ``region`` [H, W] bool (valid depth) in frame 0,
    followed through the video at finer resolution: each frame is cropped around the projection
    of the region's 3D centre (static scene assumed: the part moves a few cm) and upsampled; the
    flow between consecutive crops chains the tracks (tracks.chain, re-anchored to frame 0's
    crop). Returns Tracks in full-resolution pixels / world points (xyz NaN where the depth is
    invalid), or None when the region is not small."""
    d0 = depths[0]
    v, u = np.nonzero(region & (d0 > 0))
    if len(u) < 3:
        return None
    uv0 = np.stack([u + 0.5, v + 0.5], 1)  # [M, 2]
    centre = np.median(lift(uv0, d0[v, u], K, c2w[0]), axis=0)  # [3]
    side = max(u.max() - u.min(), v.max() - v.min()) + 1 + 2 * cfg.crop_margin_px  # full-resolution px
    s = min(cfg.max_scale, cfg.crop_side_px / side)
    if s < cfg.min_scale:
        return None
    cs = int(round(side * s))
    offs, cims, cdps = [], [], []
    for im, dp, cw in zip(images, depths, c2w):
        c, _ = project(centre[None], K, cw)
        o = c[0] - side / 2.0  # [2] full-resolution position of the crop's corner
        # crop pixel centre (i + 0.5) / s + o in continuous coordinates; OpenCV samples at integer centres
        M = np.array([[1 / s, 0, 0.5 / s + o[0] - 0.5], [0, 1 / s, 0.5 / s + o[1] - 0.5]])
        cims.append(cv2.warpAffine(im, M, (cs, cs), flags=cv2.INTER_CUBIC | cv2.WARP_INVERSE_MAP,
                                   borderMode=cv2.BORDER_REPLICATE))
        cdps.append(cv2.warpAffine(dp, M, (cs, cs), flags=cv2.INTER_NEAREST | cv2.WARP_INVERSE_MAP,
                                   borderMode=cv2.BORDER_CONSTANT))
        offs.append(o)
    offs = np.array(offs)  # [N, 2]
    n = len(images)
    cf = [flow(cims[i], cims[i + 1]) for i in range(n - 1)]
    cb = [flow(cims[i + 1], cims[i]) for i in range(n - 1)]
    tc = chain(cf, cb, cdps, K, c2w, {0: ((uv0 - offs[0]) * s).astype(np.float32)}, fb_px=cfg.fb_px * s,
               images=cims)
    uv = tc.uv / s + offs[None].astype(np.float32)  # [M, N, 2] full-resolution pixels
    xyz = np.full(uv.shape[:2] + (3,), np.nan)  # [M, N, 3]
    for t in range(n):
        ok = np.flatnonzero(np.isfinite(uv[:, t, 0]))
        z = depth_at(depths[t], uv[ok, t])
        ok, z = ok[z > 0], z[z > 0]
        xyz[ok, t] = lift(uv[ok, t], z, K, c2w[t])
    uv[~np.isfinite(xyz[..., 0])] = np.nan
    return Tracks(uv, xyz, np.zeros(len(uv0), int))


@dataclass
class TrackSet:
    """Tracks of one part seeded at one frame, in forward frame order."""

    ref: int  # seed frame
    X_ref: np.ndarray  # [G, 3] world points at the seed frame
    X: np.ndarray  # [G, N, 3] world points per frame, NaN where not tracked
    uv_ref: np.ndarray  # [G, 2] pixels at the seed frame
    region: np.ndarray  # [M, 3] world points of the whole seed region at the seed frame (moving or not)
    sigma: np.ndarray  # [3] noise of a static track's position in camera x, y, z (m): lateral from flow, z from depth
    X_region: np.ndarray | None = None  # [M, N, 3] every track of the seed region, forward order
    uv_region: np.ndarray | None = None  # [M, 2] their pixels at the seed frame
    uv: np.ndarray | None = None  # [G, N, 2] the tracks' pixels per frame, forward order (not cut at 3D jumps)


def cut_slips(tr: Tracks, max_step: float) -> Tracks:
    """The tracks (seeded at frame 0) ended where they jump by more than max_step m from their
    last valid position: flow on a small part slips off it onto the background behind, and
    follows that from then on."""
    xyz, uv = tr.xyz.copy(), tr.uv.copy()
    last = xyz[:, 0].copy()  # [M, 3]
    alive = np.isfinite(last[:, 0])
    for t in range(1, xyz.shape[1]):
        ok = np.isfinite(xyz[:, t, 0])
        jump = alive & ok & (np.linalg.norm(np.nan_to_num(xyz[:, t] - last), axis=1) > max_step)
        alive &= ~jump
        xyz[~alive, t], uv[~alive, t] = np.nan, np.nan
        keep = alive & ok
        last[keep] = xyz[keep, t]
    return Tracks(uv, xyz, tr.seed_frame)


def track_noise(tr: Tracks, static: np.ndarray, c2w: np.ndarray, floor: float) -> np.ndarray:
    """[3] robust noise (1.4826 x median absolute value, at least ``floor`` m) of the displacement
    from the seed of the tracks ``static`` [M] bool (the region's non-moving ones), in each
    frame's camera x, y, z."""
    ok = static[:, None] & np.isfinite(tr.xyz[..., 0])  # [M, N]
    ok[:, 0] = False
    if ok.sum() < 10:
        return np.full(3, 3 * floor)
    D = np.einsum("mni,nij->mnj", np.nan_to_num(tr.xyz - tr.xyz[:, :1]), c2w[:, :3, :3])[ok]  # [P, 3] camera axes
    return np.maximum(1.4826 * np.median(np.abs(D), axis=0), floor)


def _predict(sets: list, kind: str, d: np.ndarray, q: np.ndarray, x: np.ndarray) -> list:
    """Each set's X_ref carried to every frame by the joint values x [N] (absolute: a point at
    joint value x[ref] moves to x[t]) -> [G, N, 3] per set."""
    if kind == "R":
        return [_rotate(ts.X_ref, d, q, x - x[ts.ref]) for ts in sets]
    return [ts.X_ref[:, None] + (x - x[ts.ref])[None, :, None] * d for ts in sets]


def _irls(residual, jacobian, p: np.ndarray, f_scale: float, n_robust: int, iters: int = 30, tol: float = 1e-7):
    """Levenberg-Marquardt on the soft-L1 cost sum 2 f^2 (sqrt(1 + (r / f)^2) - 1) of the first
    n_robust residuals (the data) plus the plain squares of the rest (priors), by iteratively
    reweighted least squares (weights 1 / sqrt(1 + (r / f)^2)); the normal equations are only
    as large as the parameters. Returns (parameters, residuals)."""

    def cost(r):
        return float(np.sum(2 * f_scale**2 * (np.sqrt(1 + (r[:n_robust] / f_scale) ** 2) - 1)) + np.sum(r[n_robust:] ** 2))

    r = residual(p)
    c = cost(r)
    lam = 1e-3
    for _ in range(iters):
        J = jacobian(p)
        w = np.ones(len(r))
        w[:n_robust] = 1.0 / np.sqrt(1 + (r[:n_robust] / f_scale) ** 2)
        A = np.asarray((J.T @ J.multiply(w[:, None]).tocsr()).todense())  # J is sparse: the joint of a
        g = J.T @ (w * r)  # frame touches its frame's and its seed frame's rows only
        while True:
            step = np.linalg.solve(A + lam * np.diag(np.diag(A) + 1e-12), -g)
            r_new = residual(p + step)
            c_new = cost(r_new)
            if c_new < c or lam > 1e8:
                break
            lam *= 5.0
        if c_new >= c:
            break
        p, r, done = p + step, r_new, c - c_new < tol * c
        c, lam = c_new, max(lam / 3.0, 1e-7)
        if done:
            break
    return p, r


def fit_joint(sets: list, kind: str, c2w: np.ndarray, f_scale: float = 2.0, min_disp: float = 0.01,
              max_step: float | None = None, max_tracks: int = 80):
    """One screw axis and per-frame joint values fitted to every tracked frame of every track
    set (TrackSet: seeded at frame 0, or at the last frame in the reversed video) at once,
    robust least squares: kind "R" turns about a line, "T" slides along a direction. Residuals
    are taken in each frame's camera axes (c2w [N, 4, 4]) in units of the set's noise there
    (TrackSet.sigma: depth is several times noisier than the flow across the image; along a
    thin handle, which way the axis tilts shows only in a few mm of sideways drift), soft-L1 at
    f_scale. A small part's few tracks span a few cm: a rigid transform fitted per
    frame (Kabsch) turns by tens of degrees on depth noise alone; one axis shared by all frames
    does not, and the two seed frames' tracks together cover the whole motion. A quadratic prior
    on the joint's steps between frames (one unit per max_step: 0.03 rad or 5 mm by default)
    keeps a frame seen by a few slipping tracks from jumping and carries the joint values across
    frames no track sees. Returns (direction [3], point [3], joint values [N] (rad or m, from frame 0),
    75th percentile of the residuals in noise units where the tracks moved by more than
    min_disp m), or None without displacements. At most max_tracks tracks per set are used (a
    fixed random subset)."""
    sets = [ts if len(ts.X_ref) <= max_tracks else
            replace(ts, **{k: getattr(ts, k)[np.sort(np.random.default_rng(0).choice(len(ts.X_ref), max_tracks, replace=False))]
                           for k in ("X_ref", "X", "uv_ref")}) for ts in sets]

    n = sets[0].X.shape[1]
    step = max_step if max_step is not None else (0.03 if kind == "R" else 0.005)
    Rc = c2w[:, :3, :3]  # [N, 3, 3]: a world vector v in camera axes is v @ Rc[t]
    oks = [np.isfinite(ts.X[..., 0]) for ts in sets]  # [G, N] each
    Ds = [np.where(ok[..., None], ts.X - ts.X_ref[:, None], 0.0) for ts, ok in zip(sets, oks)]  # [G, N, 3]
    moving = [ok & (np.linalg.norm(D, axis=2) > 1e-3) for D, ok in zip(Ds, oks)]
    if sum(int(m.sum()) for m in moving) < 3:
        return None
    Dall = np.concatenate([D[m] for D, m in zip(Ds, moving)])  # [P, 3]
    Mall = np.concatenate([0.5 * (ts.X_ref[np.nonzero(m)[0]] + ts.X[m]) for ts, m in zip(sets, moving)])  # [P, 3] midpoints
    V = np.linalg.eigh(Dall.T @ Dall)[1]  # eigenvectors, ascending eigenvalues
    c = np.median(np.concatenate([ts.X_ref for ts in sets]), axis=0)
    best = None
    for d0 in [V[:, 0] if kind == "R" else V[:, 2]]:  # R: displacements are normal to the axis; T: along it
        e1, e2 = perpendicular_basis(d0).T
        E = np.stack([e1, e2], 1)  # [3, 2]
        if kind == "R":  # the perpendicular bisectors of the displacements meet on the axis
            uv = np.linalg.lstsq(Dall @ E, np.einsum("ij,ij->i", Dall, Mall - c), rcond=None)[0]
            q0 = c + E @ uv
        else:
            q0 = c
        # initial joint values: each set's median relative value, tied together (x[t] - x[ref] =
        # rel) with the smoothness prior, in least squares
        rows, rhs = [], []
        for ts, ok, D in zip(sets, oks, Ds):
            for t in range(n):
                if t == ts.ref or not ok[:, t].any():
                    continue
                if kind == "R":
                    p0, pt = (ts.X_ref[ok[:, t]] - q0) @ E, (ts.X[ok[:, t], t] - q0) @ E  # [g, 2]
                    rel = np.median(np.arctan2(p0[:, 0] * pt[:, 1] - p0[:, 1] * pt[:, 0], np.sum(p0 * pt, axis=1)))
                else:
                    rel = np.median(D[ok[:, t], t] @ d0)
                r = np.zeros(n)
                r[t], r[ts.ref] = 1.0, -1.0
                rows.append(r)
                rhs.append(rel)
        for t in range(n - 1):
            r = np.zeros(n)
            r[t], r[t + 1] = -1e-2, 1e-2
            rows.append(r)
            rhs.append(0.0)
        r = np.zeros(n)
        r[0] = 1.0
        x0 = np.linalg.lstsq(np.array(rows + [r]), np.array(rhs + [0.0]), rcond=None)[0]
        npar = 4 if kind == "R" else 2

        def model(p, d0=d0, E=E, q0=q0):
            d = d0 + E @ p[:2]
            d = d / np.linalg.norm(d)
            q = q0 + E @ p[2:4] if kind == "R" else q0
            return d, q, _predict(sets, kind, d, q, p[npar:])

        def residual(p):
            pred = model(p)[2]
            data = np.concatenate([(np.einsum("gni,nij->gnj", P - np.nan_to_num(ts.X), Rc) / ts.sigma)[ok].ravel()
                                   for P, ts, ok in zip(pred, sets, oks)])
            return np.r_[data, np.diff(p[npar:]) / step, p[npar]]  # frame 0 is the zero of the joint

        nd = sum(3 * int(ok.sum()) for ok in oks)

        def jacobian(p, eps=1e-6):
            """Sparse [nd + n, npar + n]: the axis columns by finite differences, the joint columns
            in closed form (d pred / d x_t = d x (pred - q) for R, d for T; minus that for x_ref)."""
            from scipy.sparse import csr_matrix

            base = residual(p)
            Ja = np.zeros((nd + n, npar))
            for k in range(npar):
                dp = np.zeros_like(p)
                dp[k] = eps
                Ja[:, k] = (residual(p + dp) - base) / eps
            rr, cc, vv = [np.repeat(np.arange(nd + n), npar)], [np.tile(np.arange(npar), nd + n)], [Ja.ravel()]
            d, q, pred = model(p)
            row = 0
            for P, ts, ok in zip(pred, sets, oks):
                g, f = np.nonzero(ok)
                dv = np.cross(d, P[g, f] - q) if kind == "R" else np.broadcast_to(d, (len(g), 3))  # [V, 3] world
                dc = (np.einsum("vi,vij->vj", dv, Rc[f]) / ts.sigma).ravel()  # [3V] camera axes, noise units
                rows = row + np.arange(3 * len(g))
                rr += [rows, rows]
                cc += [npar + np.repeat(f, 3), np.full(len(rows), npar + ts.ref)]
                vv += [dc, -dc]  # summed: 0 at the seed frame itself
                row += 3 * len(g)
            t = np.arange(n - 1)
            rr += [nd + t, nd + t, [nd + n - 1]]
            cc += [npar + t, npar + t + 1, [npar]]
            vv += [np.full(n - 1, -1.0 / step), np.full(n - 1, 1.0 / step), [1.0]]
            return csr_matrix((np.concatenate(vv), (np.concatenate(rr), np.concatenate(cc))), shape=(nd + n, npar + n))

        sol_x, sol_fun = _irls(residual, jacobian, np.r_[np.zeros(npar), x0], f_scale, nd)
        r = np.linalg.norm(sol_fun[:nd].reshape(-1, 3), axis=1)  # [valid]
        moved = np.concatenate([np.linalg.norm(D[ok], axis=1) > min_disp for D, ok in zip(Ds, oks)])
        q75 = float(np.quantile(r[moved], 0.75)) if moved.sum() >= 3 else np.inf
        if best is None or q75 < best[3]:
            d, q, _ = model(sol_x)
            best = (d, q, sol_x[npar:] - sol_x[npar], q75)
    return best


def grow_members(sets: list, kind: str, fit, c2w: np.ndarray, min_move: float = 3.0, max_res: float = 2.0,
                 gain: float = 3.0) -> list:
    """The track sets with every track of their seed regions that follows the fitted motion
    (fit_joint's (direction, point, joint values)): in the frames where the motion moves it by
    more than min_move noise units, its median residual is below max_res noise units and below
    1 / gain of the "nothing moves" residual. Free-space evidence marks only the far, fast end of
    a small lever as moving; its slow parts near the axis (the hub) fix where the axis lies."""
    d, q, x = fit[:3]
    out = []
    for ts in sets:
        if ts.X_region is None:
            out.append(ts)
            continue
        X_ref = ts.X_region[:, ts.ref]  # [M, 3]
        P = _predict([replace(ts, X_ref=X_ref)], kind, d, q, x)[0]  # [M, N, 3]
        ok = np.isfinite(ts.X_region[..., 0])

        def units(V):  # [M, N, 3] world -> [M, N] norm in noise units of the camera axes
            return np.linalg.norm(np.einsum("mni,nij->mnj", np.nan_to_num(V), c2w[:, :3, :3]) / ts.sigma, axis=2)

        moves = units(P - X_ref[:, None]) > min_move
        res, still = units(P - ts.X_region), units(ts.X_region - X_ref[:, None])
        use = ok & moves
        keep = np.zeros(len(X_ref), bool)
        for i in np.flatnonzero(use.sum(1) >= 3):
            r, s0 = np.median(res[i, use[i]]), np.median(still[i, use[i]])
            keep[i] = r < max_res and r * gain < s0
        out.append(replace(ts, X_ref=X_ref[keep], X=ts.X_region[keep], uv_ref=ts.uv_region[keep], uv=None))
    return out


def static_residual(sets: list, c2w: np.ndarray, min_disp: float = 0.01) -> float:
    """75th percentile, in noise units (TrackSet.sigma, camera axes of c2w [N, 4, 4]), of the
    track displacements from their seed points where they exceed min_disp m: the residual of
    the "nothing moves" model, on the entries fit_joint scores."""
    r = []
    for ts in sets:
        ok = np.isfinite(ts.X[..., 0])
        D = np.einsum("gni,nij->gnj", np.nan_to_num(ts.X - ts.X_ref[:, None]), c2w[:, :3, :3])[ok]  # [P, 3]
        keep = np.linalg.norm(D, axis=1) > min_disp
        r.append(np.linalg.norm(D[keep] / ts.sigma, axis=1))
    r = np.concatenate(r)
    return float(np.quantile(r, 0.75)) if len(r) >= 3 else 0.0


def pixel_motion(sets: list, K: np.ndarray, c2w: np.ndarray, cfg: PixelTurnConfig, min_gain: float, near: int = 10):
    """The turn of one part fitted to its tracks' pixels (pixel_turn.grow_turn), per track set
    with pixels, from the 3D fit (fit_joint) to the ``near`` frames next to its seed frame; the set
    explained best by ``min_gain`` or more against a static scene (pixel_gain) wins. Returns
    ([TrackSet]: its tracks kept (the near depth cluster, cut where they slipped), their seed
    points moved along their rays to the fitted depths; (direction, point, joint values [N], gain))
    or None."""
    best = None
    for ts in sets:
        if ts.uv is None:
            continue
        Rr, C = c2w[ts.ref, :3, :3], c2w[ts.ref, :3, 3]
        z = (ts.X_ref - C) @ Rr[:, 2]  # [G] seed depths
        fr = front_tracks(z, cfg.front_gap)
        if fr.sum() < cfg.min_start_tracks:
            continue
        if fr.sum() > cfg.max_tracks:  # a fixed random subset (the fit's time grows with the tracks)
            keep = np.sort(np.random.default_rng(0).choice(np.flatnonzero(fr), cfg.max_tracks, replace=False))
            fr = np.zeros(len(z), bool)
            fr[keep] = True
        X = ts.X[fr]  # [g, N, 3]
        Xw = X.copy()
        Xw[:, np.abs(np.arange(X.shape[1]) - ts.ref) > near] = np.nan
        init = fit_joint([replace(ts, X_ref=ts.X_ref[fr], X=Xw, uv_ref=ts.uv_ref[fr], uv=None)], "R", c2w)
        if init is None:
            continue
        uv = ts.uv[fr]  # [g, N, 2]
        grown = grow_turn(uv, np.isfinite(uv[..., 0]), ts.ref, K, c2w, z[fr], init[:3], cfg)
        if grown is None:
            continue
        fit, mask = grown
        gain = pixel_gain(uv, mask, ts.ref, K, c2w, z[fr], fit, cfg)
        if gain < min_gain or (best is not None and gain <= best[1][3]):
            continue
        keep = mask.sum(1) >= 3  # [g]
        u = ts.uv_ref[fr][keep]
        X_ref = lift(u, z[fr][keep] * np.exp(fit.scale[keep]), K, c2w[ts.ref])  # [G', 3] at the fitted depths
        Xk = np.where(mask[keep][..., None], X[keep], np.nan)
        kept = replace(ts, X_ref=X_ref, X=Xk, uv_ref=u, uv=np.where(mask[keep][..., None], uv[keep], np.nan))
        best = ([kept], (fit.direction, fit.point, fit.x, gain))
    return best


def small_motion(sets: list, clouds, K, c2w, axis_cfg, occam: float, max_axis_radii: float = 15.0, min_gain: float = 3.0,
                 grow_rounds: int = 2, refine: bool = False, fit_r=None, pixels: PixelTurnConfig | None = None):
    """initialise.PartMotion of one small part from its track sets (TrackSet), or None. R and T
    are each fitted to every tracked frame at once (fit_joint), after ``grow_rounds`` rounds of
    gathering the tracks that follow the likelier one (grow_members); R is kept when it turns by at
    least axis_cfg.theta_min_deg (the paper's theta_min rule) and explains the moving tracks
    better than T by the factor ``occam``, else T; then the paper's type rule (None: it does not
    move enough). Frames beyond the tracked ones are registered along the axis to each frame's
    depth (icp.joint_search, as init_part does); with ``refine``, the axis is then refined
    against every frame's depth (icp.refine_screw: off by default, the few noisy normals of a
    small part pull it off by degrees). When the 3D fits explain the tracks too little and
    ``pixels`` is given, the turn fitted to the tracks' pixels (pixel_motion) is tried instead: it
    is kept as R where it turns by theta_min about a line near the part. Returns (the motion or
    None, the track sets it was fitted to, whether by pixels)."""
    from video2sim.icp import joint_search, refine_screw
    from video2sim.initialise import PartMotion, _depth_of, _normals_at, _orient
    from video2sim.screw import motion_type

    n = sets[0].X.shape[1]
    candidates = sets
    fits = {"R": fit_r or fit_joint(sets, "R", c2w), "T": fit_joint(sets, "T", c2w)}
    if fits["R"] is None or fits["T"] is None:
        return None, sets, False
    # the likelier motion (theta_min rule) gathers the region's other tracks that follow it, and
    # both motions are fitted again to the same tracks
    first = "R" if np.degrees(np.abs(fits["R"][2]).max()) >= axis_cfg.theta_min_deg else "T"
    for _ in range(grow_rounds):
        grown = grow_members(sets, first, fits[first], c2w)
        if sum(len(ts.X_ref) for ts in grown) < sum(len(ts.X_ref) for ts in sets):
            break
        sets, fits[first] = grown, fit_joint(grown, first, c2w)
    other = "T" if first == "R" else "R"
    fits[other] = fit_joint(sets, other, c2w)
    if fits["R"] is None or fits["T"] is None:
        return None, sets, False
    by_pixels = False
    if static_residual(sets, c2w) < min_gain * min(fits["R"][3], fits["T"][3]):
        # the 3D motion explains the tracks little better than no motion: depth noise, or a part
        # whose 3D points are as far off as it moves; its pixels may still show it turning
        px = pixel_motion(candidates, K, c2w, pixels, min_gain) if pixels is not None and pixels.enabled else None
        if px is None:
            return None, sets, by_pixels
        sets, fits["R"], by_pixels = px[0], px[1], True
    turn = np.degrees(np.abs(fits["R"][2]).max())
    d, q, x, _ = fits["R"]
    X0 = np.concatenate([P[:, 0] for P in _predict(sets, "R", d, q, x)])  # [G, 3] every track at frame 0
    c = np.median(X0, axis=0)
    radius = float(np.percentile(np.linalg.norm(X0 - c, axis=1), 95))
    off = np.linalg.norm(np.cross(c - q, d))  # the axis' distance from the part
    # a slide is mimicked by a small turn about a far line: R must turn, about a line near the part
    near = turn >= axis_cfg.theta_min_deg and off <= max_axis_radii * max(radius, 0.02)
    if by_pixels and not near:
        return None, sets, by_pixels
    if not by_pixels and not (near and fits["R"][3] * occam < fits["T"][3]):
        kind = "T"
        d, q, x, _ = fits["T"]
        X0 = np.concatenate([P[:, 0] for P in _predict(sets, "T", d, q, x)])
        c = np.median(X0, axis=0)
        radius = float(np.percentile(np.linalg.norm(X0 - c, axis=1), 95))
    else:
        kind = "R"
    mt = motion_type(np.abs(x).max() if kind == "R" else 0.0, np.abs(x).max() if kind == "T" else 0.0, radius,
                     axis_cfg.phi_min, axis_cfg.alpha_min_frac)
    if mt is None:
        return None, sets, by_pixels
    seen = np.zeros(n, bool)  # [N] frames some track sees (the seed frames included)
    for ts in sets:
        seen |= np.isfinite(ts.X[..., 0]).sum(0) >= 3
    lo, hi = int(np.flatnonzero(seen).min()), int(np.flatnonzero(seen).max())
    x = x.copy()
    # tracks lost: search along the axis, outwards from the tracked frames. Not after the pixel fit:
    # its smoothness prior carries the joint to frame 0, and the search, on the depth that tilted
    # the 3D fit, turned faucet_mono_s1's lever by 94 deg (true 37)
    if not by_pixels and (lo > 0 or hi < n - 1):
        src = X0[np.isfinite(X0).all(1)]
        src_n = _normals_at(clouds[0], K, c2w[0], src)
        step = np.abs(np.diff(x[lo : hi + 1])).max(initial=0.0)
        span = (float(np.clip(3 * step, np.radians(3.0), np.radians(25.0))), float(np.clip(3 * step, 0.01, 0.06)))
        for t in list(range(hi + 1, n)) + list(range(lo - 1, 0, -1)):
            prev = t - 1 if t > hi else t + 1
            xt, _ = joint_search(src, src_n, d, q, mt, [x[prev]], _depth_of(clouds[t], c2w[t]), K, c2w[t], span=span,
                                 solid=True)
            x[t] = xt[0]
    phi, alpha = (x, np.zeros(n)) if mt == "R" else (np.zeros(n), x)
    if refine:
        src = X0[np.isfinite(X0).all(1)]
        d, q = refine_screw(src, _normals_at(clouds[0], K, c2w[0], src), d, q, mt, phi, alpha, clouds, K, c2w)
    d, phi, alpha = _orient(d, phi, alpha, mt)  # the opening positive
    return PartMotion(mt, d, q, phi, alpha, None, radius), sets, by_pixels


def _track_sets(images, depths, K, c2w, found: list, cfg, sc: SmallPartConfig, flow, reverse: bool) -> list:
    """Candidate tracks of small moving parts: per pass (frame 0; with ``reverse`` also the last
    frame, in the reversed video) the candidate regions, their fine-resolution tracks and the
    moving ones among them -> TrackSet per region (forward frame order)."""
    from video2sim.segment import free_space_evidence, moving_candidates

    n = len(depths)
    seg = replace(cfg.seg, cand_abs=sc.cand_abs, cand_rel=sc.cand_rel, cand_min_frames=sc.cand_min_frames)
    out = []
    for rev in ([False, True] if reverse else [False]):
        o = np.arange(n)[::-1] if rev else np.arange(n)
        ims, dps, cw = [images[i] for i in o], [depths[i] for i in o], c2w[o]
        counts = see_through_counts(0, dps, K, cw, range(0, n, sc.evidence_step), cfg.seg.depth_abs,
                                    cfg.seg.depth_rel, sc.evidence_erode_px)
        explained = explained_mask(found, o[0], K, c2w, depths[0].shape, sc.explained_dilate_px)
        for region in candidate_regions(counts, explained, sc):
            tr = crop_tracks(ims, dps, K, cw, region, sc, flow)
            if tr is None:
                continue
            uv_all = tr.uv  # [M, N, 2] before the 3D slip cut: the pixel fit cuts its own
            tr = cut_slips(tr, sc.max_step_abs + sc.max_step_sigma * track_noise(tr, np.ones(len(tr.xyz), bool), cw,
                                                                                sc.min_sigma)[2])
            z0 = depth_at(dps[0], tr.uv[:, 0])
            cand = moving_candidates(tr, z0, seg, free_space_evidence(tr, dps, K, cw, seg))
            idx = np.flatnonzero(cand)
            if len(idx) < sc.min_group_tracks:
                continue
            X = tr.xyz[idx][:, ::-1] if rev else tr.xyz[idx]  # [G, N, 3] forward order
            out.append(TrackSet(n - 1 if rev else 0, tr.xyz[idx, 0], X, tr.uv[idx, 0], tr.xyz[:, 0],
                                track_noise(tr, ~cand, cw, sc.min_sigma), tr.xyz[:, ::-1] if rev else tr.xyz,
                                tr.uv[:, 0], uv_all[idx][:, ::-1] if rev else uv_all[idx]))
    return out


def _group_sets(sets: list, c2w: np.ndarray, max_dist: float, factor: float) -> list:
    """Track sets of one part (seen from frame 0 and from the last frame, where it shows other
    sides and other pixels): joined when their seed regions lie within ``max_dist`` and one
    turning motion fitted to both explains them about as well (residual within ``factor``) as
    a motion fitted to each alone. Returns (list of TrackSet, the R fit of fit_joint to them) per part."""
    from scipy.spatial import cKDTree

    groups = [[ts] for ts in sets]
    alone = [fit_joint([ts], "R", c2w) for ts in sets]
    merged = True
    while merged:
        merged = False
        for i in range(len(groups)):
            for j in range(i + 1, len(groups)):
                refs_i, refs_j = {ts.ref for ts in groups[i]}, {ts.ref for ts in groups[j]}
                if refs_i & refs_j:
                    continue
                ri, rj = np.concatenate([ts.region for ts in groups[i]]), np.concatenate([ts.region for ts in groups[j]])
                if cKDTree(ri).query(rj, k=1)[0].min() > max_dist:
                    continue
                both = fit_joint(groups[i] + groups[j], "R", c2w)
                if both is None or alone[i] is None or alone[j] is None:
                    continue
                if both[3] <= factor * max(alone[i][3], alone[j][3]):
                    groups[i] = groups[i] + groups[j]
                    alone[i] = both
                    del groups[j], alone[j]
                    merged = True
                    break
            if merged:
                break
    return list(zip(groups, alone))


def find_small_parts(images, depths, fw, bw, K, c2w, clouds, found: list, cfg, reverse: bool = True) -> list:
    """Small moving parts not among ``found`` (initialise.Found): candidate regions from
    see-through evidence, fine-resolution dense tracks inside them, once from frame 0 and
    (``reverse``) once in the time-reversed video from the last frame (a lever seen end-on at
    frame 0 shows its length when lifted); the track sets of one part from both ends are joined
    and one motion is fitted to all of them (small_motion). Returns new initialise.Found parts
    (ref: the seed frame with more tracks, uv_ref its tracks' pixels there; X0 / Xt: the tracks
    of both seed frames, so G differs from uv_ref's). ``cfg`` is analyze.InitConfig (its ``small``:
    SmallPartConfig); fw / bw (the full-resolution flows) are not used: the crops get their own."""
    from video2sim.flow import make_flow
    from video2sim.initialise import Found

    sc: SmallPartConfig = cfg.small
    if not sc.enabled:
        return []
    out = []
    sets = _track_sets(images, depths, K, c2w, found, cfg, sc, make_flow(cfg.flow_model), reverse)
    for group, fit_r in _group_sets(sets, c2w, sc.join_dist, sc.join_factor):
        pm, fitted, by_pixels = small_motion(group, clouds, K, c2w, cfg.axis, sc.occam_ratio, sc.max_axis_radii,
                                             sc.min_gain, fit_r=fit_r, pixels=sc.pixels)
        if pm is None:
            continue
        if by_pixels:  # its tracks: the near ones, up to where they slipped, at their fitted depths
            group = fitted
        M = pm.transforms()  # [N, 4, 4]
        X0 = np.concatenate([apply(np.linalg.inv(M[ts.ref]), ts.X_ref) for ts in group])  # [G, 3]
        Xt = np.concatenate([ts.X for ts in group])  # [G, N, 3]
        main = max(group, key=lambda ts: len(ts.X_ref))
        out.append(Found(pm, main.ref, main.uv_ref, X0, Xt))
    return out
