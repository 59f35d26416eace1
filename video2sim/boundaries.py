"""Part label boundaries snapped to the image's edges (GrabCut in a thin band).

The depth-and-motion tests of segment.py decide a part's interior well but lose its rim:
sensor depth is dropped on depth discontinuities, pixels there mix two surfaces, and a
point 1-3 px from a hinge or a drawer's slot is explained by either hypothesis. Those rims
were most of the lost IoU (door_sensor_s0: 293 of 345 missed pixels within 2.5 px of the
border). Each part is re-cut by OpenCV's GrabCut, which fits colour models to the part and
its surroundings and cuts along image edges; it may only move pixels within ``band_px`` of
the label's border: inside that band the old label is only a prior ("probably part" /
"probably not"), the rest is fixed, and other parts' pixels are fixed background. A thin
part (its core, eroded by the band, under ``thin_core`` of it) is re-cut in a band of
``thin_band_px`` only: seen edge-on, a door is a few pixels wide and a 3 px band leaves
GrabCut almost no certain core; it cut the shipped sample's door from IoU 0.56 to 0.15 in its
worst frame and grew it by 3 px a side in others (its replay check then failed). In a 1 px
band that frame goes 0.56 -> 0.69 and a laptop lid nearly closed at frame 0 0.69 -> 0.85.
A wide part may change more (a drawer's label spilling onto the cabinet: drawer_sensor_s0
drawer_2 0.73 -> 0.93)."""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np


@dataclass
class SnapConfig:
    band_px: int = 3  # pixels either side of a label's border that may change (at the image's resolution)
    iterations: int = 3  # GrabCut iterations
    margin_px: int = 10  # context around the band given to GrabCut's colour models
    min_pixels: int = 20  # parts smaller than this are left as they are
    thin_core: float = 0.5  # thin: the part's core (eroded by band_px) holds less than this fraction of it
    thin_band_px: int = 1  # ... and is re-cut in this narrower band


def snap_part(labels: np.ndarray, k: int, image: np.ndarray, cfg: SnapConfig) -> np.ndarray:
    """labels [H, W] int with part k re-cut along the edges of image [H, W, 3] RGB uint8 inside
    a band of cfg.band_px around its border (a new array; other labels untouched)."""
    m = (labels == k).astype(np.uint8)
    if int(m.sum()) < cfg.min_pixels:
        return labels
    ker = np.ones((2 * cfg.band_px + 1,) * 2, np.uint8)
    inner = cv2.erode(m, ker)
    if inner.sum() < cfg.thin_core * m.sum():  # thin (an edge-on door): a 3 px band would re-cut most of it
        ker = np.ones((2 * cfg.thin_band_px + 1,) * 2, np.uint8)
        inner = cv2.erode(m, ker)
    outer = cv2.dilate(m, ker)
    gc = np.full(m.shape, cv2.GC_BGD, np.uint8)
    gc[outer > 0] = cv2.GC_PR_BGD
    gc[m > 0] = cv2.GC_PR_FGD
    gc[inner > 0] = cv2.GC_FGD
    gc[(labels > 0) & (labels != k)] = cv2.GC_BGD
    if not (gc == cv2.GC_FGD).any():
        return labels  # thinner than the band: nothing certain to grow the colour model from
    ys, xs = np.nonzero(outer)
    h, w = m.shape
    y0, y1 = max(ys.min() - cfg.margin_px, 0), min(ys.max() + cfg.margin_px + 1, h)
    x0, x1 = max(xs.min() - cfg.margin_px, 0), min(xs.max() + cfg.margin_px + 1, w)
    sub = gc[y0:y1, x0:x1].copy()
    if not (sub == cv2.GC_BGD).any() and not (sub == cv2.GC_PR_BGD).any():
        return labels
    bgd, fgd = np.zeros((1, 65)), np.zeros((1, 65))
    bgr = np.ascontiguousarray(image[y0:y1, x0:x1, ::-1])
    cv2.setRNGSeed(0)  # GrabCut's k-means draws from OpenCV's global RNG: same input, same cut, whatever ran before
    cv2.grabCut(bgr, sub, None, bgd, fgd, cfg.iterations, cv2.GC_INIT_WITH_MASK)
    part = np.isin(sub, (cv2.GC_FGD, cv2.GC_PR_FGD))  # [h', w'] bool
    band = outer[y0:y1, x0:x1] > 0
    out = labels.copy()
    win = out[y0:y1, x0:x1]
    win[band & part & (win == 0)] = k
    win[band & ~part & (win == k)] = 0
    return out


def snap_labels(labels: list, images: list, cfg: SnapConfig | None = None) -> list:
    """Every frame's label map [H, W] with each part's border snapped to that frame's image
    edges (snap_part); parts are re-cut one after another, largest first."""
    cfg = cfg or SnapConfig()
    out = []
    for lab, im in zip(labels, images):
        ids, counts = np.unique(lab[lab > 0], return_counts=True)
        for k in ids[np.argsort(-counts)]:
            lab = snap_part(lab, int(k), im, cfg)
        out.append(lab)
    return out
