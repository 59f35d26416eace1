"""optimise/polish.py: a hinge whose axis line drifted off (as the optimised Gaussians drift along
the viewing rays) and tilted is put back on the depth."""

from __future__ import annotations

import json
from types import SimpleNamespace

import numpy as np

from video2sim.capture import load_transforms
from video2sim.initialise import PartMotion
from video2sim.metrics import axis_angle_deg, line_distance
from video2sim.optimise.polish import _anchor_frames, _mean_axis, _relative, polish_axes


def _true_motion(cap_dir) -> PartMotion:
    gt = json.loads((cap_dir / "ground_truth.json").read_text())["parts"][0]
    d = np.asarray(gt["axis_direction"], float)
    return PartMotion("R", d, np.asarray(gt["axis_point"], float), np.asarray(gt["rotation"], float),
                      np.zeros(len(gt["rotation"])), None, 0.4)


def test_a_drifted_hinge_line_is_put_back_on_the_depth(synth_capture):
    """Cabinet door, 24 frames 160x120, sensor depth, the true labels. The motion handed over
    has the true direction but its axis 2 cm off the hinge (perpendicular to it) and every
    frame's angle 3 % short. Re-fitted to the depth, the line is within 0.8 cm of the true one
    (measured 0.60 cm; 0.21 cm from 2 cm the other way), the direction is unchanged, the angles
    are within 1 deg (0.16), and the fit is kept. A motion that is already right stays within
    0.3 cm (0.16) and 0.2 deg (0.0: the held-direction fit scored best). The same drifted motion
    tilted by 1.5 deg as well comes back within 0.3 deg (0.16) and 0.8 cm (0.09) with the
    direction free."""
    cap_dir = synth_capture("door", frames=24, width=160, height=120, depth="sensor", seed=2)
    cap = load_transforms(cap_dir)
    labels = [cap.gt_mask(t) for t in range(cap.num_frames)]
    true = _true_motion(cap_dir)
    off = np.cross(true.direction, [1.0, 0.0, 0.0])
    off /= np.linalg.norm(off)
    drifted = PartMotion("R", true.direction, true.point + 0.02 * off, 0.97 * true.phi, true.alpha, None, 0.4)
    assert 100 * line_distance(drifted.point, drifted.direction, true.point, true.direction) > 1.9

    res = SimpleNamespace(parts=[drifted], kept=[1], stats={})
    out = polish_axes(cap, labels, res, min_gain=0.0, sigma=0.005, free_direction=False)
    got = res.parts[0]
    assert out["1"]["kept"], out
    pe = 100 * line_distance(got.point, got.direction, true.point, true.direction)
    assert pe < 0.8, (pe, out)
    assert axis_angle_deg(got.direction, true.direction) < 1e-6
    assert np.degrees(np.abs(got.phi - true.phi)).max() < 1.0

    res = SimpleNamespace(parts=[true], kept=[1], stats={})
    polish_axes(cap, labels, res, min_gain=0.0, sigma=0.005)
    assert 100 * line_distance(res.parts[0].point, res.parts[0].direction, true.point, true.direction) < 0.3
    assert axis_angle_deg(res.parts[0].direction, true.direction) < 0.2

    # tilted by 1.5 deg as well (the optimised hinges of the sensor bench were 0.2-1.8 deg off): with the
    # direction free the fit takes it back
    tilt = np.cos(np.radians(1.5)) * true.direction + np.sin(np.radians(1.5)) * off
    tilted = PartMotion("R", tilt, drifted.point, drifted.phi, drifted.alpha, None, 0.4)
    res = SimpleNamespace(parts=[tilted], kept=[1], stats={})
    out = polish_axes(cap, labels, res, min_gain=0.0, sigma=0.005)
    got = res.parts[0]
    assert out["1"]["kept"], out
    ae = axis_angle_deg(got.direction, true.direction)
    pe = 100 * line_distance(got.point, got.direction, true.point, true.direction)
    assert ae < 0.3 and pe < 0.8, (ae, pe, out)


def test_a_hinge_labelled_only_where_it_is_open_is_fitted_from_there(synth_capture):
    """The same door and drifted motion, tilted by 1.5 deg (across the door, then along it),
    with a label only in the last frame, where the door is 55 deg open. The label's points stay
    where that frame's depth puts them (the anchor): carried to frame 0 by the tilted motion, as
    the polish did before, they took its tilt along (measured: AE stayed 1.5 deg, PE 5.3 / 2.0
    cm). Anchored, the hinge comes back within 0.3 deg (measured 0.05 / 0.10) and 0.5 cm (0.21 /
    0.15)."""
    cap_dir = synth_capture("door", frames=24, width=160, height=120, depth="sensor", seed=2)
    cap = load_transforms(cap_dir)
    n = cap.num_frames
    labels = [cap.gt_mask(t) if t == n - 1 else np.zeros_like(cap.gt_mask(t)) for t in range(n)]
    true = _true_motion(cap_dir)
    assert np.degrees(true.phi[-1]) > 50
    across = np.cross(true.direction, [1.0, 0.0, 0.0])
    across /= np.linalg.norm(across)
    for tilt_to in (across, np.cross(true.direction, across)):
        tilt = np.cos(np.radians(1.5)) * true.direction + np.sin(np.radians(1.5)) * tilt_to
        start = PartMotion("R", tilt, true.point + 0.02 * across, 0.97 * true.phi, true.alpha, None, 0.4)
        res = SimpleNamespace(parts=[start], kept=[1], stats={})
        out = polish_axes(cap, labels, res, min_gain=0.0, sigma=0.005)
        got = res.parts[0]
        assert out["1"]["kept"] and out["1"]["anchors"] == [n - 1], out
        ae = axis_angle_deg(got.direction, true.direction)
        pe = 100 * line_distance(got.point, got.direction, true.point, true.direction)
        assert ae < 0.3 and pe < 0.5, (ae, pe, out)
        assert got.phi[0] == 0.0 and np.degrees(np.abs(got.phi - true.phi)).max() < 1.0


def test_anchor_frames_and_the_motion_relative_to_an_anchor():
    """_anchor_frames: the largest label first, then frames with at least half its area spread
    over their joint values; _relative(pm, a).transforms()[t] is pm's M[t] M[a]^-1 (to 1e-12),
    for a turn and for a screw (RT)."""
    areas = [0, 10, 60, 100, 90, 20, 80, 70]
    phi = np.array([0.0, 0.1, 0.2, 0.3, 0.5, 0.6, 0.8, 1.0])
    # frames with area >= 50 by joint value: 2, 3, 4, 6, 7; at 0, 1/3, 2/3, 1 of that list (rounded
    # positions 0, 1, 3, 4): 2, 3, 6, 7; the largest (3) first
    assert _anchor_frames(areas, phi, 4, 0.5) == [3, 2, 6, 7]
    assert _anchor_frames(areas, phi, 1, 0.5) == [3]
    rng = np.random.default_rng(0)
    d = rng.normal(size=3)
    for alpha in (np.zeros(len(phi)), 0.2 * phi):
        pm = PartMotion("RT" if alpha.any() else "R", d / np.linalg.norm(d), rng.normal(size=3), phi, alpha, None, 0.3)
        M = pm.transforms()
        for a in (0, 3, 7):
            R = _relative(pm, a).transforms()
            for t in range(len(phi)):
                assert np.abs(R[t] - M[t] @ np.linalg.inv(M[a])).max() < 1e-12


def test_tilted_slides_come_back_toward_their_directions(synth_capture):
    """Six drawers, 40 frames 160x120, sensor depth, the true labels. Each slide's direction is
    tilted by 1.5 deg (a random way) and its travel made 3 % short. Re-fitted, every slide is
    closer (measured 0.25-1.44 deg), their mean AE below 1.0 deg (0.69; a drawer front alone
    does not fix the direction, the anchors where it is open show its sides) and the travel
    within 2 mm (0.19-0.68). With the direction held it stays exactly where it was."""
    cap_dir = synth_capture("drawer", frames=40, width=160, height=120, depth="sensor", seed=0)
    cap = load_transforms(cap_dir)
    labels = [cap.gt_mask(t) for t in range(cap.num_frames)]
    gt = json.loads((cap_dir / "ground_truth.json").read_text())["parts"]
    rng = np.random.default_rng(0)
    tilted = []
    for g in gt:
        d = np.asarray(g["axis_direction"], float)
        e = np.cross(d, rng.normal(size=3))
        e /= np.linalg.norm(e)
        tilt = np.cos(np.radians(1.5)) * d + np.sin(np.radians(1.5)) * e
        tilted.append(PartMotion("T", tilt, np.asarray(g["axis_point"], float), np.zeros(cap.num_frames),
                                 0.97 * np.asarray(g["translation"], float), None, 0.3))
    res = SimpleNamespace(parts=list(tilted), kept=list(range(1, len(gt) + 1)), stats={})
    out = polish_axes(cap, labels, res, min_gain=0.0, sigma=0.005)
    ae = [axis_angle_deg(pm.direction, g["axis_direction"]) for pm, g in zip(res.parts, gt)]
    travel = [np.abs(pm.alpha - np.asarray(g["translation"])).max() for pm, g in zip(res.parts, gt)]
    assert all(v["kept"] for v in out.values()) and len(out) == len(gt), out
    assert max(ae) < 1.5 and np.mean(ae) < 1.0, ae
    assert max(travel) < 0.002, travel

    res = SimpleNamespace(parts=list(tilted), kept=list(range(1, len(gt) + 1)), stats={})
    polish_axes(cap, labels, res, min_gain=0.0, sigma=0.005, free_direction=False, anchors=2)
    assert max(axis_angle_deg(a.direction, b.direction) for a, b in zip(res.parts, tilted)) < 1e-6


def test_mean_axis_leaves_out_the_fits_farthest_off():
    """_mean_axis of six hinge fits, two of them 2 and 3 deg off: the mean of the other four
    (to 1e-9), and their points nearest the first kept one (in their order), averaged."""
    d = np.array([0.0, 0.0, 1.0])
    tilt = [0.1, -0.1, 0.05, 3.0, 0.0, -2.0]  # deg, about x
    dirs = [np.array([0.0, -np.sin(np.radians(a)), np.cos(np.radians(a))]) for a in tilt]
    dirs[1] = -dirs[1]  # a fit may come out reversed
    pts = [np.array([0.1 * i, 0.0, 0.3 * i]) for i in range(6)]
    motions = [PartMotion("R", u, q, np.zeros(3), np.zeros(3), None, 0.3) for u, q in zip(dirs, pts)]
    got_d, got_q = _mean_axis(motions, d)
    inliers = [0, 1, 2, 4]
    want = np.mean([dirs[i] * np.sign(dirs[i] @ d) for i in inliers], axis=0)
    assert np.abs(got_d - want / np.linalg.norm(want)).max() < 1e-9
    q0 = pts[0]
    want_q = np.mean([pts[i] + ((q0 - pts[i]) @ dirs[i]) * dirs[i] for i in inliers], axis=0)
    assert np.abs(got_q - want_q).max() < 1e-9
