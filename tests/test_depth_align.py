"""Per-frame depth re-alignment removes the monocular-like scale drift and leaves good depth alone;
the later stages read the capture with the same correction (Capture.depth_fix)."""

import json
from dataclasses import replace

import numpy as np
import pytest

from video2sim.capture import load_transforms
from video2sim.depth_align import align_depths, align_if_drifting, fit_scale_shift
from video2sim.errors import UserError
from video2sim.poses import analysed_capture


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


def test_later_stages_read_the_aligned_depth(synth_capture, tmp_path):
    """align_if_drifting's per-frame (scale, shift), applied on read by Capture.depth_fix (the
    optimiser, meshing and the sim check read the capture so, via analysis.json), reproduces the
    depth the initialisation aligned to within 1e-5 relative; a fix for another frame count is
    a one-line error."""
    cap_dir = synth_capture("cupboard", depth="mono", frames=12, width=96, height=72, seed=2)
    cap = load_transforms(cap_dir)
    raw = [cap.depth(i) for i in range(cap.num_frames)]
    aligned, info = align_if_drifting(raw, cap.K, cap.c2w_cv)
    assert info["applied"], info  # the mono model drifts enough to be re-aligned
    out = tmp_path / "analysis"
    out.mkdir()
    (out / "analysis.json").write_text(json.dumps({"preprocess": {"depth_alignment": info}}))
    seen = analysed_capture(cap, out)
    for i in range(cap.num_frames):
        d, a = seen.depth(i), aligned[i]
        assert np.array_equal(d > 0, a > 0)
        np.testing.assert_allclose(d[d > 0], a[a > 0], rtol=1e-5)
    assert not np.allclose(seen.depth(5), raw[5], rtol=1e-3)  # a correction was applied
    assert np.array_equal(replace(seen, depth_fix=None).depth(5), raw[5])
    (out / "analysis.json").write_text(json.dumps({"preprocess": {"depth_alignment": {
        **info, "scale_shift": info["scale_shift"][:-1]}}}))
    with pytest.raises(UserError, match="rerun video2sim analyze"):
        analysed_capture(cap, out)
