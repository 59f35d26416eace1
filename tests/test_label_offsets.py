"""benchmarks/label_offsets.py: the shift that lays a predicted label back onto its part."""

import importlib.util
from pathlib import Path

import numpy as np

_spec = importlib.util.spec_from_file_location("label_offsets", Path(__file__).resolve().parents[1] / "benchmarks" / "label_offsets.py")
label_offsets = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(label_offsets)


def test_best_shift_undoes_a_whole_pixel_offset():
    """A 20 x 30 px rectangle predicted 2 px right and 1 px up of the truth (IoU 532 / 668 = 0.80): the best
    shift is (-2, +1) px and lays it back exactly (IoU 1). An unshifted label keeps (0, 0)."""
    gt = np.zeros((60, 80), bool)
    gt[20:40, 30:60] = True
    pred = np.roll(np.roll(gt, 2, axis=1), -1, axis=0)
    iou0 = (gt & pred).sum() / (gt | pred).sum()
    assert abs(iou0 - 532 / 668) < 1e-9  # 19 x 28 px overlap of two 600 px labels
    iou, dx, dy = label_offsets.best_shift(gt, pred, 3.0, 0.5)
    assert (dx, dy) == (-2.0, 1.0) and iou == 1.0
    assert label_offsets.best_shift(gt, gt, 3.0, 0.5) == (1.0, 0.0, 0.0)
