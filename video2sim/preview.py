"""Contact sheets of a capture: frames, label-map overlays and depth, for a quick look
(the demo writes one; tests and humans use it to inspect synthetic scenes)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from PIL import Image

from video2sim.capture import Capture

PALETTE = np.array([[0, 0, 0], [230, 25, 75], [60, 180, 75], [0, 130, 200], [245, 130, 48], [145, 30, 180],
                    [70, 240, 240], [240, 50, 230], [210, 245, 60], [250, 190, 190], [0, 128, 128]], np.uint8)


def overlay(rgb: np.ndarray, labels: np.ndarray, alpha: float = 0.5) -> np.ndarray:
    """Tint each labelled pixel (label > 0) with its part colour."""
    col = PALETTE[np.clip(labels, 0, len(PALETTE) - 1)]
    m = (labels > 0)[..., None]
    return np.where(m, (1 - alpha) * rgb + alpha * col, rgb).astype(np.uint8)


def depth_to_rgb(depth: np.ndarray) -> np.ndarray:
    valid = depth > 0
    if not valid.any():
        return np.zeros(depth.shape + (3,), np.uint8)
    lo, hi = np.percentile(depth[valid], [2, 98])
    t = np.clip((depth - lo) / max(hi - lo, 1e-6), 0, 1)
    img = np.stack([255 * (1 - t), 255 * (1 - np.abs(2 * t - 1)), 255 * t], -1)
    img[~valid] = 0
    return img.astype(np.uint8)


def contact_sheet(cap: Capture, path: str | Path, n_cols: int = 4, labels_fn=None) -> Path:
    """Rows: RGB, RGB + labels, depth, for ``n_cols`` frames spread over the video.
    ``labels_fn(i)`` gives the label map of frame i (default: the ground-truth masks)."""
    labels_fn = labels_fn or cap.gt_mask
    idx = np.linspace(0, cap.num_frames - 1, n_cols).round().astype(int)
    rows = [[], [], []]
    for i in idx:
        rgb = cap.image(i)
        rows[0].append(rgb)
        rows[1].append(overlay(rgb, labels_fn(i)))
        rows[2].append(depth_to_rgb(cap.depth(i)))
    sheet = np.concatenate([np.concatenate(r, axis=1) for r in rows], axis=0)
    path = Path(path)
    Image.fromarray(sheet).save(path)
    return path
