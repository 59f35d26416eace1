"""A sliding part's direction from its tracks' pixels (slide_fit.py) under depth whose scale drifts
per frame, and the depth-reliability measure that decides when the initialisation uses it."""

import numpy as np

from video2sim.capture import load_transforms
from video2sim.depth_align import align_if_drifting, depth_spread
from video2sim.geometry import project, rotation_about
from video2sim.initialise import PartMotion
from video2sim.metrics import axis_angle_deg
from video2sim.slide_fit import SlideFitConfig, _observations, _problem, fit_slide


def _scene(rng, n=40):
    """Cameras sweeping 0.8 m sideways round a drawer front 1.5 m away that slides 0.25 m at
    40 deg to the view in frames 10-25; tracks: 150 front points + 15 static ones (a part's
    tracks that strayed onto the cabinet). Returns K, c2w [N, 4, 4], d_true, alpha_true [N],
    pixels [M, N, 2], exact depths [M, N]."""
    K = np.array([[220.0, 0, 128], [0, 220.0, 96], [0, 0, 1]])
    c2w = np.tile(np.eye(4), (n, 1, 1))
    for t in range(n):
        x = -0.4 + 0.8 * t / (n - 1)
        c2w[t, :3, :3] = rotation_about(np.array([0.0, 1.0, 0.0]), -np.arctan2(x, 1.5))  # looking at the origin
        c2w[t, :3, 3] = [x, 0.0, -1.5]
    d_true = rotation_about(np.array([0.0, 1.0, 0.0]), np.radians(40.0)) @ np.array([0.0, 0.0, -1.0])
    alpha = 0.25 * np.clip((np.arange(n) - 10) / 15.0, 0.0, 1.0)
    gx, gy = np.meshgrid(np.linspace(-0.15, 0.15, 15), np.linspace(-0.1, 0.1, 10))
    front = np.stack([gx.ravel(), gy.ravel(), rng.uniform(-0.01, 0.01, gx.size)], 1)  # [150, 3]
    static = np.stack([rng.uniform(-0.3, 0.3, 15), rng.uniform(0.15, 0.3, 15), np.zeros(15)], 1)
    X = np.concatenate([front[:, None] + alpha[None, :, None] * d_true, np.repeat(static[:, None], n, 1)])
    uv = np.empty(X.shape[:2] + (2,))
    z = np.empty(X.shape[:2])
    for t in range(n):
        uv[:, t], z[:, t] = project(X[:, t], K, c2w[t])
    return K, c2w, d_true, alpha, uv, z


def test_slide_direction_comes_from_the_pixels_not_the_drifting_depth():
    """Monocular-like depth (per-frame scale drift up to 5 %, a smooth 2 % ripple) puts the
    tracked points centimetres off along the rays: a least-squares slide through them is
    several degrees off. Fitted to the tracks' pixels (0.2 px noise), the direction comes back
    within 0.5 deg and the slide length within 5 %; the stray static tracks are dropped."""
    rng = np.random.default_rng(0)
    K, c2w, d_true, alpha_true, uv, z = _scene(rng)
    M, n = z.shape
    uv = uv + rng.normal(0.0, 0.2, uv.shape)
    drift = np.exp(np.clip(np.cumsum(rng.normal(0, 0.006, n)), -0.05, 0.05))  # [N]
    ripple = 1.0 + 0.02 * np.cos(2 * np.pi * uv[..., 0] / 256 + np.arange(n) * 0.05)  # [M, N]
    z_mono = z * drift[None] * ripple
    Xt = np.empty((M, n, 3))
    for t in range(n):  # what depth-backprojected tracks give: the pixel's ray at the wrong depth
        pc = np.stack([(uv[:, t, 0] - K[0, 2]) / K[0, 0], (uv[:, t, 1] - K[1, 2]) / K[1, 1], np.ones(M)], 1)
        Xt[:, t] = (pc * z_mono[:, t, None]) @ c2w[t, :3, :3].T + c2w[t, :3, 3]
    # a 3D registration's slide: mean track displacement between rest and open, by least squares
    disp = (Xt[:150, -1] - Xt[:150, 0]).mean(0)
    d_reg = disp / np.linalg.norm(disp)
    alpha_reg = (Xt[:150] - Xt[:150, :1]).mean(0) @ d_reg  # [N]
    assert axis_angle_deg(d_reg, d_true) > 2.0, axis_angle_deg(d_reg, d_true)  # the drift's effect
    pm = PartMotion("T", d_reg, np.zeros(3), np.zeros(n), alpha_reg, None, 0.2)
    fit, info = fit_slide(pm, Xt, K, c2w)
    assert info["taken"] and info["used"] <= 152, info  # the 15 static tracks are (nearly all) dropped
    assert axis_angle_deg(fit.direction, d_true) < 0.5, axis_angle_deg(fit.direction, d_true)
    assert abs(fit.alpha[-1] / alpha_true[-1] - 1.0) < 0.05, fit.alpha[-1]
    assert fit.motion_type == "T" and np.all(fit.phi == 0)


def test_tracks_that_slip_late_are_cut_where_they_slip():
    """A third of the front's tracks are dragged down the image from frame 21 on (1.5 px a
    frame: a part sliding over them, mono drawer_2's case), late in the slide of frames 10-25.
    Their median pixel error stays low, so dropping whole tracks by it kept them: 0.8-1.9 deg
    over seeds 0-3. Cut where they slip, the fit comes back within 0.3 deg (measured 0.09-0.29)
    and the slide length within 3 %; their earlier frames are kept (every track is used)."""
    rng = np.random.default_rng(1)
    K, c2w, d_true, alpha_true, uv, z = _scene(rng)
    M, n = z.shape
    uv = uv + rng.normal(0.0, 0.2, uv.shape)
    slipped = rng.choice(150, 50, replace=False)
    uv[slipped, :, 1] += 1.5 * np.clip(np.arange(n) - 20, 0, None)[None]
    Xt = np.empty((M, n, 3))
    for t in range(n):  # the dragged pixels' rays at the true depth
        pc = np.stack([(uv[:, t, 0] - K[0, 2]) / K[0, 0], (uv[:, t, 1] - K[1, 2]) / K[1, 1], np.ones(M)], 1)
        Xt[:, t] = (pc * z[:, t, None]) @ c2w[t, :3, :3].T + c2w[t, :3, 3]
    disp = (Xt[:150, -1] - Xt[:150, 0]).mean(0)
    d_reg = disp / np.linalg.norm(disp)
    assert axis_angle_deg(d_reg, d_true) > 10.0  # what the dragged tracks do to a 3D registration
    pm = PartMotion("T", d_reg, np.zeros(3), np.zeros(n), (Xt[:150] - Xt[:150, :1]).mean(0) @ d_reg, None, 0.2)
    fit, info = fit_slide(pm, Xt, K, c2w)
    assert info["taken"] and info["used"] >= 140 and info["cut"] >= 50 * 9, info
    assert axis_angle_deg(fit.direction, d_true) < 0.3, axis_angle_deg(fit.direction, d_true)
    assert abs(fit.alpha[25] / alpha_true[25] - 1.0) < 0.03, fit.alpha[25]


def test_too_few_tracks_leave_the_motion_as_it_was():
    rng = np.random.default_rng(1)
    K, c2w, d_true, alpha_true, uv, z = _scene(rng)
    Xt = np.full((5, len(c2w), 3), np.nan)
    pm = PartMotion("T", d_true, np.zeros(3), np.zeros(len(c2w)), alpha_true, None, 0.2)
    fit, info = fit_slide(pm, Xt, K, c2w)
    assert fit is pm and not info["taken"]


def test_depth_spread_tells_monocular_from_sensor_depth(synth_capture):
    """The initialisation fits slides to pixels only where depth disagrees with itself across
    views by >= 1 % (SlideFitConfig.min_spread): sensor depth stays below, monocular-like
    depth, even re-aligned per frame, above (measured 0.0049 / 0.0167)."""
    kw = dict(frames=20, width=128, height=96, seed=1)
    out = {}
    for mode in ("sensor", "mono"):
        cap = load_transforms(synth_capture("cupboard", depth=mode, **kw))
        depths, _ = align_if_drifting([cap.depth(i) for i in range(cap.num_frames)], cap.K, cap.c2w_cv)
        out[mode] = depth_spread(depths, cap.K, cap.c2w_cv)
    assert out["sensor"] < 0.008 and out["mono"] > 0.012, out


def test_a_turning_part_is_not_taken_for_a_slide():
    """Tracks of a 0.6 m door turning 60 deg about its edge (68 px at its far edge): the best
    slide leaves its pixels 1.4 px off (median), above SlideFitConfig.max_px_median, and the
    motion is left as it was. The guard is weak: each track's free depth lets a straight slide
    follow an arc closely (a 0.4 m door turning 40 deg: 0.6 px; there the direction's turn,
    19 deg > max_turn_deg, refuses it)."""
    rng = np.random.default_rng(2)
    K, c2w, _, _, _, _ = _scene(rng)
    n = len(c2w)
    phi = np.radians(60.0) * np.clip((np.arange(n) - 10) / 15.0, 0.0, 1.0)
    gx, gy = np.meshgrid(np.linspace(-0.28, 0.3, 15), np.linspace(-0.15, 0.15, 10))
    hinge = np.array([-0.3, 0.0, 0.0])
    P = np.stack([gx.ravel(), gy.ravel(), np.zeros(gx.size)], 1) - hinge
    Xt = np.stack([P @ rotation_about(np.array([0.0, 1.0, 0.0]), a).T + hinge for a in phi], 1)  # [M, N, 3]
    chord = (Xt[:, -1] - Xt[:, 0]).mean(0)
    d = chord / np.linalg.norm(chord)
    pm = PartMotion("T", d, np.zeros(3), np.zeros(n), (Xt - Xt[:, :1]).mean(0) @ d, None, 0.2)
    fit, info = fit_slide(pm, Xt, K, c2w)
    assert fit is pm and not info["taken"] and info["px_median"] > 1.2 and info["turn_deg"] < 15.0, info


def test_the_analytic_jacobian_matches_central_differences():
    """slide_fit._problem's sparse Jacobian against central differences of its residuals, at a
    point off the solution (direction tilted, slide and points perturbed): every entry within
    1e-5 of the largest (the residuals are in sigma units; entries up to ~1e3)."""
    rng = np.random.default_rng(3)
    K, c2w, d_true, alpha_true, uv, z = _scene(rng)
    n = len(c2w)
    Xt = np.empty(uv.shape[:2] + (3,))
    for t in range(n):
        pc = np.stack([(uv[:, t, 0] - K[0, 2]) / K[0, 0], (uv[:, t, 1] - K[1, 2]) / K[1, 1], np.ones(len(uv))], 1)
        Xt[:, t] = (pc * z[:, t, None]) @ c2w[t, :3, :3].T + c2w[t, :3, 3]
    tracks, jj, tt, uv_o, z_o = _observations(Xt[:40], K, c2w, SlideFitConfig(), rng)
    fun, jac, unpack = _problem(d_true, n, len(tracks), jj, tt, uv_o, z_o, K, c2w, 0.5, 0.2)
    x = np.concatenate([[0.03, -0.02], alpha_true[1:] * 1.1, (Xt[tracks, 0] + rng.normal(0, 0.01, (len(tracks), 3))).ravel()])
    J = jac(x).toarray()
    eps = 1e-6
    Jn = np.stack([(fun(x + e) - fun(x - e)) / (2 * eps) for e in np.eye(len(x)) * eps], 1)
    assert J.shape == Jn.shape and np.abs(Jn).max() > 10
    assert np.abs(J - Jn).max() <= 1e-5 * np.abs(Jn).max(), np.abs(J - Jn).max()
    d, alpha, P = unpack(x)
    assert np.isclose(np.linalg.norm(d), 1.0) and alpha[0] == 0.0 and P.shape == (len(tracks), 3)
