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


def test_parallel_hinges_share_a_direction_turned_about_their_point_nearest_the_part():
    """Three door hinges 1-2 deg off the vertical (one stored with the other sign) share their
    weighted mean direction; each line turns about its point nearest its part's centre, which
    stays on it to 1e-9 m, and keeps its sign and angles; a seat's RT axis and a slide are left
    alone, and cfg.hinges False changes nothing. hinge_start wires it with frame-0 label
    pixels and track medians under monocular-like depth only, and leaves the InitResult it was
    given untouched."""
    from video2sim.analyze import InitResult
    from video2sim.optimise.pipeline import hinge_start
    from video2sim.parallel import share_hinge_directions

    z, x, y = np.array([0.0, 0.0, 1.0]), np.array([1.0, 0.0, 0.0]), np.array([0.0, 1.0, 0.0])
    phi = np.linspace(0, 1.2, 10)
    dirs = [_tilted(z, 1.0, x), _tilted(z, 2.0, y), -_tilted(z, 1.5, (x + y) / np.linalg.norm(x + y))]
    points = [np.array([0.0, 0.0, 0.3]), np.array([0.6, 0.0, -0.2]), np.array([1.2, 0.1, 0.0])]
    centres = [np.array([0.3, 0.05, 0.8]), np.array([0.9, 0.05, 0.7]), np.array([1.5, 0.1, 0.9])]
    hinges = [PartMotion("R", d, q, phi, np.zeros(10), None, 0.3) for d, q in zip(dirs, points)]
    seat = PartMotion("RT", z.copy(), np.zeros(3), phi, np.linspace(0, 0.1, 10), None, 0.3)
    parts = hinges + [seat, _slide(z)]
    out, info = share_hinge_directions(parts, [100.0, 200.0, 100.0, 500.0, 500.0], centres + [np.zeros(3)] * 2,
                                       ParallelConfig())
    assert info["groups"] == [[1, 2, 3]]
    expect = sum(w * d * np.sign(d @ z) for w, d in zip([1.0, 2.0, 1.0], dirs))
    for a, b, c in zip(hinges, out[:3], centres):
        assert axis_angle_deg(b.direction, expect) < 1e-6 and a.direction @ b.direction > 0
        pivot = a.point + ((c - a.point) @ a.direction) * a.direction  # nearest c on the old line
        off = (pivot - b.point) - ((pivot - b.point) @ b.direction) * b.direction
        assert np.linalg.norm(off) < 1e-9  # ... lies on the new one
        np.testing.assert_array_equal(a.phi, b.phi)
    assert out[3] is seat and out[4] is parts[4]
    same, info = share_hinge_directions(parts, [1.0] * 5, centres + [np.zeros(3)] * 2, ParallelConfig(hinges=False))
    assert info["groups"] == [] and all(a is b for a, b in zip(parts, same))
    # hinge_start: weights from the frame-0 labels, pivots from the tracks' frame-0 medians
    lab0 = np.zeros((4, 8), int)
    lab0[:, :2], lab0[:, 2:6], lab0[:, 6:] = 1, 2, 3  # 8 / 16 / 8 pixels: the 1 : 2 : 1 weights above
    tracks = {k: {"X0": np.stack([c + 0.01, c - 0.01, c])} for k, c in enumerate(centres, start=1)}
    init = InitResult(list(hinges), [lab0], {}, tracks, {"depth_spread": 0.02})  # monocular-like
    start, info = hinge_start(init, ParallelConfig())
    assert info["groups"] == [[1, 2, 3]] and init.parts == hinges
    sensor = InitResult(list(hinges), [lab0], {}, tracks, {"depth_spread": 0.005})
    assert hinge_start(sensor, ParallelConfig())[0] is sensor
    for a, b in zip(out[:3], start.parts):
        assert axis_angle_deg(a.direction, b.direction) < 1e-9 and np.allclose(a.point, b.point, atol=1e-12)
