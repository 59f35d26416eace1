"""Registration and screw decomposition (axis initialisation) against known motions."""

import numpy as np
import pytest

from video2sim.geometry import screw_transform
from video2sim.metrics import axis_angle_deg, line_distance
from video2sim.screw import apply, fit_axis_to_transforms, kabsch, motion_type, ransac_rigid, screw_from_transform

RNG = np.random.default_rng(0)
D = np.array([0.2, -0.3, 0.93])
D /= np.linalg.norm(D)
Q = np.array([0.4, 1.1, -0.2])


def test_kabsch_recovers_a_rigid_transform():
    P = RNG.normal(size=(50, 3))
    T = screw_transform(D, Q, 0.7, 0.12)
    est = kabsch(P, apply(T, P))
    assert np.allclose(est, T, atol=1e-10)


def test_ransac_rejects_outliers():
    P = RNG.normal(size=(200, 3))
    T = screw_transform(D, Q, 0.4, 0.0)
    Qp = apply(T, P) + RNG.normal(scale=0.002, size=P.shape)
    bad = RNG.choice(200, 60, replace=False)
    Qp[bad] += RNG.normal(scale=0.5, size=(60, 3))
    est, inl = ransac_rigid(P, Qp, 0.01, rng=np.random.default_rng(1))
    assert inl.sum() >= 135 and not inl[bad].any()
    assert np.degrees(np.arccos((np.trace(est[:3, :3].T @ T[:3, :3]) - 1) / 2)) < 0.2


@pytest.mark.parametrize("angle,slide", [(0.9, 0.0), (0.5, 0.08), (-1.2, 0.03)])
def test_chasles_recovers_the_screw(angle, slide):
    c = np.array([0.5, 1.0, 0.0])
    sc = screw_from_transform(screw_transform(D, Q, angle, slide), c)
    assert axis_angle_deg(sc.direction, D) < 1e-6
    assert line_distance(sc.point, sc.direction, Q, D) < 1e-9
    sign = np.sign(sc.direction @ D)
    assert sign * sc.angle == pytest.approx(angle) and sign * sc.slide == pytest.approx(slide)
    assert abs((sc.point - c) @ sc.direction) < 1e-9  # the point closest to the centroid


def test_axis_fit_over_frames_is_exact_on_exact_transforms_and_robust_to_noise():
    c = Q + np.array([0.3, 0.0, 0.1])
    phis = np.linspace(0, 1.2, 12)
    Ts = {t: screw_transform(D, Q, p, 0.05 * p) for t, p in enumerate(phis)}
    d, q, phi, alpha = fit_axis_to_transforms(Ts, c, "RT")
    assert axis_angle_deg(d, D) < 1e-6 and line_distance(q, d, Q, D) < 1e-9
    assert np.allclose([phi[t] for t in range(1, 12)], phis[1:] * np.sign(d @ D))
    assert np.allclose([alpha[t] for t in range(1, 12)], 0.05 * phis[1:] * np.sign(d @ D))
    noisy = {t: T @ screw_transform(RNG.normal(size=3), Q, RNG.normal(scale=0.005), 0.0) for t, T in Ts.items()}
    d, q, _, _ = fit_axis_to_transforms(noisy, c, "RT")
    assert axis_angle_deg(d, D) < 1.0 and line_distance(q, d, Q, D) < 0.01


def test_translation_axis_and_type_rule():
    c = np.array([0.0, 0.5, 0.4])
    Ts = {t: screw_transform(D, Q, 0.0, 0.02 * t) for t in range(1, 10)}
    d, q, phi, alpha = fit_axis_to_transforms(Ts, c, "T")
    assert axis_angle_deg(d, D) < 1e-6 and np.allclose(q, c)
    assert alpha[9] == pytest.approx(0.18)
    r = 0.3
    assert motion_type(0.0, 0.18, r) == "T"
    assert motion_type(1.0, 0.0, r) == "R"
    assert motion_type(1.0, 0.1, r) == "RT"
    assert motion_type(0.1, 0.01, r) is None  # below phi_min = 0.05 pi and alpha_min = 0.1 r


def test_a_turn_is_not_taken_for_a_slide_on_a_weak_pair_consensus():
    """init_part decides slide vs turn (theta_min) by a pair registration at the frame of largest
    motion. cupboard_sensor_s3_slow's door_3: only 77 of its 273 tracks there agreed on a
    9.8 deg turn while the group's own transform turned 40.4 deg, and the door came out T.
    Here a door turns 40 deg about a vertical hinge; at that frame 30 % of its tracks follow
    it, 36 % have slid rigidly along the door (a coherent wrong consensus, larger), the rest
    are scattered. With the group's per-frame transforms (exact), the part must come out R
    about the hinge (AxisConfig.pair_min_share: the weak consensus is overruled); trusting
    the pair alone it comes out T."""
    from dataclasses import replace

    from video2sim.geometry import screw_transforms
    from video2sim.initialise import AxisConfig, init_part
    from video2sim.tracks import Tracks

    rng = np.random.default_rng(0)
    n, g = 30, 300
    P = np.column_stack([rng.uniform(0.05, 0.5, g), np.full(g, 1.5), rng.uniform(0.0, 0.8, g)])  # door plane
    phi = np.radians(40.0) * np.linspace(0, 1, n)
    M = screw_transforms([0.0, 0.0, 1.0], [0.0, 1.5, 0.0], phi, np.zeros(n))  # [N, 4, 4]
    xyz = np.einsum("tij,pj->pti", M[:, :3, :3], P) + M[None, :, :3, 3]  # [G, N, 3]
    j = n - 1
    slid = rng.permutation(g)
    xyz[slid[:108], j] = P[slid[:108]] + np.array([0.0, -0.1, 0.0])  # slid: a plain translation
    xyz[slid[108:210], j] += rng.normal(0, 0.15, (102, 3))  # scattered
    tr = Tracks(np.zeros((g, n, 2)), xyz, np.zeros(g, int))
    T = {t: M[t] for t in range(n)}
    z0 = np.full(g, 1.5)
    pm = init_part(tr, np.arange(g), T, z0, AxisConfig())
    assert pm.motion_type == "R" and axis_angle_deg(pm.direction, [0, 0, 1]) < 1.0
    assert init_part(tr, np.arange(g), T, z0, replace(AxisConfig(), pair_min_share=0.0)).motion_type == "T"
