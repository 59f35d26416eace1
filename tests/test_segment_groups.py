"""Rigid grouping of tracks (segment.group_rigid / merge_groups) on synthetic trajectories
with known membership."""

import numpy as np

from video2sim.segment import SegConfig, group_rigid
from video2sim.tracks import Tracks


def _slab(rng, centre, n, size=(0.3, 0.12)):
    """n points [n, 3] on a drawer front (x-z plane at depth y), around centre [3]."""
    u = rng.uniform(-0.5, 0.5, (n, 2)) * size
    return np.asarray(centre) + np.column_stack([u[:, 0], np.zeros(n), u[:, 1]])


def _tracks(parts, noise, rng):
    """parts: list of (points [n, 3], slide [N] metres along -y) -> Tracks and labels [M]."""
    xyz, lab = [], []
    for k, (P, s) in enumerate(parts):
        X = P[:, None, :] + np.array([0.0, -1.0, 0.0]) * s[None, :, None]  # [n, N, 3]
        xyz.append(X + rng.normal(0, noise, X.shape))
        lab.append(np.full(len(P), k))
    xyz = np.concatenate(xyz)
    return Tracks(np.zeros(xyz.shape[:2] + (2,)), xyz, np.zeros(len(xyz), int)), np.concatenate(lab)


def test_drawers_that_end_level_are_told_apart_by_their_timing():
    """Two drawers of one cabinet, side by side, slide the same way and end 24 cm out, one in
    frames 10-25 and the other in frames 40-55: at the last frame (where RANSAC fits its
    hypothesis) one motion explains both. They must come out as two groups, each of one
    drawer's tracks, and the static tracks in neither."""
    rng = np.random.default_rng(3)
    n_frames = 60
    t = np.arange(n_frames)

    def ramp(a, b):
        return 0.24 * np.clip((t - a) / (b - a), 0.0, 1.0)

    parts = [(_slab(rng, [0.0, 2.0, 0.5], 300), ramp(10, 25)),
             (_slab(rng, [0.0, 2.0, 0.35], 300), ramp(40, 55)),  # the drawer below, touching it
             (_slab(rng, [0.6, 2.2, 0.4], 200), np.zeros(n_frames))]  # static
    tr, lab = _tracks(parts, 0.002, rng)
    z0 = np.full(len(lab), 2.0)
    cand = lab < 2
    groups = group_rigid(tr, cand, z0, SegConfig())
    big = [g for g in groups if len(g.tracks) >= 100]
    assert len(big) == 2, [np.bincount(lab[g.tracks], minlength=3).tolist() for g in groups]
    for g in big:
        counts = np.bincount(lab[g.tracks], minlength=3)
        assert counts.max() >= 0.97 * len(g.tracks)  # pure
        assert counts.max() >= 0.9 * 300  # and whole
    assert {int(np.bincount(lab[g.tracks]).argmax()) for g in big} == {0, 1}


def test_a_drawer_opened_while_its_neighbour_is_shut_is_not_merged_into_it():
    """Two stacked drawers, touching, with track noise like the mono bench's (8 mm per axis): the
    lower slides 26 cm out in frames 16-24, the upper 29 cm in frames 28-40. Late in the
    video, where both are out, either motion explains the other's tracks; only frames 16-28
    (the lower out, the upper shut) tell them apart, and there the upper's motion does not
    move the lower's tracks at all. They must come out as two groups (before the tracks' own
    displacement counted in segment._residual_q they came out as one group of 239 + 238 tracks, as
    the mono bench's drawers 1 and 3 did)."""
    rng = np.random.default_rng(5)
    n_frames = 60
    t = np.arange(n_frames)

    def ramp(a, b, s):
        return s * np.clip((t - a) / (b - a), 0.0, 1.0)

    parts = [(_slab(rng, [0.0, 1.6, 0.2], 250, (0.35, 0.2)), ramp(16, 24, 0.26)),
             (_slab(rng, [0.0, 1.6, 0.4], 250, (0.35, 0.2)), ramp(28, 40, 0.29)),
             (_slab(rng, [0.7, 1.8, 0.3], 200), np.zeros(n_frames))]
    tr, lab = _tracks(parts, 0.008, rng)
    z0 = np.full(len(lab), 1.6)
    groups = group_rigid(tr, lab < 2, z0, SegConfig())
    mixed = [np.bincount(lab[g.tracks], minlength=3).tolist() for g in groups]
    for g in groups:
        counts = np.bincount(lab[g.tracks], minlength=3)
        assert counts.max() >= 0.9 * len(g.tracks), mixed  # no group holds both drawers
    assert {int(np.bincount(lab[g.tracks]).argmax()) for g in groups if len(g.tracks) >= 100} == {0, 1}, mixed


def test_row_quantile_equals_numpy_quantile_per_row():
    """segment.row_quantile (one sort for all rows) gives np.quantile of each row's valid
    entries to the bit, at the quantiles group_rigid uses and the ends, and inf for a row
    with no valid entry."""
    from video2sim.segment import row_quantile

    rng = np.random.default_rng(0)
    x = rng.normal(size=(2000, 61))
    ok = rng.random(x.shape) < 0.5
    ok[3] = False
    ok[4] = False
    ok[4, 5] = True  # one valid entry
    x[~ok] = np.nan
    for q in (0.0, 0.3, 0.75, 0.9, 1.0):
        ref = np.array([np.quantile(r[o], q) if o.any() else np.inf for r, o in zip(x, ok)])
        np.testing.assert_array_equal(row_quantile(x, ok, q), ref)


def test_a_static_patch_moved_by_its_depth_error_is_set_aside_by_its_epipolar_lines():
    """A sideways-moving camera over a static floor patch whose depth is off along the view
    by up to 9 % (monocular-like: its 3D tracks shift by up to 22 cm, rigidly) and a drawer
    sliding 25 cm in frames 30-50; the pixel tracks are exact plus 0.1 px noise. Without the
    poses the patch comes out as a moving group (the premise); with them
    (segment.epipolar_distance, _static_like) it is set aside and the drawer kept. The
    static tracks keep to their epipolar lines (median < 0.3 px), the drawer's leave them
    (median over its moving frames > 3 px)."""
    from video2sim.geometry import look_at, project
    from video2sim.segment import epipolar_distance

    rng = np.random.default_rng(7)
    n = 60
    t = np.arange(n)
    K = np.array([[200.0, 0, 128], [0, 200.0, 96], [0, 0, 1]])
    c2w = np.stack([look_at(np.array([-0.6 + 1.2 * i / (n - 1), -1.0, 1.2]), np.array([0.0, 1.5, 0.4])) for i in t])
    floor = np.column_stack([rng.uniform(0.3, 0.6, 300), rng.uniform(1.0, 1.3, 300), np.zeros(300)])
    drawer = _slab(rng, [-0.3, 1.5, 0.4], 300)
    slide = 0.25 * np.clip((t - 30) / 20, 0, 1)
    err = 0.09 * np.sin(np.pi * t / (n - 1))  # the floor's depth error, a fraction of its distance
    ray = floor.mean(0) - c2w[:, :3, 3]  # [N, 3] camera -> patch centre
    xyz_floor = floor[:, None] + (err * np.linalg.norm(ray, axis=1))[None, :, None] * (ray / np.linalg.norm(ray, axis=1, keepdims=True))[None]
    xyz_drawer = drawer[:, None] + np.array([0.0, -1.0, 0.0]) * slide[None, :, None]
    xyz = np.concatenate([xyz_floor, xyz_drawer])  # [600, N, 3]
    true = np.concatenate([np.repeat(floor[:, None], n, 1), xyz_drawer])
    uv = np.stack([project(true[:, i], K, c2w[i])[0] for i in t], 1) + rng.normal(0, 0.1, (600, n, 2))
    tr = Tracks(uv, xyz + rng.normal(0, 0.002, xyz.shape), np.zeros(600, int))
    lab = np.repeat([0, 1], 300)
    z0 = project(true[:, 0], K, c2w[0])[1]
    assert np.abs(xyz_floor - floor[:, None]).max() > 0.15  # the patch "moves"

    epi = epipolar_distance(tr, K, c2w)
    assert np.median(epi[lab == 0]) < 0.3
    assert np.median(epi[lab == 1][:, 35:]) > 3.0

    cand = np.ones(600, bool)
    plain = group_rigid(tr, cand, z0, SegConfig())
    assert any(np.bincount(lab[g.tracks], minlength=2)[0] >= 100 for g in plain)  # the patch as a moving group
    groups = group_rigid(tr, cand, z0, SegConfig(), K=K, c2w=c2w)
    counts = [np.bincount(lab[g.tracks], minlength=2).tolist() for g in groups]
    assert all(c[0] < 30 for c in counts), counts  # no group of the static patch
    assert any(c[1] >= 270 for c in counts), counts  # the drawer, whole


def test_a_static_patch_that_moves_like_a_drawer_in_3d_is_not_merged_into_it():
    """A floor patch touching a drawer whose monocular-like depth error makes its 3D tracks
    follow the drawer's 25 cm slide exactly, while its pixels stay where the static scene puts
    them (plus 1 px noise, like noisy poses: its epipolar score is above the static bar, so
    only the merge can tell). Each group's motion explains the other's tracks: without the
    epipolar distances merge_groups folds them into one (the premise); with them the two
    scores differ by far more than SegConfig.merge_epi_ratio and the groups stay apart."""
    from video2sim.geometry import look_at, project
    from video2sim.segment import Group, _epi_score, _per_frame_transforms, _thresh, epipolar_distance, merge_groups

    rng = np.random.default_rng(11)
    n = 60
    t = np.arange(n)
    K = np.array([[200.0, 0, 128], [0, 200.0, 96], [0, 0, 1]])
    c2w = np.stack([look_at(np.array([-0.6 + 1.2 * i / (n - 1), -1.0, 1.2]), np.array([0.0, 1.5, 0.4])) for i in t])
    drawer = _slab(rng, [0.0, 1.5, 0.4], 300)
    floor = np.column_stack([rng.uniform(-0.15, 0.15, 200), rng.uniform(1.52, 1.7, 200), np.full(200, 0.34)])
    slide = (0.25 * np.clip((t - 30) / 20, 0, 1))[None, :, None] * np.array([0.0, -1.0, 0.0])  # [1, N, 3]
    xyz = np.concatenate([drawer[:, None] + slide, floor[:, None] + slide])  # [500, N, 3] both "slide" in 3D
    true = np.concatenate([drawer[:, None] + slide, np.repeat(floor[:, None], n, 1)])  # the floor does not
    uv = np.stack([project(true[:, i], K, c2w[i])[0] for i in t], 1)
    uv[300:] += rng.normal(0, 1.0, (200, n, 2))
    tr = Tracks(uv, xyz + rng.normal(0, 0.002, xyz.shape), np.zeros(500, int))
    cfg = SegConfig()
    thr = _thresh(np.full(500, 1.6), cfg.fit_abs, cfg.fit_rel)
    epi = epipolar_distance(tr, K, c2w)

    def groups():
        out = []
        for idx in (np.arange(300), np.arange(300, 500)):
            T = _per_frame_transforms(tr, idx, thr, np.random.default_rng(0))
            out.append(Group(idx, T, epi=_epi_score(tr, idx, T, epi, cfg)))
        return out

    g = groups()
    assert cfg.static_epi_px < g[1].epi < 2.0 and g[0].epi > 5.0, (g[0].epi, g[1].epi)
    assert len(merge_groups(tr, groups(), thr, np.random.default_rng(0))) == 1  # the premise
    kept = merge_groups(tr, groups(), thr, np.random.default_rng(0), epi=epi, cfg=cfg)
    assert sorted(len(k.tracks) for k in kept) == [200, 300]


def test_a_part_moving_along_the_epipolar_lines_is_kept_by_its_shift():
    """A camera moving sideways (x) and a panel sliding 40 cm along x in frames 20-40 at 2 m:
    its pixels move along the epipolar lines (rows), where a static point at another depth
    would move too, so its epipolar score is below the static bar (the premise). It moves by
    far more of its depth (20 %) than a depth error moves a static patch, so it is kept
    (SegConfig.static_max_shift), whole."""
    from video2sim.geometry import look_at, project
    from video2sim.segment import _epi_score, _per_frame_transforms, _thresh, epipolar_distance

    rng = np.random.default_rng(13)
    n = 60
    t = np.arange(n)
    K = np.array([[200.0, 0, 128], [0, 200.0, 96], [0, 0, 1]])
    c2w = np.stack([look_at(np.array([-0.6 + 1.2 * i / (n - 1), -1.0, 0.4]), np.array([-0.6 + 1.2 * i / (n - 1), 2.0, 0.4]))
                    for i in t])
    panel = _slab(rng, [0.0, 1.0, 0.4], 300, (0.3, 0.3))
    slide = (0.4 * np.clip((t - 20) / 20, 0, 1))[None, :, None] * np.array([1.0, 0.0, 0.0])
    xyz = panel[:, None] + slide  # [300, N, 3]
    uv = np.stack([project(xyz[:, i], K, c2w[i])[0] for i in t], 1) + rng.normal(0, 0.1, (300, n, 2))
    tr = Tracks(uv, xyz + rng.normal(0, 0.002, xyz.shape), np.zeros(300, int))
    z0 = project(xyz[:, 0], K, c2w[0])[1]
    cfg = SegConfig()
    epi = epipolar_distance(tr, K, c2w)
    idx = np.arange(300)
    T = _per_frame_transforms(tr, idx, _thresh(z0, cfg.fit_abs, cfg.fit_rel), np.random.default_rng(0))
    assert _epi_score(tr, idx, T, epi, cfg) < cfg.static_epi_px  # the premise: its pixels alone look static
    groups = group_rigid(tr, np.ones(300, bool), z0, cfg, K=K, c2w=c2w)
    assert any(len(g.tracks) >= 270 for g in groups), [len(g.tracks) for g in groups]


def _ease(t, a, b, s):
    """A drawer pulled out by s metres in frames a-b, smoothly (zero speed at both ends). -> [N]"""
    u = np.clip((t - a) / (b - a), 0.0, 1.0)
    return s * (3 * u ** 2 - 2 * u ** 3)


def test_stacked_drawers_opening_one_after_another_are_cut_apart_by_their_timing():
    """drawer_sensor_s2 (held-out seed): three drawers stacked one above the other, 1.5 m away,
    slide the same way by 18, 16 and 21 cm in frames 36-48, 45-57 and 21-33, each starting while
    the one before is still moving. There RANSAC's group held the first two (224 + 182 tracks):
    at the last frame one slide explains both, and while they move a turn about a line under
    them fits the upper one's lead within the fit threshold (3 cm). Given all three drawers'
    tracks as one group's members, segment._split_by_timing must keep one drawer's tracks: at
    least 95 % of what it keeps from one drawer, and at least 90 % of that drawer."""
    from video2sim.segment import _split_by_timing, _thresh

    rng = np.random.default_rng(11)
    n_frames = 60
    t = np.arange(n_frames)
    parts = [(_slab(rng, [0.0, 1.5, 0.55], 220, (0.4, 0.15)), _ease(t, 36, 48, 0.18)),
             (_slab(rng, [0.0, 1.5, 0.39], 200, (0.4, 0.15)), _ease(t, 45, 57, 0.16)),
             (_slab(rng, [0.0, 1.5, 0.23], 260, (0.4, 0.15)), _ease(t, 21, 33, 0.21))]
    tr, lab = _tracks(parts, 0.003, rng)
    thr = _thresh(np.full(len(lab), 1.5), SegConfig().fit_abs, SegConfig().fit_rel)
    members = _split_by_timing(tr, np.arange(len(lab)), thr, SegConfig())
    counts = np.bincount(lab[members], minlength=3)
    assert counts.max() >= 0.95 * len(members), counts.tolist()
    assert counts.max() >= 0.9 * [220, 200, 260][int(counts.argmax())], counts.tolist()


def test_a_seat_that_turns_then_rises_is_not_cut_by_its_timing():
    """A swivel seat (0.45 m across, 1.5 m away) turns 50 deg about a vertical axis in frames
    5-30, then rises 10 cm in frames 30-50: its rim's tracks reach half their largest
    displacement during the turn, some of those near the axis during the rise, 10+ frames
    later. It is one body: it turns (segment._slides is false) and either set's motion
    follows the other's tracks in every frame (segment._break_away is false; each test alone
    keeps it whole), and segment._split_by_timing must keep all its tracks (with both forced
    true it keeps 291 of 400)."""
    from video2sim.geometry import screw_transforms
    from video2sim.segment import _split_by_timing, _thresh

    rng = np.random.default_rng(4)
    n_frames = 60
    t = np.arange(n_frames)
    r = np.sqrt(rng.uniform(0, 1, 400)) * 0.225
    a = rng.uniform(0, 2 * np.pi, 400)
    P = np.column_stack([r * np.cos(a), 1.5 + r * np.sin(a), np.full(400, 0.5)])  # [400, 3]
    phi = np.radians(50) * np.clip((t - 5) / 25, 0, 1)
    alpha = 0.10 * np.clip((t - 30) / 20, 0, 1)
    M = screw_transforms([0.0, 0.0, 1.0], [0.0, 1.5, 0.5], phi, alpha)  # [N, 4, 4]
    xyz = np.einsum("tij,pj->pti", M[:, :3, :3], P) + M[None, :, :3, 3] + rng.normal(0, 0.003, (400, n_frames, 3))
    tr = Tracks(np.zeros(xyz.shape[:2] + (2,)), xyz, np.zeros(400, int))
    thr = _thresh(np.full(400, 1.5), SegConfig().fit_abs, SegConfig().fit_rel)
    kept = _split_by_timing(tr, np.arange(400), thr, SegConfig())
    assert len(kept) == 400


def test_touching_drawers_that_move_at_different_times_are_not_merged():
    """drawer_sensor_s2: two stacked, touching drawers slide 22.5 and 23.3 cm in frames 6-18 and
    12-24. Each drawer's motion explains the other's tracks within 3x the fit threshold (80th
    percentile: after frame 24 they stand level), merge_groups' bar for touching groups, and
    the two came out as one part. Given as two groups with their own motions, they must stay
    two (without segment._timings_apart in merge_groups they are merged)."""
    from video2sim.segment import Group, _per_frame_transforms, _thresh, merge_groups

    rng = np.random.default_rng(2)
    n_frames = 60
    t = np.arange(n_frames)
    parts = [(_slab(rng, [0.0, 1.5, 0.4], 250, (0.4, 0.15)), _ease(t, 6, 18, 0.225)),
             (_slab(rng, [0.0, 1.5, 0.25], 250, (0.4, 0.15)), _ease(t, 12, 24, 0.233))]
    tr, lab = _tracks(parts, 0.003, rng)
    cfg = SegConfig()
    thr = _thresh(np.full(len(lab), 1.5), cfg.fit_abs, cfg.fit_rel)
    groups = [Group(np.flatnonzero(lab == k), _per_frame_transforms(tr, np.flatnonzero(lab == k), thr, rng))
              for k in (0, 1)]
    out = merge_groups(tr, groups, thr, rng, cfg=cfg)
    assert sorted(len(g.tracks) for g in out) == [250, 250]


def test_the_timing_cut_is_off_under_monocular_like_depth():
    """analyze.detection_config: at the bench's sensor spreads (0.4-0.9 %) the grouping cuts by
    timing; from depth_align.MONO_LIKE_SPREAD (1 %) on it does not (on drawer_mono_s1 and
    drawer_mono_s2 the cut lost a drawer each). The rest of the config is left as it was."""
    from video2sim.analyze import InitConfig, detection_config
    from video2sim.depth_align import MONO_LIKE_SPREAD

    cfg = InitConfig()
    assert detection_config(cfg, 0.004).seg.split_by_timing and detection_config(cfg, 0.0094).seg.split_by_timing
    mono = detection_config(cfg, MONO_LIKE_SPREAD)
    assert not mono.seg.split_by_timing and not detection_config(cfg, 0.039).seg.split_by_timing
    assert mono.seg.fit_abs == cfg.seg.fit_abs and mono.axis == cfg.axis
