"""Edge-hinge hypotheses (hinges.py): a door whose motion came out about a wrong axis is put
back on the hinge along one of its label's edges; a door already on its hinge is left alone."""


import numpy as np

from video2sim.geometry import rotation_about
from video2sim.hinges import HingeConfig, check_hinges, edge_hinges
from video2sim.initialise import PartMotion
from video2sim.metrics import axis_angle_deg, line_distance


def test_edge_hinges_are_the_borders_of_a_rectangle():
    """Points on a tilted 0.8 x 0.5 m rectangle: each side has a line along it, both of the
    side's ends within 2.5 cm of the line (the 2 % quantile's shrink, 1.6 / 1 cm, plus the
    sampled principal directions' ~1 deg)."""
    rng = np.random.default_rng(0)
    uv = rng.uniform([0, 0], [0.8, 0.5], (4000, 2))
    R = rotation_about(np.array([1.0, 1.0, 0.0]) / np.sqrt(2), 0.4)
    e1, e2 = R[:, 0], R[:, 1]
    o = np.array([0.3, -0.2, 1.5])
    pts = o + uv[:, :1] * e1 + uv[:, 1:] * e2
    lines = edge_hinges(pts, q=0.02)
    assert len(lines) == 4
    corners = {"a": o, "b": o + 0.8 * e1, "c": o + 0.8 * e1 + 0.5 * e2, "d": o + 0.5 * e2}

    def off(x, d, q):  # distance of point x from the line (d, q)
        return float(np.linalg.norm(np.cross(x - q, d)) / np.linalg.norm(d))

    for s, t in ["ab", "bc", "cd", "da"]:
        x, y = corners[s], corners[t]
        assert min(max(off(x, d, q), off(y, d, q)) for d, q in lines) < 0.025


def test_a_door_on_a_wrong_axis_is_put_back_on_its_hinge(door30):
    """Door, 30 frames 160x120, sensor depth, its ground-truth labels. Given an RT motion about
    an axis 25 deg off and 30 cm away with random-walk joint values (what the fridge_mono_s1
    right door's sliding tracks gave; refined against depth from there it stays 23 deg off),
    the check replaces it with R about the hinge: AE < 1.5 deg, PE < 2 cm (measured
    0.48 deg, 0.1 cm). Given the true motion, nothing is replaced."""
    cap, gt, d_true, q_true, phi_true, clouds = door30.cap, door30.gt, door30.d, door30.q, door30.phi, door30.clouds
    n = cap.num_frames
    labels = [(cap.gt_mask(i) == gt["id"]).astype(np.int32) for i in range(n)]
    tilt = np.cross(d_true, [1.0, 0.0, 0.0])
    d_bad = rotation_about(tilt / np.linalg.norm(tilt), np.radians(25.0)) @ d_true
    rng = np.random.default_rng(0)  # joint values of tracks that slid: a random walk
    bad = PartMotion("RT", d_bad, q_true + [0.3, 0.0, 0.0], np.cumsum(rng.normal(0, 0.05, n)),
                     np.cumsum(rng.normal(0, 0.02, n)), None, 0.5)
    good = PartMotion("R", d_true, q_true, phi_true, np.zeros(n), None, 0.5)
    cfg = HingeConfig()

    (fixed,), info = check_hinges([bad], labels, clouds, cap.K, cap.c2w_cv, cfg, phi_min=0.05 * np.pi)
    assert info["1"]["replaced"]
    assert fixed.motion_type == "R" and np.allclose(fixed.alpha, 0.0)
    assert axis_angle_deg(fixed.direction, d_true) < 1.5
    assert 100 * line_distance(fixed.point, fixed.direction, q_true, d_true) < 2.0
    assert np.degrees(np.median(np.abs(fixed.phi - phi_true))) < 2.0

    (kept,), info = check_hinges([good], labels, clouds, cap.K, cap.c2w_cv, cfg, phi_min=0.05 * np.pi)
    assert not info["1"]["replaced"] and kept is good
