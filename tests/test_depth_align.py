"""Per-frame depth re-alignment removes the monocular-like scale drift and leaves good depth alone."""

import numpy as np

from video2sim.capture import load_transforms
from video2sim.depth_align import align_depths, fit_scale_shift


def test_scale_shift_fit_is_robust_to_outliers():
    rng = np.random.default_rng(0)
    d = rng.uniform(0.3, 1.0, 2000)
    ref = 1.04 * d - 0.01
    ref[:500] += rng.uniform(0.1, 0.5, 500)  # a moving part: 25 % outliers
    s, b = fit_scale_shift(d, ref)
    assert abs(s - 1.04) < 2e-3 and abs(b + 0.01) < 2e-3


def test_alignment_removes_per_frame_drift(synth_capture):
    kw = dict(frames=20, width=128, height=96, seed=1)
    mono = load_transforms(synth_capture("cupboard", depth="mono", **kw))
    exact = load_transforms(synth_capture("cupboard", depth="exact", **kw))
    assert np.allclose(mono.c2w_cv, exact.c2w_cv)  # same scene, only the depth model differs
    dm = [mono.depth(i) for i in range(20)]
    de = [exact.depth(i) for i in range(20)]

    def ratios(ds):
        return np.array([np.median(d[(d > 0) & (e > 0)] / e[(d > 0) & (e > 0)]) for d, e in zip(ds, de)])

    before = ratios(dm)
    aligned, params = align_depths(dm, mono.K, mono.c2w_cv)
    after = ratios(aligned)
    assert np.std(before) > 0.008  # the mono model drifts
    assert np.std(after) < 0.5 * np.std(before) and np.std(after) < 0.006
    # exact depth needs no correction and is returned unchanged
    same, p2 = align_depths(de, exact.K, exact.c2w_cv)
    assert all(np.array_equal(a, b) for a, b in zip(same, de)) and np.allclose(p2, [1.0, 0.0])
