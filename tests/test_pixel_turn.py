"""The pixel fit of a small part's turn (video2sim/pixel_turn.py) on exact synthetic tracks: a
lever's turn recovered from its pixels when every seed depth is off by up to 8 % (which tilts
the 3D fit), slipped tracks cut, the background rim dropped by depth, and a static patch not
taken for a turn."""

import numpy as np

from video2sim.geometry import project
from video2sim.metrics import axis_angle_deg
from video2sim.pixel_turn import (PixelTurnConfig, fit_turn, front_tracks, grow_turn, pixel_gain,
                                  rotate_frames)

K = np.array([[230.0, 0, 128], [0, 230.0, 96], [0, 0, 1]])
N = 24


def _cameras() -> np.ndarray:
    """[N, 4, 4] OpenCV cameras 0.6 m from the lever, sweeping 20 deg about it (looking along +z)."""
    c2w = np.zeros((N, 4, 4))
    for t, a in enumerate(np.radians(np.linspace(-10, 10, N))):
        R = np.array([[np.cos(a), 0, np.sin(a)], [0, 1, 0], [-np.sin(a), 0, np.cos(a)]])
        c2w[t, :3, :3], c2w[t, :3, 3], c2w[t, 3, 3] = R, np.array([0, 0, 1.0]) - R @ np.array([0, 0, 0.6]), 1
    return c2w


def _lever(rng, g: int = 40):
    """A handle 1 cm wide reaching 3-9 cm from its axis (x through (0, 0, 1)) towards the cameras
    and a 3 cm hub: points [g, 3] at joint value 0, the axis, and the joint [N] (0 -> 35 deg)."""
    d, q = np.array([1.0, 0.0, 0.0]), np.array([0.0, 0.0, 1.0])
    X = q + np.concatenate([np.stack([rng.uniform(-0.005, 0.005, g - 10), rng.uniform(-0.004, 0.004, g - 10),
                                      rng.uniform(-0.09, -0.03, g - 10)], 1),
                            np.stack([rng.uniform(-0.015, 0.015, 10), np.full(10, -0.008),
                                      rng.uniform(-0.015, 0.015, 10)], 1)])
    phi = np.radians(35.0) * np.clip(np.linspace(-0.1, 1.1, N), 0, 1)
    return X, d, q, phi


def _pixels(P: np.ndarray, c2w: np.ndarray) -> np.ndarray:
    """World points [G, N, 3] -> pixels [G, N, 2] in each frame's camera."""
    return np.stack([project(P[:, t], K, c2w[t])[0] for t in range(N)], 1)


def _seed_depth(X: np.ndarray, c2w: np.ndarray, ref: int) -> np.ndarray:
    return (X - c2w[ref, :3, 3]) @ c2w[ref, :3, 2]


def test_fit_turn_recovers_the_axis_from_pixels_with_wrong_depths():
    """Each track's depth off by a constant 0-8 % (2-5 cm: as much as the lever moves), pixels
    with 0.1 px noise, seeded at the last frame. The 3D fit (small_parts.fit_joint) to the lifted
    points tilts its axis by more than 20 deg (60 deg here); the pixel fit started from it ends
    within 2.5 deg (0.6; 1.8 at most over 5 seeds) and 1 cm of the true axis, every frame's angle
    within 1 deg (0.1)."""
    from video2sim.small_parts import TrackSet, fit_joint

    rng = np.random.default_rng(0)
    c2w = _cameras()
    X, d, q, phi = _lever(rng)
    P = rotate_frames(X, d, q, phi)  # [G, N, 3]
    uv = _pixels(P, c2w) + rng.normal(0, 0.1, P.shape[:2] + (2,))
    ref = N - 1
    err = rng.uniform(0.92, 1.08, len(X))  # [G] depth factor of each track
    C = c2w[:, :3, 3]  # [N, 3]
    X_lift = C[None] + (P - C[None]) * err[:, None, None]
    d3, q3, x3, _ = fit_joint([TrackSet(ref, X_lift[:, ref], X_lift, uv[:, ref], X_lift[:, ref], np.full(3, 0.002))],
                              "R", c2w)
    assert axis_angle_deg(d3, d) > 20.0
    fit = fit_turn(uv, np.ones((len(X), N), bool), ref, K, c2w, _seed_depth(P[:, ref], c2w, ref) * err, d3, q3, x3,
                   PixelTurnConfig())
    assert axis_angle_deg(fit.direction, d) < 2.5
    w = np.cross(fit.direction, d)
    assert abs((fit.point - q) @ w) / np.linalg.norm(w) < 0.01
    assert np.abs(np.sign(fit.direction @ d) * fit.x - phi).max() < np.radians(1.0)


def test_grow_turn_cuts_slipped_tracks():
    """Seeded at the last frame; a third of the tracks slip onto the static wall 4 cm behind at
    frames 8-14 (the lever 11-22 deg open) and follow it from then on: a fit to every frame (from
    a start 15 deg off) tilts by 7.9 deg and misses the angles by up to 4.8 deg. Grown outwards
    from the seed frame with the slipped tracks cut, it keeps every good track to frame 0, cuts
    more than a third of the slipped ones (the rest drift off the motion by under 2 px) and ends
    within 4.5 deg (3.8) and 2.5 deg per frame (2.2), half the tilt; it explains the kept pixels more
    than 3 times better than a static scene (18)."""
    rng = np.random.default_rng(1)
    c2w = _cameras()
    X, d, q, phi = _lever(rng)
    P = rotate_frames(X, d, q, phi)  # [G, N, 3]
    G, ref = len(X), N - 1
    slip_at = np.where(np.arange(G) % 3 == 0, rng.integers(8, 15, G), -1)  # [G] last frame on the lever
    for g in np.flatnonzero(slip_at >= 0):
        P[g, : slip_at[g]] = P[g, slip_at[g]] + np.array([0, 0, 0.04])  # the wall point the flow lands on
    uv = _pixels(P, c2w) + rng.normal(0, 0.1, (G, N, 2))
    z = _seed_depth(P[:, ref], c2w, ref)
    cfg = PixelTurnConfig()
    d0 = np.array([np.cos(np.radians(15)), 0.0, np.sin(np.radians(15))])
    every = fit_turn(uv, np.ones((G, N), bool), ref, K, c2w, z, d0, q, phi * 0.8, cfg)
    fit, mask = grow_turn(uv, np.ones((G, N), bool), ref, K, c2w, z, (d0, q, phi * 0.8), cfg)
    ae, ae_every = axis_angle_deg(fit.direction, d), axis_angle_deg(every.direction, d)
    assert ae < 4.5 and ae < 0.6 * ae_every
    assert np.abs(np.sign(fit.direction @ d) * fit.x - phi).max() < np.radians(2.5)
    good = slip_at < 0
    assert mask[good].all()
    assert np.mean([mask[g, 0] == 0 for g in np.flatnonzero(~good)]) > 0.33
    assert pixel_gain(uv, mask, ref, K, c2w, z, fit, cfg) > 3.0


def test_static_patch_gains_nothing():
    """A static patch with 0.3 px track noise: the best turn explains it no better than the static
    scene (gain below 1.5, the small-part path asks for 3)."""
    rng = np.random.default_rng(2)
    c2w = _cameras()
    X, d, q, phi = _lever(rng)
    uv = _pixels(np.repeat(X[:, None], N, 1), c2w) + rng.normal(0, 0.3, (len(X), N, 2))
    z = _seed_depth(X, c2w, 0)
    cfg = PixelTurnConfig()
    fit, mask = grow_turn(uv, np.ones((len(X), N), bool), 0, K, c2w, z, (d, q, phi), cfg)
    assert pixel_gain(uv, mask, 0, K, c2w, z, fit, cfg) < 1.5


def test_front_tracks_drop_the_background_rim():
    """Seed depths of a lever at 0.56-0.64 m and a rim dragged from the wall at 0.66-0.73 m (as
    measured on faucet_mono_s1, medians 9 cm apart): the rim is dropped; the lever alone (its
    halves' medians 4 cm apart) is kept whole."""
    rng = np.random.default_rng(3)
    lever, rim = rng.uniform(0.56, 0.64, 120), rng.uniform(0.66, 0.73, 100)
    keep = front_tracks(np.r_[lever, rim], 0.06)
    assert keep[:120].all() and not keep[120:].any()
    assert front_tracks(lever, 0.06).all()
