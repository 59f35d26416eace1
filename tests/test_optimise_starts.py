"""The hinge's second start along its face's edge (video2sim.optimise.starts) on a tiny
synthetic door with exact depth and ground-truth masks (optimise.testing.gt_state)."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from video2sim.capture import load_transforms
from video2sim.metrics import axis_angle_deg
from video2sim.optimise import preset
from video2sim.optimise import starts as S
from video2sim.optimise.gaussians import load_frames
from video2sim.optimise.testing import gt_state, perturb_direction

DOOR = dict(frames=16, width=128, height=96, depth="exact")


def _door(synth_capture, deg: float):
    cap = load_transforms(synth_capture("door", **DOOR))
    parts, labels, tracks, gt = gt_state(cap, deg, 0.0, seed=1)
    return load_frames(cap, labels, 1), parts, tracks, np.asarray(gt[0]["axis_direction"], float)


def test_the_edge_direction_is_the_hinge_and_only_tried_when_it_differs(synth_capture):
    """The door's axis tilted 12 deg: the principal direction of its face nearest the axis is
    the hinge to within 1 deg (exact depth; measured 0.15). Tilted 1 deg (under start_min_deg 3)
    or 40 deg (over start_max_deg 25), no edge start."""
    frames, parts, _, true_d = _door(synth_capture, 12.0)
    assert axis_angle_deg(parts[0].direction, true_d) == pytest.approx(12.0, abs=1e-6)
    got = S.edge_directions(frames, parts, 25.0, 3.0)
    assert list(got) == [1]
    assert axis_angle_deg(got[1], true_d) < 1.0
    assert got[1] @ parts[0].direction > 0  # turned to agree with the axis (the joint values keep their sign)
    for deg in (1.0, 40.0):
        far = [replace(parts[0], direction=perturb_direction(true_d, deg, np.random.default_rng(0)))]
        assert S.edge_directions(frames, far, 25.0, 3.0) == {}


def test_screening_keeps_the_start_that_renders_the_part_better(synth_capture, monkeypatch):
    """From 12 deg off, the short run from the edge start renders the door's pixels with a lower
    error than the one from the tilted axis (measured 0.0222 vs 0.0275), so the edge start is
    taken. Started from the true axis with an edge candidate 10 deg off (a face whose long side
    is not the hinge), the true axis is kept (0.0222 from it vs 0.0260 from the candidate)."""
    frames, parts, tracks, true_d = _door(synth_capture, 12.0)
    cfg = preset("fast", downscale=1, start_iterations=150)
    out, info = S.screen_starts(frames, parts, tracks, cfg, frozenset(), frozenset())
    assert info["1"]["taken"] and info["1"]["error_edge"] < 0.98 * info["1"]["error_init"], info
    assert axis_angle_deg(out[0].direction, true_d) < 1.0
    assert out[0].point is parts[0].point and out[0].phi is parts[0].phi  # only the direction changes

    frames, parts, tracks, true_d = _door(synth_capture, 0.0)
    wrong = perturb_direction(true_d, 10.0, np.random.default_rng(3))
    monkeypatch.setattr(S, "edge_directions", lambda *a, **k: {1: wrong})
    out, info = S.screen_starts(frames, parts, tracks, cfg, frozenset(), frozenset())
    assert not info["1"]["taken"] and info["1"]["error_edge"] > info["1"]["error_init"], info
    assert axis_angle_deg(out[0].direction, true_d) < 1e-9


def test_monocular_like_depth_screens_starts_the_paper_preset_does_not():
    from video2sim.optimise.config import for_depth

    fast = preset("fast")
    assert not fast.screen_starts and for_depth(fast, 0.05).screen_starts and not for_depth(fast, 0.001).screen_starts
    assert not for_depth(preset("paper"), 0.05).screen_starts


def test_rendered_frames_keep_the_input_part_ids(synth_capture):
    """The labels a short run renders (the edges' source) are in the input's part ids: the door,
    id 1, renders over its true mask at IoU >= 0.9 in every frame, and where the init labels
    are shifted ids (the door as 2, nothing as 1), the door comes back as 2."""
    from video2sim.optimise.train import optimise

    frames, parts, tracks, _ = _door(synth_capture, 0.0)
    cfg = preset("fast", downscale=1, iterations=60)
    res = optimise(frames, parts, tracks, cfg, False, judge=False)
    for f, r in zip(frames, S.rendered_frames(res, frames)):
        a, b = f.labels == 1, r.labels == 1
        assert (a & b).sum() / (a | b).sum() >= 0.9
    res.kept = [2]
    assert set(np.unique(S.rendered_frames(res, frames)[0].labels)) == {0, 2}
