"""Parallel slides sharing one direction (video2sim/parallel.py)."""

import numpy as np

from video2sim.initialise import PartMotion
from video2sim.metrics import axis_angle_deg
from video2sim.parallel import ParallelConfig, parallel_groups, share_slide_directions


def _tilted(d: np.ndarray, deg: float, about: np.ndarray) -> np.ndarray:
    """d [3] turned by deg about the unit vector ``about`` (Rodrigues)."""
    a = np.radians(deg)
    return d * np.cos(a) + np.cross(about, d) * np.sin(a) + about * (about @ d) * (1 - np.cos(a))


def _slide(d, n=10):
    return PartMotion("T", np.asarray(d, float), np.zeros(3), np.zeros(n), np.linspace(0, 0.3, n), None, 0.2)


def test_parallel_slides_share_their_weighted_mean_and_keep_their_sign():
    rng = np.random.default_rng(0)
    true = np.array([0.0, 0.0, 1.0])
    errs = []
    parts = []
    for k in range(6):  # six drawers, each measured ~1 deg off in its own way; one stored with the other sign
        about = rng.normal(size=3)
        about -= (about @ true) * true
        d = _tilted(true, float(rng.uniform(0.5, 2.0)), about / np.linalg.norm(about))
        errs.append(axis_angle_deg(d, true))
        parts.append(_slide(-d if k == 3 else d))
    hinge = PartMotion("R", true.copy(), np.zeros(3), np.linspace(0, 1, 10), np.zeros(10), None, 0.2)
    far = _slide(_tilted(true, 20.0, np.array([1.0, 0.0, 0.0])))  # another rail: 20 deg off
    out, info = share_slide_directions(parts + [hinge, far], [1000.0] * 6 + [500.0, 800.0], ParallelConfig())
    assert info["groups"] == [[1, 2, 3, 4, 5, 6]]
    shared = [axis_angle_deg(pm.direction, true) for pm in out[:6]]
    assert max(shared) - min(shared) < 1e-9  # one direction
    expect = sum(pm.direction * np.sign(pm.direction @ true) for pm in parts)  # equal weights: the plain mean
    assert axis_angle_deg(out[0].direction, expect) < 1e-6
    # six independent ~1 deg errors average out to about 1 / sqrt(6) of their mean size (0.54 vs 1.00 deg here)
    assert shared[0] < 0.6 * np.mean(errs), (shared[0], np.mean(errs))
    for a, b in zip(parts, out[:6]):  # each keeps its sign: its slide values still open it the same way
        assert a.direction @ b.direction > 0
        np.testing.assert_array_equal(a.alpha, b.alpha)
    assert out[6] is hinge and out[7] is far  # hinges and other rails untouched
    assert abs(info["turn_deg"]["1"] - axis_angle_deg(parts[0].direction, out[0].direction)) < 1e-9


def test_groups_are_complete_linkage_and_can_be_switched_off():
    z = np.array([0.0, 0.0, 1.0])
    x = np.array([1.0, 0.0, 0.0])
    dirs = [_tilted(z, a, x) for a in (0.0, 4.0, 8.0)]  # neighbours 4 deg apart, the ends 8
    groups = parallel_groups(dirs, [3.0, 2.0, 1.0], 5.0)
    assert sorted(map(sorted, groups)) == [[0, 1], [2]]  # single linkage would chain all three
    parts = [_slide(d) for d in dirs]
    out, info = share_slide_directions(parts, [1.0, 1.0, 1.0], ParallelConfig(enabled=False))
    assert info["groups"] == [] and all(a is b for a, b in zip(parts, out))


def test_init_only_analysis_ends_with_the_step(monkeypatch):
    """analyze_init_only (what `analyze --init-only` runs) applies the step to run_init's parts,
    weighted by their frame-0 label pixels (3:1 here), and records it in preprocess; a result
    without parts is a one-line UserError."""
    import pytest

    import video2sim.analyze as an
    from video2sim.errors import UserError

    z, x = np.array([0.0, 0.0, 1.0]), np.array([1.0, 0.0, 0.0])
    lab0 = np.zeros((4, 8), int)
    lab0[:, :6], lab0[:, 6:] = 1, 2  # 24 and 8 pixels
    parts = [_slide(_tilted(z, 0.0, x)), _slide(_tilted(z, 2.0, x))]
    res = an.InitResult(list(parts), [lab0], {}, {}, {})
    monkeypatch.setattr(an, "run_init", lambda cap, cfg, progress=True: res)
    out = an.analyze_init_only(None, an.InitConfig(), progress=False)
    assert out.preprocess["parallel_slides"]["groups"] == [[1, 2]]
    assert axis_angle_deg(out.parts[0].direction, _tilted(z, 0.5, x)) < 0.01  # (3 * 0 + 1 * 2) / 4 deg
    assert axis_angle_deg(out.parts[1].direction, out.parts[0].direction) < 1e-9
    monkeypatch.setattr(an, "run_init", lambda cap, cfg, progress=True: an.InitResult([], [lab0], {}, {}, {}))
    with pytest.raises(UserError, match="no moving part found"):
        an.analyze_init_only(None, an.InitConfig(), progress=False)
