"""optimise/polish.py: a hinge whose axis line drifted off (as the optimised Gaussians drift along
the viewing rays) and tilted is put back on the depth."""

from __future__ import annotations

import json
from types import SimpleNamespace

import numpy as np

from video2sim.capture import load_transforms
from video2sim.initialise import PartMotion
from video2sim.metrics import axis_angle_deg, line_distance
from video2sim.optimise.polish import polish_axes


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
