"""Frame-0 support of a part (segment.frame0_support, analyze._drop_unsupported): its tracks,
carried to frame 0 by its motion, must lie on its frame-0 label, on a synthetic wall 2 m in
front of a pinhole camera."""

from dataclasses import dataclass

import numpy as np
import pytest

from video2sim.analyze import _drop_unsupported
from video2sim.geometry import backproject
from video2sim.segment import SegConfig, frame0_support

W, H = 128, 96
K = np.array([[100.0, 0, W / 2], [0, 100.0, H / 2], [0, 0, 1]])
C2W = np.eye(4)  # OpenCV axes: z forward
DEPTH = np.full((H, W), 2.0, np.float32)  # a wall 2 m away
P0 = backproject(DEPTH, K, C2W)  # [H, W, 3]


def _region(x0, x1):
    m = np.zeros((H, W), bool)
    m[20:70, x0:x1] = True
    return m


LEFT, RIGHT = _region(10, 50), _region(80, 120)  # 1.2 m apart on the wall


def _points(region, n, rng, depth_scale=1.0):
    """n points [n, 3] of the wall inside ``region``, scaled along their rays by depth_scale."""
    P = P0[region]
    return P[rng.choice(len(P), n, replace=False)] * depth_scale + rng.normal(0, 0.005, (n, 3))


@pytest.mark.parametrize("where, scale, expected", [
    ("left", 1.0, 1.0),  # on its label
    ("right", 1.0, 0.0),  # on frame 0's surface, elsewhere
    ("right", 0.75, 1.0),  # before the wall (a lid edge-on at frame 0, its pixels seeing past it): no verdict
    ("right", 1.2, 1.0),  # hidden behind the wall (a drawer's inside): no verdict
])
def test_frame0_support_counts_tracks_on_the_label(where, scale, expected):
    """The share of the tracks on frame 0's surface that lie within 5 cm of the labelled points
    (LEFT): exact here, the points are 1.2 m from the label or within 1 cm of it."""
    rng = np.random.default_rng(0)
    X0 = _points(LEFT if where == "left" else RIGHT, 60, rng, scale)
    X0[:5] = np.nan  # untracked ones are ignored
    assert frame0_support(X0, LEFT, DEPTH, K, C2W, SegConfig()) == pytest.approx(expected, abs=1e-9)


def test_frame0_support_mixed_and_too_few():
    """Half on the label, half elsewhere: 0.5 (+- 1e-9). No verdict (1.0): fewer tracks on the
    surface than min_group_tracks; under a quarter of them on it (20 of 100 elsewhere, 80
    before the wall: 0.0 with the share rule off); a label without depth. No label at all: 0."""
    rng = np.random.default_rng(1)
    cfg = SegConfig()
    X0 = np.concatenate([_points(LEFT, 30, rng), _points(RIGHT, 30, rng)])
    assert frame0_support(X0, LEFT, DEPTH, K, C2W, cfg) == pytest.approx(0.5, abs=1e-9)
    assert frame0_support(X0[: cfg.min_group_tracks - 1], RIGHT, DEPTH, K, C2W, cfg) == 1.0
    few_on = np.concatenate([_points(RIGHT, 20, rng), _points(RIGHT, 80, rng, 0.75)])
    assert frame0_support(few_on, LEFT, DEPTH, K, C2W, cfg) == 1.0
    assert frame0_support(few_on, LEFT, DEPTH, K, C2W, SegConfig(frame0_min_on_share=0.0)) == 0.0
    assert frame0_support(X0, LEFT, np.where(LEFT, 0.0, DEPTH), K, C2W, cfg) == 1.0  # label pixels without depth
    assert frame0_support(X0, np.zeros_like(LEFT), DEPTH, K, C2W, cfg) == 0.0  # no label at all


@dataclass
class _Part:  # the two fields _drop_unsupported and the stub labeller read
    X0: np.ndarray
    region: np.ndarray


class _Motion:
    def transforms(self):
        return np.broadcast_to(np.eye(4), (3, 4, 4))


def test_drop_unsupported_relabels_without_the_part():
    """Part 1's tracks lie on its label, part 2's label lies 1.2 m from its tracks: part 2 is
    dropped, the labels are made again without it (its pixels static), and the kept ids map
    the survivors to their input ids."""
    rng = np.random.default_rng(2)
    found = [_Part(_points(LEFT, 40, rng), LEFT), _Part(_points(LEFT, 40, rng), RIGHT)]
    calls = []

    def label_all(parts, Ms):
        calls.append(len(parts))
        lab = np.zeros((H, W), np.int64)
        for k, p in enumerate(parts, start=1):
            lab[p.region] = k
        return [lab] * 3

    labels = label_all(found, None)
    parts, motions, labels, kept = _drop_unsupported(found, [_Motion(), _Motion()], labels, [DEPTH] * 3, K,
                                                     np.stack([C2W] * 3), SegConfig(), label_all)
    assert kept == [1] and parts == found[:1] and len(motions) == 1
    assert calls == [2, 1]
    assert (labels[0] == 1).sum() == LEFT.sum() and (labels[0][RIGHT] == 0).all()
