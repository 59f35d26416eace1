"""Moving-part segmentation (replacing FlowI-SAM, paper Sec. 4.2) from depth + poses + tracks.

1. Candidates: tracks whose 3D position, after ego-motion compensation (world frame),
   leaves its seed position by more than 2 cm + 3 % of depth in several frames — motion
   decided over long baselines, not per frame pair (DESIGN.md "Known hard parts").
2. Rigid groups: sequential RANSAC on rigid transforms over candidate tracks (at the frame
   of largest motion), refined per frame with Kabsch and re-checked over the whole video.
3. Dense labels: each pixel of frame t is tested against every motion hypothesis (static,
   and each part's per-frame transform): its 3D point is carried to other frames and must
   agree with their depth; seeing *through* where the point should be (free-space
   violation) is strong evidence against. Membership follows rigid-motion and depth
   consistency, not flow magnitude; ambiguous pixels (near hinges) take the majority label
   of their confident neighbours.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np

from video2sim.geometry import skew
from video2sim.screw import apply, kabsch, ransac_rigid
from video2sim.tracks import Tracks


@dataclass
class SegConfig:
    cand_abs: float = 0.02  # m
    cand_rel: float = 0.03  # of depth
    cand_min_frames: int = 3
    fit_abs: float = 0.012  # rigid-fit inlier threshold, m
    fit_rel: float = 0.012  # of depth
    min_group_tracks: int = 12
    member_quantile: float = 0.8  # of a track's per-frame residuals, must be below the threshold
    ransac_iters: int = 300
    slide_max_deg: float = 10.0  # hypotheses turning less are slides: checked for timing over the video (drawers)
    max_broken_frames: int = 2  # frames a member may leave its group's motion by > 2x the fit threshold
    broken_rel: float = 0.1  # ... plus this fraction of the motion's displacement there
    hyp_check_frames: int = 10  # frames a RANSAC hypothesis' inliers must also follow it in (0: only its own frame)
    split_min_frames: float = 4.0  # tracks whose clearly moving members reach half their largest displacement this
    # many frames apart (medians, quartiles not interleaved: segment._timings_apart) move at different times: a
    # RANSAC group of them is cut in two if both halves slide and each half's motion misses the other's tracks in
    # some frames (_slides, _break_away, _split_by_timing), and two such groups are not merged (merge_groups).
    # drawer_sensor_s2 (held-out seed): drawers stacked one above the other, opening in frames 36-48 and 45-57 by 18
    # and 16 cm, were one group (a turn about a line under them fits the upper one's lead within the fit threshold,
    # 3 cm at 1.5 m, until frame 46; half-way frames 41 and 49), and so were two others
    split_by_timing: bool = True  # the two tests above. analyze turns them off under monocular-like depth
    # (depth_align.MONO_LIKE_SPREAD): there the half-way frames are noisy, the cuts kept mixtures and multiplied
    # static patches, and drawer_mono_s1 and drawer_mono_s2 each lost a drawer (drawer_sensor_s2: 4 -> 6 found)
    max_groups: int = 12
    static_epi_px: float = 0.5  # a group whose tracks, in the frames its motion moves them most, keep to the
    # static scene's epipolar lines (median distance, px) is static: its 3D "motion" is the depth's error
    # (segment._static_like). Forward passes of 7 mono and 2 sensor bench scenes (256x192): static groups
    # 0.06-2.1 px (7 of 11 below 0.5), parts 0.81-25 px (the fridge's freezer 0.81, the sensor swivel seat 1.13:
    # turns about a vertical axis move along a sideways camera's epipolar lines)
    static_max_shift: float = 0.12  # ... and whose motion moves its tracks there by less than this share of their
    # depth (median): a depth error moves a static patch by a few percent of its distance, a part moving along the
    # epipolar lines (a door turning about a vertical hinge, seen by a sideways camera) by more. Forward passes of 5
    # mono scenes: the groups under static_epi_px that are static 0.035-0.071; parts 0.17-0.25 (fridge_mono_s1's
    # door_l: 207 and 40 tracks at 0.44 and 0.29 px were set aside)
    max_static_groups: int = 12  # static groups group_rigid sets aside before it stops
    merge_epi_ratio: float = 5.5  # merge_groups keeps apart two groups whose epipolar scores (_epi_score) differ by
    # more: a static patch next to a part (the floor an opening drawer covers and drags tracks over) is not a
    # piece of it. Pairs merged on 9 mono / sensor forward passes: one part's pieces differ by 1.0-4.9x; a part
    # and a static patch by 6.3-27x (drawer_mono_s1's drawer_2 was lost in such a union)
    hyp_frames: int = 12  # frames each pixel is checked against
    frame0_all_frames: bool = True  # frame 0's pixels are checked against every frame
    depth_abs: float = 0.015  # depth agreement, m
    depth_rel: float = 0.02  # of depth
    region_dilate_px: int = 15
    grow_rounds: int = 2  # frame-0 labels re-tested in a region grown from themselves (grow_labels)
    min_part_pixels: int = 40  # at frame 0, full resolution
    min_track_support: float = 0.3  # fraction of a group's own tracks its frame-0 label must keep
    min_frame0_support: float = 0.5  # share of a part's tracks, carried to frame 0 by its motion and lying on frame
    # 0's observed surface, that must lie within frame0_support_radius of its final frame-0 label
    # (frame0_support, analyze: a part found in the reversed video whose frame-0 label is not where its motion
    # puts its tracks). Inits of 9 bench scenes: true parts 0.92-1.00; the false parts the optimiser kept 0.00
    # (fridge_mono_s1's side panel, 131 tracks) and 0.05 (door_mono_s1)
    frame0_support_radius: float = 0.05  # m
    frame0_min_on_share: float = 0.25  # ... judged only where this share of its tracks lies on frame 0's surface
    # (fridge_mono_s1's and door_mono_s1's false parts: all of them)
    texture_tol: float = 12.0  # grey levels: texture difference at which a depth agreement counts (1 + e^-1) / 2
    snap_edges: bool = True  # label borders re-cut along the image's edges at the end (boundaries.py)


@dataclass
class Group:
    tracks: np.ndarray  # [G] track indices
    T: dict = field(default_factory=dict)  # frame -> [4, 4] transform from frame 0
    alt_T: list = field(default_factory=list)  # motions of merged-in pieces that explain the whole group
    epi: float = float("nan")  # _epi_score, px (NaN: no poses, or the motion never moves the tracks)


def _thresh(z: np.ndarray, a: float, r: float) -> np.ndarray:
    return a + r * z


def free_space_evidence(tr: Tracks, depths: list[np.ndarray], K: np.ndarray, c2w: np.ndarray, cfg: SegConfig) -> np.ndarray:
    """[M, N] bool: evidence, from depth and poses alone, that the track's point moved by frame t:
    frame t sees *through* its frame-0 point (the whole 3x3 neighbourhood lies behind it), or
    frame 0 sees through its frame-t position. Being occluded is no evidence (flow spilling
    from an occluder onto the background it covers must not count)."""
    from video2sim.geometry import project

    X0 = tr.xyz[:, 0]
    out = np.zeros(tr.xyz.shape[:2], bool)
    ker = np.ones((3, 3), np.uint8)

    def behind(points, t):
        uv, z = project(points, K, c2w[t])
        d = depths[t]
        lo = _sample_depth(cv2.erode(np.where(d > 0, d, 1e4).astype(np.float32), ker), uv)
        return np.isfinite(lo) & (lo < 1e3) & (z > 0) & (lo > z + cfg.depth_abs + cfg.depth_rel * z)

    for t in range(1, tr.xyz.shape[1]):
        ok = np.isfinite(tr.xyz[:, t, 0])
        ev = behind(X0, t)
        ev2 = np.zeros(len(X0), bool)
        ev2[ok] = behind(tr.xyz[ok, t], 0)
        out[:, t] = ok & (ev | ev2)
    return out


def moving_candidates(tr: Tracks, z0: np.ndarray, cfg: SegConfig, evidence: np.ndarray | None = None) -> np.ndarray:
    """[M] bool: tracks (seeded at frame 0) displaced in the world frame over long baselines
    in frames that also carry free-space evidence of motion."""
    disp = np.linalg.norm(tr.xyz - tr.xyz[:, :1], axis=2)  # [M, N]
    thr = _thresh(z0, cfg.cand_abs, cfg.cand_rel)[:, None]
    big = np.nan_to_num(disp, nan=0.0) > thr
    if evidence is not None:
        big &= evidence
    return big.sum(1) >= cfg.cand_min_frames


def row_quantile(x: np.ndarray, ok: np.ndarray, q: float) -> np.ndarray:
    """np.quantile (linear interpolation) of each row of x [R, C] over its entries where
    ok [R, C], inf for a row with none: all rows at once (one sort) instead of a quantile call
    per row (140 000 calls, 20 s of the fridge's init). -> [R]"""
    k = ok.sum(1)  # [R]
    srt = np.sort(np.where(ok, x, np.inf), axis=1)  # the valid entries first, in order
    pos = (np.maximum(k, 1) - 1) * q
    lo = np.floor(pos).astype(int)
    hi = np.minimum(lo + 1, np.maximum(k - 1, 0))
    rows = np.arange(len(x))
    a, b = srt[rows, lo], srt[rows, hi]
    frac = pos - lo
    with np.errstate(invalid="ignore"):  # numpy's own lerp, so the values are np.quantile's to the bit
        out = np.where(frac >= 0.5, b - (b - a) * (1 - frac), a + (b - a) * frac)
        out = np.where(frac > 0, out, a)
    return np.where(k > 0, out, np.inf)


def _per_frame_transforms(tr: Tracks, idx: np.ndarray, thr: np.ndarray, rng, max_step_deg: float = 20.0,
                          max_step_m: float = 0.15, min_frac: float = 0.1) -> dict:
    """Kabsch per frame over the group's tracks valid there (RANSAC-robust). The run stops at
    the first frame with too few tracks or an implausible jump from the previous frame (the
    surviving tracks have then slipped off the part); later frames are left unknown."""
    from scipy.spatial.transform import Rotation

    out = {0: np.eye(4)}
    X0 = tr.xyz[idx, 0]
    c = np.median(X0, axis=0)
    prev = np.eye(4)
    for t in range(1, tr.xyz.shape[1]):
        m = np.isfinite(tr.xyz[idx, t, 0])
        if m.sum() < max(6, min_frac * len(idx)):
            break
        T, inl = ransac_rigid(X0[m], tr.xyz[idx[m], t], thr[idx[m]], iters=50, rng=rng)
        if inl.sum() < max(6, 0.3 * m.sum()):
            break
        T = kabsch(X0[m][inl], tr.xyz[idx[m], t][inl])
        dR = np.degrees(np.linalg.norm(Rotation.from_matrix(T[:3, :3] @ prev[:3, :3].T).as_rotvec()))
        dc = np.linalg.norm(apply(T, c[None]) - apply(prev, c[None]))
        if dR > max_step_deg or dc > max_step_m:
            break
        out[t] = prev = T
    return out


def _turn_deg(T: np.ndarray) -> float:
    """Rotation angle of a rigid transform T [4, 4], degrees."""
    return float(np.degrees(np.arccos(np.clip((np.trace(T[:3, :3]) - 1.0) / 2.0, -1.0, 1.0))))


def _consistent_over_time(tr: Tracks, pick: np.ndarray, inl: np.ndarray, thr: np.ndarray, cfg: SegConfig) -> np.ndarray:
    """The inliers inl [I] of a 3-track hypothesis pick [3] at its frame that also follow the
    same three tracks' rigid motion in cfg.hyp_check_frames frames spread over the video (in
    cfg.member_quantile of those where both are tracked). Drawers of one cabinet slide the same
    way by the same amount at the end: one frame cannot tell them apart, their timing can."""
    from video2sim.screw import _kabsch_batch

    n = tr.xyz.shape[1]
    frames = np.unique(np.linspace(1, n - 1, cfg.hyp_check_frames).round().astype(int))
    frames = frames[np.isfinite(tr.xyz[pick][:, frames, 0]).all(0)]
    if len(frames) < 2:
        return inl
    X0 = tr.xyz[:, 0]
    R, t = _kabsch_batch(np.broadcast_to(X0[pick], (len(frames), 3, 3)),
                         np.swapaxes(tr.xyz[pick][:, frames], 0, 1))  # [F, 3, 3], [F, 3]
    pred = np.einsum("fij,nj->nfi", R, X0[inl]) + t[None]  # [I, F, 3]
    res = np.linalg.norm(pred - tr.xyz[inl][:, frames], axis=2)  # [I, F], NaN where not tracked
    ok = np.isfinite(res)
    follow = (np.nan_to_num(res, nan=np.inf) < thr[inl, None]) & ok
    need = np.ceil(cfg.member_quantile * ok.sum(1))
    moved = np.linalg.norm(pred - X0[inl][:, None], axis=2)  # [I, F]
    broken = (np.nan_to_num(res, nan=0.0) > 2.0 * thr[inl, None] + cfg.broken_rel * moved).sum(1)
    return inl[(follow.sum(1) >= need) & (ok.sum(1) >= 2) & (broken <= cfg.max_broken_frames)]


def epipolar_distance(tr: Tracks, K: np.ndarray, c2w: np.ndarray) -> np.ndarray:
    """Pixel distance [M, N] of each track's position at frame t from the epipolar line of its
    frame-0 position, under the camera poses c2w [N, 4, 4] (OpenCV axes): what a static point's
    track keeps to whatever its depth (NaN where not tracked; 0 at frame 0)."""
    Ki = np.linalg.inv(K)
    m, n = tr.uv.shape[:2]
    h0 = np.concatenate([tr.uv[:, 0], np.ones((m, 1))], 1)  # [M, 3]
    out = np.zeros((m, n))
    for t in range(1, n):
        T = np.linalg.inv(c2w[t]) @ c2w[0]  # camera 0 -> camera t
        line = h0 @ (Ki.T @ skew(T[:3, 3]) @ T[:3, :3] @ Ki).T  # [M, 3] epipolar lines in frame t (fundamental matrix)
        ht = np.concatenate([tr.uv[:, t], np.ones((m, 1))], 1)
        with np.errstate(invalid="ignore", divide="ignore"):
            out[:, t] = np.abs(np.einsum("mi,mi->m", line, ht)) / np.linalg.norm(line[:, :2], axis=1)
    return out


def _top_moved_frames(tr: Tracks, members: np.ndarray, T: dict, epi: np.ndarray, cfg: SegConfig) -> list[int]:
    """The frames where a group's motion T moves its tracks most: of those where it moves them
    by more than cfg.cand_abs (median over the tracks) and epi [M, N] is known, the quarter (at
    least 3) with the largest moves. The largest moves, not every moved frame: a drawer still
    shut in most of its frames "moves" there by its depth's error too (drawer_mono_s1: 0.5 px
    of epipolar distance over all such frames, 22 px over the top quarter)."""
    X0 = tr.xyz[members, 0]
    moves = []  # (median displacement, frame)
    for t, Tt in T.items():
        if t and np.isfinite(epi[members, t]).any():
            shift = float(np.median(np.linalg.norm(apply(Tt, X0) - X0, axis=1)))
            if shift > cfg.cand_abs:
                moves.append((shift, t))
    return [t for _, t in sorted(moves, reverse=True)[:max(3, len(moves) // 4)]]


def _epi_score(tr: Tracks, members: np.ndarray, T: dict, epi: np.ndarray, cfg: SegConfig,
               top: list[int] | None = None) -> float:
    """How far (px) a group's tracks leave the static scene's epipolar lines (epi [M, N]) where
    its motion T moves them most (``top``, by default _top_moved_frames): the median over those
    frames of the tracks' median distance. NaN when the motion never moves them."""
    top = _top_moved_frames(tr, members, T, epi, cfg) if top is None else top
    if not top:
        return float("nan")
    return float(np.median([np.nanmedian(epi[members, t]) for t in top]))


def _relative_shift(tr: Tracks, members: np.ndarray, T: dict, top: list[int], z0: np.ndarray) -> float:
    """The median over the frames ``top`` of the median displacement of a group's tracks under
    its motion T, each over its frame-0 depth z0 [M]; NaN without frames."""
    X0 = tr.xyz[members, 0]
    if not top:
        return float("nan")
    return float(np.median([np.median(np.linalg.norm(apply(T[t], X0) - X0, axis=1) / z0[members]) for t in top]))


def _static_like(score: float, shift: float, cfg: SegConfig) -> bool:
    """Whether a group with epipolar score ``score`` (_epi_score) whose motion moves its tracks
    by ``shift`` of their depth there (_relative_shift) is static: a patch of static surface
    whose depth errors make it move in 3D (monocular depth) moves along its pixels' rays, which
    the pixels do not show, and by no more than the depth's error. A group that never moves
    (NaN) is left to the later tests."""
    return bool(score < cfg.static_epi_px and shift < cfg.static_max_shift)


def group_rigid(tr: Tracks, cand: np.ndarray, z0: np.ndarray, cfg: SegConfig, seed: int = 0,
                K: np.ndarray | None = None, c2w: np.ndarray | None = None) -> list[Group]:
    """Sequential RANSAC: peel off the largest rigidly moving group of candidates, repeat. With
    the intrinsics K and poses c2w [N, 4, 4], a group the static scene's epipolar geometry
    explains (_static_like) is set aside as static instead of kept (up to
    cfg.max_static_groups of them): under monocular depth the static background breaks into
    rigid patches that took the group budget from real parts (drawer_mono_s1: 7 of 12
    groups static, one drawer never grouped)."""
    rng = np.random.default_rng(seed)
    epi = epipolar_distance(tr, K, c2w) if K is not None and c2w is not None else None
    n_static = 0
    thr = _thresh(z0, cfg.fit_abs, cfg.fit_rel)
    thr_c = _thresh(z0, cfg.cand_abs, cfg.cand_rel)
    disp = np.nan_to_num(np.linalg.norm(tr.xyz - tr.xyz[:, :1], axis=2), nan=0.0)
    left = np.flatnonzero(cand)
    groups: list[Group] = []
    X0 = tr.xyz[:, 0]
    while len(left) >= cfg.min_group_tracks and len(groups) < cfg.max_groups:
        best_inl = None
        for _ in range(cfg.ransac_iters // 10):
            s = rng.choice(left)
            j = int(np.argmax(disp[s]))
            # only tracks that are displaced at frame j can support a motion hypothesis there
            movers = left[disp[left, j] > thr_c[left]]
            near = movers[np.linalg.norm(X0[movers] - X0[s], axis=1) < 0.25]
            if len(near) < 3:
                continue
            for _ in range(10):
                pick = rng.choice(near, 3, replace=False)
                T = kabsch(X0[pick], tr.xyz[pick, j])
                res = np.linalg.norm(apply(T, X0[movers]) - tr.xyz[movers, j], axis=1)
                inl = movers[res < thr[movers]]
                if cfg.hyp_check_frames and len(inl) >= cfg.min_group_tracks and _turn_deg(T) < cfg.slide_max_deg:
                    inl = _consistent_over_time(tr, pick, inl, thr, cfg)
                if best_inl is None or len(inl) > len(best_inl):
                    best_inl = inl
        if best_inl is None or len(best_inl) < cfg.min_group_tracks:
            break
        members = _split_by_timing(tr, best_inl, thr, cfg) if cfg.split_by_timing else best_inl
        for _ in range(2):  # refine over all frames, re-check membership
            T = _per_frame_transforms(tr, members, thr, rng)
            res = np.full((len(left), tr.xyz.shape[1]), np.nan)
            moved = np.zeros((len(left), tr.xyz.shape[1]), bool)
            shift = np.zeros((len(left), tr.xyz.shape[1]))  # [L, N] the hypothesis' displacement
            for t, Tt in T.items():
                pred = apply(Tt, X0[left])
                res[:, t] = np.linalg.norm(pred - tr.xyz[left, t], axis=1)
                shift[:, t] = np.linalg.norm(pred - X0[left], axis=1)
                moved[:, t] = shift[:, t] > thr_c[left]
            ok = np.isfinite(res)
            # a high quantile, not the median: parts that move at other times (drawers of one
            # cabinet) must not ride along with the group's majority
            med = row_quantile(res, ok, cfg.member_quantile)
            # evidence: frames where the hypothesis moves the track and the track follows
            follows = ((res < thr[left, None]) & moved & ok).sum(1)
            broken = (np.nan_to_num(res, nan=0.0) > 2.0 * thr[left, None] + cfg.broken_rel * shift).sum(1)
            if max(_turn_deg(Tt) for Tt in T.values()) >= cfg.slide_max_deg:
                broken[:] = 0  # a turning part: its far tracks are the noisy ones, and parts turn about different lines
            members = left[(med < thr[left]) & (follows >= 2) & (broken <= max(cfg.max_broken_frames, 0.05 * len(T)))]
            if len(members) < cfg.min_group_tracks:
                break
        # the refit may have taken in a drawer that moves at another time (its turn, fitted to both, lifts the
        # broken test)
        if cfg.split_by_timing and len(members) >= cfg.min_group_tracks:
            members = _split_by_timing(tr, members, thr, cfg)
        if len(members) < cfg.min_group_tracks:
            left = np.setdiff1d(left, best_inl)
            continue
        T = _per_frame_transforms(tr, members, thr, rng)
        left = np.setdiff1d(left, members)
        score, shift = float("nan"), float("nan")  # NaN: never static
        if epi is not None:
            top = _top_moved_frames(tr, members, T, epi, cfg)
            score = _epi_score(tr, members, T, epi, cfg, top)
            shift = _relative_shift(tr, members, T, top, z0)
        if _static_like(score, shift, cfg):
            n_static += 1
            if n_static >= cfg.max_static_groups:
                break
            continue
        groups.append(Group(members, T, epi=score))
    return merge_groups(tr, groups, thr, rng, epi=epi, cfg=cfg)


def _half_way_frames(tr: Tracks, idx: np.ndarray) -> np.ndarray:
    """Per track of idx [G]: the first frame where its displacement from frame 0 reaches half its
    largest (over the frames it is tracked in). A rigid part turning about a line or sliding
    along one moves all its points with one timing: disp(t) / max disp is the same curve for
    every point (2 r sin(phi(t) / 2) for a turn, alpha(t) for a slide). -> [G]"""
    disp = np.linalg.norm(tr.xyz[idx] - tr.xyz[idx, :1], axis=2)  # [G, N], NaN where not tracked
    top = np.nanmax(np.nan_to_num(disp, nan=-1.0), axis=1, keepdims=True)
    return np.argmax(np.nan_to_num(disp, nan=-1.0) >= 0.5 * top, axis=1)


def _clear_movers(tr: Tracks, idx: np.ndarray, thr: np.ndarray) -> np.ndarray:
    """The tracks of idx [G] whose largest displacement from frame 0 is over 3x their fit
    threshold and that are tracked in 80 % of the frames (one that died early peaked where it
    died): those whose half-way frame tells their timing."""
    disp = np.nan_to_num(np.linalg.norm(tr.xyz[idx] - tr.xyz[idx, :1], axis=2), nan=0.0)
    alive = np.isfinite(tr.xyz[idx, :, 0]).mean(1) >= 0.8
    return idx[(disp.max(1) > 3.0 * thr[idx]) & alive]


def _timings_apart(tr: Tracks, a: np.ndarray, b: np.ndarray, thr: np.ndarray, cfg: SegConfig) -> bool:
    """Do the tracks a [A] and b [B] move at different times? Their clearly moving tracks
    (_clear_movers) reach half their largest displacement (_half_way_frames)
    cfg.split_min_frames apart or more (medians), the earlier set's upper quartile before the
    later set's lower quartile."""
    ha, hb = (_half_way_frames(tr, _clear_movers(tr, idx, thr)).astype(float) for idx in (a, b))
    if min(len(ha), len(hb)) < cfg.min_group_tracks // 2:
        return False
    if np.median(ha) > np.median(hb):
        ha, hb = hb, ha
    return bool(np.median(hb) - np.median(ha) >= cfg.split_min_frames and np.quantile(ha, 0.75) < np.quantile(hb, 0.25))


def _slides(tr: Tracks, g: Group, cfg: SegConfig) -> bool:
    """Does group g slide rather than turn: its transform turns by less than cfg.slide_max_deg
    at the frame where its tracks are displaced most (median)? One frame, not every one: the
    per-frame fit to a drawer front's thin strip of tracks turns by up to 14 deg about the
    strip here and there (drawer_sensor_s2)."""
    frames = [t for t in g.T if t]
    if not frames:
        return False
    disp = np.linalg.norm(tr.xyz[g.tracks][:, frames] - tr.xyz[g.tracks, :1], axis=2)  # [G, F]
    ok = np.isfinite(disp)
    j = frames[int(np.argmax(np.where(ok.any(0), np.nanmedian(np.where(ok, disp, np.nan), axis=0), -1.0)))]
    return _turn_deg(g.T[j]) < cfg.slide_max_deg


def _break_away(tr: Tracks, a: Group, b: Group, thr: np.ndarray, factor: float = 3.0) -> bool:
    """Does each group's motion miss the other's tracks by factor x the fit threshold or more in
    some frames (95th percentile of _residual_q's residuals)? Two drawers that stand level for
    most of the video explain each other in 80 % of the frames, but not while one moves and
    the other stands; two pieces of one body follow each other's motion in every frame."""
    return _residual_q(tr, a.T, b.tracks, thr, 0.95) >= factor and _residual_q(tr, b.T, a.tracks, thr, 0.95) >= factor


def _densest_window(half: np.ndarray, sel: np.ndarray, w: int, n: int) -> np.ndarray:
    """Of the tracks sel [G] (bool) with half-way frames half [G], those in the window of w frames
    that holds the most of them. -> [G] bool"""
    if not sel.any():
        return sel
    count = np.convolve(np.bincount(half[sel], minlength=n), np.ones(w, int))  # [n + w - 1]: window ending at i
    end = int(np.argmax(count))
    return sel & (half > end - w) & (half <= end)


def _split_by_timing(tr: Tracks, members: np.ndarray, thr: np.ndarray, cfg: SegConfig, seed: int = 0) -> np.ndarray:
    """members [G] of a rigid hypothesis -> those that move with its main timing (parts that
    slide the same way, one after the other, fit one motion on the frames where both stand
    still or both stand open), or all of them. The clearly moving tracks (_clear_movers) reach
    half their largest displacement (_half_way_frames) at some frame; the window of
    cfg.split_min_frames frames that holds most of them is the main timing. The tracks before it, or those after
    it (the larger set first, at least cfg.min_group_tracks), are cut off if they move at
    other times (_timings_apart), both sets slide (_slides) and their motions miss each
    other's tracks in some frames (_break_away); then again, until nothing is cut. Turning
    parts are left alone: a black fridge door's tracks slide over it and reach their half-way
    frames at scattered times (fridge_sensor_s2's door_r and door_sensor_s2's door were cut,
    and an init axis moved by a few tenths of a degree), and a lift chair's seat that turns
    and then rises is one body whose centre's tracks (mostly rising) and rim's (mostly
    turning) differ in timing, each set's motion following the other's tracks. The tracks
    cut off stay for the next groups. Its own random generator (``seed``): where
    nothing is cut, the grouping draws the same hypotheses as without this test."""
    rng = np.random.default_rng(seed)
    w = int(np.ceil(cfg.split_min_frames))
    while True:
        big = _clear_movers(tr, members, thr)
        if len(big) < 2 * cfg.min_group_tracks:
            return members
        half = _half_way_frames(tr, big)
        in_main = _densest_window(half, np.ones(len(big), bool), w, tr.xyz.shape[1])
        main = big[in_main]
        early, late = (half < half[in_main].min()), (half > half[in_main].max())
        # each side's own main timing: a side may hold two more drawers, whose joint motion turns
        sides = sorted((big[_densest_window(half, side, w, tr.xyz.shape[1])] for side in (early, late)), key=len,
                       reverse=True)
        for side in sides:
            if len(side) < cfg.min_group_tracks or not _timings_apart(tr, main, side, thr, cfg):
                continue
            gm = Group(main, _per_frame_transforms(tr, main, thr, rng))
            gs = Group(side, _per_frame_transforms(tr, side, thr, rng))
            if not (_slides(tr, gm, cfg) and _slides(tr, gs, cfg) and _break_away(tr, gm, gs, thr)):
                continue
            # the barely moving members go with the set whose motion they follow
            rest = np.setdiff1d(members, big)
            gone = rest[_median_res(tr, gs.T, rest) < _median_res(tr, gm.T, rest)] if len(rest) else rest
            members = np.setdiff1d(members, np.union1d(side, gone))
            break
        else:
            return members


def _median_res(tr: Tracks, T: dict, idx: np.ndarray) -> np.ndarray:
    """Per track of idx [G]: median distance (m) between its points and the per-frame transforms
    T {t: [4, 4]}'s prediction from its frame-0 point, over the frames where both are known
    (inf where none). -> [G]"""
    res = np.full((len(idx), tr.xyz.shape[1]), np.nan)
    for t, M in T.items():
        res[:, t] = np.linalg.norm(apply(M, tr.xyz[idx, 0]) - tr.xyz[idx, t], axis=1)
    return row_quantile(res, np.isfinite(res), 0.5)


def _residual_q(tr: Tracks, T: dict, tracks: np.ndarray, thr: np.ndarray, q: float = 0.8) -> float:
    """q-quantile (80th percentile) of the residuals (in units of thr) of tracks [G] under the per-frame
    transforms T {t: [4, 4]}, over the frames where T is known and moves the tracks or the
    tracks moved by more than 3 thr; inf when fewer than 10 residuals come from frames where
    T moves them. The tracks' own displacement counts as well: a drawer that opens while the
    hypothesis' drawer is still shut is evidence against it (without it, two stacked drawers
    opened one after the other were merged on the mono bench)."""
    X0 = tr.xyz[tracks, 0]
    res, n_moved = [], 0
    for t, Tt in T.items():
        if t == 0:
            continue
        ok = np.isfinite(tr.xyz[tracks, t, 0])
        if ok.sum() < 3:
            continue
        pred = apply(Tt, X0[ok])
        moved = np.linalg.norm(pred - X0[ok], axis=1) > thr[tracks[ok]]
        went = np.linalg.norm(tr.xyz[tracks[ok], t] - X0[ok], axis=1) > 3.0 * thr[tracks[ok]]  # clear of depth noise
        r = np.linalg.norm(pred - tr.xyz[tracks[ok], t], axis=1) / thr[tracks[ok]]
        res.append(r[moved | went])
        n_moved += int(moved.sum())
    res = np.concatenate(res) if res else np.array([])
    return float(np.quantile(res, q)) if n_moved >= 10 else np.inf


def _explains(tr: Tracks, a: Group, b: Group, thr: np.ndarray, factor: float = 1.5) -> bool:
    """Does group a's motion explain group b's tracks (80th-percentile residual below factor x
    threshold over the frames where a's motion is known, and b's tracks move there)?"""
    return _residual_q(tr, a.T, b.tracks, thr) < factor


def _adjacent(tr: Tracks, a: Group, b: Group, dist: float = 0.03) -> bool:
    """Do the two groups touch at frame 0 (some track points closer than ``dist``)?"""
    from scipy.spatial import cKDTree

    d, _ = cKDTree(tr.xyz[a.tracks, 0]).query(tr.xyz[b.tracks, 0], k=1)
    return bool(np.min(d) < dist)


def merge_groups(tr: Tracks, groups: list[Group], thr: np.ndarray, rng, epi: np.ndarray | None = None,
                 cfg: SegConfig | None = None) -> list[Group]:
    """One part split by RANSAC (noisy tracks on dark, low-texture or thin surfaces) comes
    out as several groups; fold a group into a larger one when either group's motion explains
    the other's tracks (more loosely when the two touch), unless the two move at different
    times, both slide and each motion misses the other's tracks in some frames (_timings_apart,
    _slides, _break_away: stacked drawers that stand level for most of the video); the union's motion
    is refitted to all its tracks. When it was the smaller group's motion that explained the larger's (and is
    known over most of its frames), that motion is kept in ``alt_T``: the larger piece's tracks
    may have slipped, and the refit keeps their bias (initialise.detect_parts picks the motion
    that agrees best with depth). Repeated until no pair merges, since a merged host may now
    explain a group it did not before. With the epipolar distances epi [M, N] (and cfg), two
    groups whose epipolar scores differ by more than cfg.merge_epi_ratio stay apart."""
    groups = sorted(groups, key=lambda g: -len(g.tracks))

    def alike(a, b):
        if epi is None or not (np.isfinite(a.epi) and np.isfinite(b.epi)):
            return True  # NaN scores (no poses, or never moved) do not keep groups apart
        lo, hi = sorted((a.epi, b.epi))
        return not hi > cfg.merge_epi_ratio * max(lo, 1e-3)

    def explains(a, b):  # (touching groups more loosely) unless they are parts that move at different times
        if not (alike(a, b) and (_explains(tr, a, b, thr) or (_adjacent(tr, a, b) and _explains(tr, a, b, thr, 3.0)))):
            return False
        if cfg is None or not cfg.split_by_timing:
            return True
        return not (_slides(tr, a, cfg) and _slides(tr, b, cfg) and _timings_apart(tr, a.tracks, b.tracks, thr, cfg)
                    and _break_away(tr, a, b, thr))

    changed = True
    while changed:
        changed = False
        out: list[Group] = []
        for g in groups:
            host, alt = None, False
            for h in out:
                if explains(h, g):
                    host = h
                    break
                if explains(g, h):  # g's motion must cover most of h's frames to stand for the union
                    host, alt = h, len(g.T) >= 0.8 * len(h.T)
                    break
            if host is None:
                out.append(g)
                continue
            host.tracks = np.concatenate([host.tracks, g.tracks])
            host.T = _per_frame_transforms(tr, host.tracks, thr, rng)
            host.epi = _epi_score(tr, host.tracks, host.T, epi, cfg) if epi is not None else float("nan")
            host.alt_T += [dict(g.T)] if alt else []
            changed = True
        groups = out
    return groups


def _sample_depth(depth: np.ndarray, uv: np.ndarray) -> np.ndarray:
    h, w = depth.shape
    x = np.floor(uv[:, 0]).astype(int)
    y = np.floor(uv[:, 1]).astype(int)
    ok = (x >= 0) & (x < w) & (y >= 0) & (y < h)
    out = np.full(len(uv), np.nan, np.float32)
    out[ok] = depth.reshape(-1)[y[ok] * w + x[ok]]  # a flat index: one take
    out[out == 0] = np.nan
    return out


def texture_image(image: np.ndarray, box: int = 7) -> np.ndarray:
    """Grey level minus its local mean [H, W] float32: surface texture without the smooth shading
    that changes as a part turns towards or away from the light."""
    g = cv2.cvtColor(image, cv2.COLOR_RGB2GRAY).astype(np.float32) if image.ndim == 3 else image.astype(np.float32)
    return g - cv2.blur(g, (box, box))


def hypothesis_labels(t: int, depths: list[np.ndarray], K: np.ndarray, c2w: np.ndarray, motions: list[np.ndarray],
                      region: np.ndarray, cfg: SegConfig, textures: list | None = None) -> np.ndarray:
    """Label map [H, W] of frame t: 0 static, k = part k (motions[k-1] is [N, 4, 4] transforms
    from frame 0). Only pixels in ``region`` [H, W] bool are tested; the rest are static."""
    from video2sim.geometry import backproject, project

    n = len(depths)
    d = depths[t]
    sel = region & (d > 0)
    labels = np.zeros(d.shape, np.int32)
    if not sel.any() or not motions:
        return labels
    X = backproject(d, K, c2w[t])[sel]  # [P, 3]
    tex_t = textures[t][sel] if textures is not None else None  # [P]
    # frame 0 is tested against every frame: its labels seed each part's Gaussians downstream,
    # and a part that moves in a few frames only shows there
    nf = n - 1 if (t == 0 and cfg.frame0_all_frames) else cfg.hyp_frames
    frames = np.unique(np.linspace(0, n - 1, min(nf + 1, n)).round().astype(int))
    frames = frames[frames != t]
    ms = np.sqrt(max(1.0, len(frames) / cfg.hyp_frames))  # margins grow as the square root of the frames (as their noise does)
    hyps = [np.broadcast_to(np.eye(4), (n, 4, 4))] + list(motions)
    score = np.zeros((len(hyps), len(X)))
    static_through = np.zeros(len(X))
    for h, M in enumerate(hyps):
        Minv = np.linalg.inv(M[t])
        for s in frames:
            Y = apply(M[s] @ Minv, X)
            uv, z = project(Y, K, c2w[s])
            ds = _sample_depth(depths[s], uv)
            tol = cfg.depth_abs + cfg.depth_rel * z
            seen = np.isfinite(ds) & (z > 0)
            agree = (seen & (np.abs(ds - z) < tol)).astype(np.float64)
            if tex_t is not None:  # a surface sliding in its own plane agrees in depth: its texture must follow
                dt = np.nan_to_num(_sample_depth(textures[s], uv) - tex_t, nan=0.0)
                agree *= 0.5 + 0.5 * np.exp(-((dt / cfg.texture_tol) ** 2))
            through = seen & (ds > z + tol)  # free space where the point should be
            score[h] += agree - 2.0 * through
            if h == 0:
                static_through += through
    order = np.sort(score, axis=0)
    best = np.argmax(score, axis=0)
    margin = order[-1] - order[-2]
    lab = np.zeros(len(X), np.int32)
    # a part needs a clear margin and positive evidence against the static hypothesis
    # (or, for parts moving towards the camera that hide their old place, a wider margin)
    conf = (margin >= 2.0 * ms) & ((best == 0) | (static_through >= 1) | (margin >= 3.0 * ms))
    lab[conf] = best[conf]
    labels[sel] = lab
    # ambiguous pixels (two hypotheses explain the pixel equally, e.g. next to a hinge): the
    # label of their confident neighbours, if that label explains them no worse than static
    confident = np.zeros(d.shape, bool)
    confident[sel] = conf
    amb = sel & ~confident
    if amb.any():
        counts = np.stack([cv2.boxFilter(((labels == k) & confident).astype(np.float32), -1, (7, 7), normalize=False)
                           for k in range(len(hyps))])
        cand = np.argmax(counts, axis=0)
        idx = np.flatnonzero(sel.ravel())
        amb_pts = ~conf
        c = cand.ravel()[idx[amb_pts]]
        ok = (counts.sum(0).ravel()[idx[amb_pts]] > 0) & (score[c, np.flatnonzero(amb_pts)] >= score[0, np.flatnonzero(amb_pts)])
        flat = labels.ravel()
        flat[idx[amb_pts][ok]] = c[ok]
        labels = flat.reshape(labels.shape)
    return labels


def clean_labels(labels: np.ndarray, n_parts: int, min_pixels: int) -> np.ndarray:
    """Keep, per part, connected components of a reasonable size; remove speckle."""
    out = np.zeros_like(labels)
    for k in range(1, n_parts + 1):
        m = (labels == k).astype(np.uint8)
        m = cv2.morphologyEx(m, cv2.MORPH_OPEN, np.ones((3, 3), np.uint8))
        n, cc, stats, _ = cv2.connectedComponentsWithStats(m, connectivity=8)
        if n <= 1:
            continue
        biggest = stats[1:, cv2.CC_STAT_AREA].max()
        for c in range(1, n):
            a = stats[c, cv2.CC_STAT_AREA]
            if a >= max(min_pixels // 4, 0.15 * biggest):
                out[cc == c] = k
    return out



def _footprint(pts: np.ndarray, K: np.ndarray, c2w: np.ndarray, shape) -> np.ndarray:
    """[H, W] uint8: pixels where world points pts [P, 3] project (in front of the camera)."""
    from video2sim.geometry import project

    h, w = shape
    out = np.zeros((h, w), np.uint8)
    uv, z = project(pts[np.isfinite(pts).all(1)], K, c2w)
    ok = (z > 0) & (uv[:, 0] >= 0) & (uv[:, 0] < w) & (uv[:, 1] >= 0) & (uv[:, 1] < h)
    px = np.floor(uv[ok]).astype(int)
    out[px[:, 1], px[:, 0]] = 1
    return out


def frame_labels(t: int, X0s: list, motions: list, depths, K, c2w, cfg: SegConfig, textures=None) -> np.ndarray:
    """Labels [H, W] of frame t, tested near where each part's frame-0 points X0s[k-1] [G, 3]
    land under its motion motions[k-1] [N, 4, 4]."""
    shape = depths[0].shape
    splat = np.zeros(shape, np.uint8)
    for X0, M in zip(X0s, motions):
        splat |= _footprint(apply(M[t], X0), K, c2w[t], shape)
    region = cv2.dilate(splat, np.ones((2 * cfg.region_dilate_px + 1,) * 2, np.uint8)) > 0
    return clean_labels(hypothesis_labels(t, depths, K, c2w, motions, region, cfg, textures), len(motions),
                        cfg.min_part_pixels)


def grow_labels(lab0: np.ndarray, X0s: list, motions: list, depths, K, c2w, cfg: SegConfig, textures=None) -> np.ndarray:
    """Frame-0 labels [H, W] tested again, cfg.grow_rounds times, in a region grown from the
    labels themselves: frame_labels tests pixels within region_dilate_px of a part's tracks only,
    and a plain part (a black fridge door) has tracks on a fraction of it. Each part keeps the
    pieces of its new label that touch its previous one: a stray track's neighbourhood that
    grew into a region of its own (the floor below a drawer) is dropped. X0s[k-1] [G, 3]: part
    k's track points at frame 0; motions[k-1] [N, 4, 4]."""
    from video2sim.geometry import backproject

    P0 = backproject(depths[0], K, c2w[0])
    for _ in range(cfg.grow_rounds):
        grown = [np.concatenate([X0, P0[(lab0 == k) & (depths[0] > 0)]]) for k, X0 in enumerate(X0s, start=1)]
        new = frame_labels(0, grown, motions, depths, K, c2w, cfg, textures)
        out = np.zeros_like(new)
        for k in range(1, len(X0s) + 1):
            _, comp = cv2.connectedComponents((new == k).astype(np.uint8), connectivity=8)
            keep = np.unique(comp[(lab0 == k) & (new == k)])
            out[np.isin(comp, keep[keep > 0])] = k
        if np.array_equal(out, lab0):
            break
        lab0 = out
    return lab0


def frame0_support(X0: np.ndarray, label: np.ndarray, depth0: np.ndarray, K: np.ndarray, c2w0: np.ndarray,
                   cfg: SegConfig) -> float:
    """Share of a part's tracks carried to frame 0 by its motion (X0 [G, 3], NaN allowed) that
    lie within cfg.frame0_support_radius of its frame-0 label (label [H, W] bool; its pixels'
    points from frame 0's depth [H, W], intrinsics K, camera-to-world c2w0 [4, 4]), among the
    tracks that lie on frame 0's observed surface (within the depth tolerance). Tracks hidden
    behind that surface (a drawer's inside) or before it (a lid edge-on at frame 0, whose
    pixels show what lies behind it or have no depth) say nothing. No verdict (1.0) where
    fewer than cfg.min_group_tracks, or under cfg.frame0_min_on_share of the tracks, lie on the
    surface, or where the label's pixels have no depth (laptop_sensor_s0's lid, edge-on at
    frame 0: 21 of its 535 tracks on the surface, no sensor depth on its 632 label pixels);
    0.0 where the part has no frame-0 label at all."""
    from scipy.spatial import cKDTree

    from video2sim.geometry import backproject, project

    X0 = X0[np.isfinite(X0).all(1)]
    if len(X0) < cfg.min_group_tracks:
        return 1.0
    uv, z = project(X0, K, c2w0)
    d = _sample_depth(depth0, uv)
    on = np.isfinite(d) & (z > 0) & (np.abs(d - z) < _thresh(z, cfg.depth_abs, cfg.depth_rel))  # on the surface
    if on.sum() < max(cfg.min_group_tracks, cfg.frame0_min_on_share * len(X0)):
        return 1.0
    if not label.any():
        return 0.0
    pts = backproject(depth0, K, c2w0)[label & (depth0 > 0)]  # [P, 3]
    if len(pts) == 0:
        return 1.0
    dist, _ = cKDTree(pts).query(X0[on], distance_upper_bound=cfg.frame0_support_radius)
    return float(np.mean(dist < cfg.frame0_support_radius))


def prune_parts(found: list, depths, K, c2w, cfg: SegConfig, textures=None) -> tuple[list, dict]:
    """Frame-0 labels of the found parts (initialise.Found), dropping parts whose own tracks
    mostly lose to other hypotheses in their seed frame (one at a time, the least supported
    first: two halves of one part each fall below the bar while they compete, but the
    survivor passes once the other is gone). Returns (kept parts, {seed frame: labels [H, W]})."""
    found = list(found)
    while True:
        Ms = [f.motion.transforms() for f in found]
        X0s = [f.X0 for f in found]
        labs = {r: frame_labels(r, X0s, Ms, depths, K, c2w, cfg, textures) for r in sorted({0} | {f.ref for f in found})}
        support = []
        for k, f in enumerate(found, start=1):
            uv = np.floor(f.uv_ref).astype(int)
            support.append(float(np.mean(labs[f.ref][uv[:, 1], uv[:, 0]] == k)))
        bad = [k for k in range(1, len(found) + 1)
               if (labs[found[k - 1].ref] == k).sum() < cfg.min_part_pixels or support[k - 1] < cfg.min_track_support]
        if not bad:
            return found, labs
        worst = min(bad, key=lambda k: (support[k - 1], (labs[found[k - 1].ref] == k).sum()))
        found = [f for k, f in enumerate(found, start=1) if k != worst]


def label_frames(lab0: np.ndarray, X0s: list, motions: list, depths, K, c2w, cfg: SegConfig,
                 progress=lambda x: x, images=None) -> list:
    """Label maps [H, W] of every frame: frame 0's labelled points and each part's track points
    X0s[k-1] [G, 3] (at frame 0), carried by its motion (motions[k-1] [N, 4, 4]), give the region
    tested in frame t; then pixels without depth are filled (fill_invalid) and, with images,
    every border is snapped to the image's edges (boundaries.snap_labels)."""
    from video2sim.geometry import backproject

    P0 = backproject(depths[0], K, c2w[0])
    X0s = [np.concatenate([X0, P0[lab0 == k]]) for k, X0 in enumerate(X0s, start=1)]
    textures = None if images is None else [texture_image(im) for im in images]
    labels = [lab0] + [frame_labels(t, X0s, motions, depths, K, c2w, cfg, textures) for t in progress(range(1, len(depths)))]
    labels = fill_invalid(labels, motions, depths, K, c2w, images)
    if images is None or not cfg.snap_edges:
        return labels
    from video2sim.boundaries import snap_labels

    return snap_labels(labels, images)


def fill_invalid(labels: list, motions: list, depths, K, c2w, images=None, n_src: int = 3) -> list:
    """Pixels without depth (thin or grazing surfaces, sensor holes) cannot be tested against the
    hypotheses: give them the part whose surface lands there, the labelled points of a few
    frames (spread over the video) carried by each part's motion, nearest first."""
    from video2sim.geometry import backproject, project

    n = len(depths)
    h, w = depths[0].shape
    src = np.unique(np.linspace(0, n - 1, n_src).round().astype(int))
    pts = []  # per part: its labelled points carried to frame 0, [P, 3]
    for k, M in enumerate(motions, start=1):
        P = [apply(np.linalg.inv(M[s]), backproject(depths[s], K, c2w[s])[(labels[s] == k) & (depths[s] > 0)]) for s in src]
        pts.append(np.concatenate(P))
    out = []
    for t in range(n):
        zbuf = np.full(h * w, np.inf)
        lab = np.zeros(h * w, np.int32)
        for k, (M, P) in enumerate(zip(motions, pts), start=1):
            uv, z = project(apply(M[t], P), K, c2w[t])
            ok = (z > 0) & (uv[:, 0] >= 0) & (uv[:, 0] < w) & (uv[:, 1] >= 0) & (uv[:, 1] < h)
            pix = np.floor(uv[ok, 1]).astype(int) * w + np.floor(uv[ok, 0]).astype(int)
            zk = np.full(h * w, np.inf)
            np.minimum.at(zk, pix, z[ok])
            win = zk < zbuf
            zbuf[win], lab[win] = zk[win], k
        lab = lab.reshape(h, w)
        hole = depths[t] <= 0
        filled = labels[t].copy()
        filled[hole] = lab[hole]
        out.append(filled if images is None else _fill_by_colour(filled, hole & (filled == 0), images[t]))
    return out


def _fill_by_colour(labels: np.ndarray, hole: np.ndarray, image: np.ndarray, reach_px: int = 12,
                    k: int = 8, sigma_px: float = 4.0, sigma_rgb: float = 12.0, max_dist: float = 3.0) -> np.ndarray:
    """Hole pixels [H, W] bool (no depth) near labelled parts take the majority label of their k
    nearest valid pixels in (position / sigma_px, colour / sigma_rgb) space — a sensor dropout on a
    part's surface looks like the surface around it; a hole whose neighbours in that space are far
    (or mostly static) stays static."""
    from scipy.spatial import cKDTree

    if not (labels > 0).any():
        return labels
    near = cv2.dilate((labels > 0).astype(np.uint8), np.ones((2 * reach_px + 1,) * 2, np.uint8)) > 0
    q = hole & near
    ref = ~hole & cv2.dilate(near.astype(np.uint8), np.ones((2 * reach_px + 1,) * 2, np.uint8)) > 0
    if not q.any() or ref.sum() < k:
        return labels
    img = image.astype(np.float64)

    def feats(m):  # [P, 5]
        y, x = np.nonzero(m)
        return np.column_stack([x / sigma_px, y / sigma_px, img[y, x] / sigma_rgb])

    dist, idx = cKDTree(feats(ref)).query(feats(q), k=k)
    lab_ref = labels[ref][idx]  # [Q, k]
    votes = np.stack([(lab_ref == j).sum(1) for j in range(int(labels.max()) + 1)], 1)
    best = np.argmax(votes, 1)
    ok = (best > 0) & (votes[np.arange(len(best)), best] > k // 2) & (dist.mean(1) < max_dist)
    out = labels.copy()
    yq, xq = np.nonzero(q)
    out[yq[ok], xq[ok]] = best[ok]
    return out
