"""optimise/turned.py: the angles of a hinged door over the frames where it shows the camera
only its inner face, chained over the labelled points of those frames."""

from __future__ import annotations

import numpy as np

from video2sim.geometry import look_at, rotation_about
from video2sim.initialise import PartMotion
from video2sim.optimise.turned import facing_share, refit_turned_away, step_angle

AXIS, HINGE = np.array([0.0, 0.0, 1.0]), np.array([0.0, 0.0, 0.0])


def _slab(rng, thickness=0.02, n=1500):
    """A 0.45 x 0.8 m door closed in the plane y = 0 (hinge on the z axis at x = 0), front face
    at y = 0 facing -y (towards a camera at y < 0), inner face at y = thickness facing +y."""
    u = rng.uniform(0.0, 0.45, n)
    v = rng.uniform(0.0, 0.8, n)
    front = np.c_[u, np.zeros(n), v]
    inner = np.c_[u, np.full(n, thickness), v]
    return front, inner


def _turn(P, angle):
    return (P - HINGE) @ rotation_about(AXIS, angle).T + HINGE


def test_step_angle_recovers_a_rotation_about_the_axis():
    """Two noisy samplings of the same face, turned by 3 deg about the hinge: found within 0.1 deg."""
    rng = np.random.default_rng(0)
    _, inner = _slab(rng)
    _, inner2 = _slab(rng)
    a = step_angle(_turn(inner, np.radians(100)), _turn(inner2, np.radians(103)) + rng.normal(0, 0.002, inner2.shape),
                   AXIS, HINGE)
    assert abs(np.degrees(a) - 3.0) < 0.1


def test_turned_away_frames_are_chained_and_blended():
    """The door opens 0 -> 140 deg over 30 frames (camera fixed at y = -2): its front face turns
    away past about 100 deg and the motion given holds the angle of the frame before (as an
    init whose tracks died does: over 20 deg off by the end). From each frame's inner-face
    points the frames that face away get their angles back within 0.5 deg; frames still facing
    keep theirs. With the camera coming round (the last 3 frames facing again, their angles
    right), the run is also chained back from there and blended: within 0.5 deg as well."""
    # (an infinitely thin door first; the slab's thickness bias is measured below)
    rng = np.random.default_rng(1)
    n = 30
    true = np.radians(np.linspace(0.0, 140.0, n))
    front, _ = _slab(rng)
    normals = np.tile([0.0, -1.0, 0.0], (len(front), 1))
    cam = look_at(np.array([0.2, -2.0, 0.4]), [0.2, 0.0, 0.4])
    c2w = np.stack([cam] * n)
    share = facing_share(front, normals, PartMotion("R", AXIS, HINGE, true, np.zeros(n), None, 0.3), c2w)
    a = int(np.argmax(share < 0.5))  # the first frame facing away
    assert 15 <= a <= 25 and (share[:a] >= 0.5).all() and (share[a:] < 0.5).all(), share
    held = true.copy()
    held[a:] = true[a - 1]
    pm = PartMotion("R", AXIS, HINGE, held, np.zeros(n), None, 0.3)
    def views(thickness):
        out = []
        for t in range(n):
            f, i = _slab(rng, thickness)
            out.append(_turn(i if share[t] < 0.5 else f, true[t]) + rng.normal(0, 0.002, f.shape))
        return out

    points = views(0.0)
    new, changed = refit_turned_away(pm, share, points)
    assert changed == list(range(a, n))
    assert np.abs(np.degrees(held - true))[changed].max() > 20  # what was given
    assert np.abs(np.degrees(new.phi - true))[changed].max() < 0.5, np.degrees(new.phi - true)
    np.testing.assert_array_equal(new.phi[:a], held[:a])
    # a 2 cm slab: the step from the last front-face view to the first inner-face one is off by
    # about thickness / lever arm (measured 3.6 deg here), and the rest of the chain keeps it
    err = np.degrees(refit_turned_away(pm, share, views(0.02))[0].phi - true)[changed]
    assert np.abs(err).max() < 4.5 and np.ptp(err) < 0.5, err
    # the camera comes round: frames 25.. face it again and carry the right angles
    share2 = share.copy()
    share2[n - 3:] = 1.0
    held2 = held.copy()
    held2[n - 3:] = true[n - 3:]
    new2, changed2 = refit_turned_away(PartMotion("R", AXIS, HINGE, held2, np.zeros(n), None, 0.3), share2, points)
    assert max(changed2) == n - 4 and np.abs(np.degrees(new2.phi - true))[changed2].max() < 0.5
    # a T part is left alone
    slide = PartMotion("T", AXIS, HINGE, np.zeros(n), held, None, 0.3)
    assert refit_turned_away(slide, share, points)[1] == []
