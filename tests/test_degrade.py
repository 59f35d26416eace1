"""The depth-degradation models do what video2sim/synth/degrade.py documents."""

import numpy as np

from video2sim.synth.degrade import MonoDepthModel, sensor_depth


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
    yy = np.mgrid[0 : shape[0], 0 : shape[1]][0]
    z = (1.5 + yy / shape[0]).astype(np.float32)  # a slanted plane, 1.5..2.5 m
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
