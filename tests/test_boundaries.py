"""Label borders snapped to image edges (video2sim/boundaries.py): a part label that misses its
rim (or spills over it) by 2 px is re-cut to the true edge; nothing beyond the band moves."""

import numpy as np

from video2sim.boundaries import SnapConfig, snap_labels, snap_part
from video2sim.metrics import mask_iou


def _scene(seed=0):
    """A 120x160 image: noisy grey-green background, a noisy orange panel (part 1) and a small
    noisy blue knob (part 2). Returns (image [H, W, 3] uint8, true labels [H, W])."""
    rng = np.random.default_rng(seed)
    h, w = 120, 160
    img = np.empty((h, w, 3), np.float64)
    img[:] = (90, 110, 95)
    truth = np.zeros((h, w), np.int32)
    truth[20:95, 30:110] = 1
    truth[50:62, 120:134] = 2
    img[truth == 1] = (200, 120, 50)
    img[truth == 2] = (40, 60, 200)
    img += rng.normal(0, 12, img.shape)
    return np.clip(img, 0, 255).astype(np.uint8), truth


def test_rim_missed_by_two_pixels_is_recovered():
    """The panel's label is the truth eroded by 2 px on three sides and grown by 2 px on the
    fourth (IoU 0.89); after snapping, IoU >= 0.98. The 10x12 px knob, 1 px short all round, is
    thin for a 3 px band (its core is 24 of 120 px): it is re-cut in a 1 px band, to IoU >= 0.95."""
    img, truth = _scene()
    lab = np.zeros_like(truth)
    lab[22:93, 32:112] = 1  # top/bottom/left 2 px short, right 2 px over
    lab[51:61, 121:133] = 2  # 1 px short all round
    before = mask_iou(lab == 1, truth == 1)
    assert before < 0.92
    out = snap_labels([lab], [img])[0]
    assert mask_iou(out == 1, truth == 1) >= 0.98
    assert mask_iou(out == 2, truth == 2) >= 0.95 > mask_iou(lab == 2, truth == 2)


def test_only_the_band_changes():
    """With band 3 px, a label 6 px short of its edge grows by at most 3 px, and pixels further
    than 3 px from the label's border never change; another part's pixels are never taken."""
    img, truth = _scene(1)
    lab = np.zeros_like(truth)
    lab[26:89, 36:104] = 1  # 6 px short all round
    lab[50:62, 120:134] = 2
    cfg = SnapConfig(band_px=3)
    out = snap_part(lab, 1, img, cfg)
    grown = (out == 1) & (lab != 1)
    ys, xs = np.nonzero(grown)
    assert grown.any()
    assert ys.min() >= 23 and ys.max() <= 91 and xs.min() >= 33 and xs.max() <= 106
    assert np.array_equal(out == 2, lab == 2)
    assert mask_iou(out == 1, truth == 1) > mask_iou(lab == 1, truth == 1)


def test_tiny_or_absent_parts_are_left_alone():
    img, truth = _scene(2)
    lab = np.zeros_like(truth)
    lab[60:63, 60:63] = 1  # 9 px, below min_pixels
    assert np.array_equal(snap_part(lab, 1, img, SnapConfig()), lab)
    assert np.array_equal(snap_part(lab, 3, img, SnapConfig()), lab)


def test_a_thin_part_moves_by_one_pixel_at_most():
    """A thin sliver (a door seen edge-on, 7 px wide) in the colour of its background: in a 3 px
    band GrabCut would re-cut most of it; a thin part is re-cut in a 1 px band, so every pixel
    more than 1 px inside it stays, and it grows by at most 1 px a side."""
    rng = np.random.default_rng(3)
    img = np.clip(rng.normal(120, 25, (120, 160, 3)), 0, 255).astype(np.uint8)
    lab = np.zeros((120, 160), np.int32)
    lab[20:100, 70:77] = 1
    out = snap_part(lab, 1, img, SnapConfig(band_px=3))
    assert (out[21:99, 71:76] == 1).all()
    ys, xs = np.nonzero(out == 1)
    assert ys.min() >= 19 and ys.max() <= 100 and xs.min() >= 69 and xs.max() <= 77


def test_a_wide_part_may_lose_its_spill():
    """A 40x40 px panel whose label also covers a 5 px strip of background beside it (11 % of
    the label): the strip is cut away; only thin parts keep to a 1 px band."""
    rng = np.random.default_rng(4)
    img = np.empty((120, 160, 3))
    img[:] = (90, 110, 95)
    truth = np.zeros((120, 160), np.int32)
    truth[40:80, 60:100] = 1
    img[truth == 1] = (200, 120, 50)
    img = np.clip(img + rng.normal(0, 12, img.shape), 0, 255).astype(np.uint8)
    lab = truth.copy()
    lab[40:80, 100:105] = 1
    assert ((lab == 1) & (truth != 1)).sum() > 0.1 * (lab == 1).sum()
    out = snap_part(lab, 1, img, SnapConfig(band_px=3))
    assert mask_iou(out == 1, truth == 1) >= 0.95 > 0.9 > mask_iou(lab == 1, truth == 1)  # 0.89 -> 0.96
