"""The depth-degradation models do what video2sim/synth/degrade.py documents."""

import numpy as np
import pytest

from video2sim.synth.degrade import MONO_STEPS, MonoDepthModel, sensor_depth


def _slanted_plane(shape):
    yy = np.mgrid[0 : shape[0], 0 : shape[1]][0]
    return (1.5 + yy / shape[0]).astype(np.float32)  # 1.5..2.5 m


def test_sensor_noise_level_and_edge_dropout():
    rng = np.random.default_rng(0)
    z = np.full((120, 160), 2.0, np.float32)
    z[:, 80:] = 3.0  # a step: its edge pixels are dropped
    out = sensor_depth(z, rng)
    flat = out[10:-10, 10:70]
    assert abs(np.std(flat - 2.0) - (0.001 + 0.002 * 2.0)) < 0.0005  # sigma(2 m) = 5 mm
    assert (out[:, 79:81] == 0).all() and (out[:, :78] > 0).all()


def test_mono_model_drifts_per_frame_but_keeps_shape():
    n, shape = 30, (96, 128)
    model = MonoDepthModel(np.random.default_rng(1), n, shape)
    z = _slanted_plane(shape)
    ratios = []
    for i in range(n):
        out = model(z, i)
        r = out / z
        ratios.append(np.median(r))
        assert 0.88 < r.min() and r.max() < 1.12  # bounded by the documented model
    ratios = np.array(ratios)
    assert ratios.std() > 0.003  # per-frame scale drift present
    assert np.abs(np.diff(ratios)).max() < 0.03  # ... and smooth in time
    # low-frequency distortion: within one frame the error varies smoothly, not per pixel only
    err = model(z, 5) / z
    assert np.ptp(err) > 0.02


def test_mono_steps_left_out_keep_the_others_exactly():
    """MonoDepthModel(off=...) leaves steps out without changing the ones left in (same draws)."""
    n, shape = 8, (48, 64)
    z = _slanted_plane(shape)

    def make(off=()):
        return MonoDepthModel(np.random.default_rng(4), n, shape, off)

    exact = make(MONO_STEPS)
    assert np.allclose(exact(z, 3), z, rtol=1e-6)  # every step off: the depth itself
    # noise alone: z (1 + N(0, 0.005)), the same draws whatever else is on
    noise_only = make(("blur", "waves", "drift"))(z, 3) / z - 1
    assert abs(noise_only.std() - 0.005) < 0.0003
    full, no_noise, noise = make(), make(("noise",)), make(("blur", "waves", "drift"))
    for i in range(n):  # frame by frame (the noise stream advances per frame): full = no-noise x the noise alone
        assert np.allclose(full(z, i) / no_noise(z, i), noise(z, i) / z, atol=1e-5)
    # waves alone: a smooth multiplicative disparity error bounded by the three amplitudes (<= 4.5 %)
    w = z / make(("blur", "drift", "noise"))(z, 2) - 1  # = the distortion factor of disparity
    assert 0.005 < np.abs(w).max() <= 0.045 + 1e-6
    assert np.abs(np.diff(w, axis=1)).max() < 0.003  # low frequency: under 0.3 % per pixel at 64 px wide
    with pytest.raises(ValueError, match="unknown mono depth steps"):
        make(("wave",))
