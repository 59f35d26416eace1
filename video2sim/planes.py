"""Part labels that lie on a static plane the part's motion maps onto itself, given back to
the static scene (not in the paper).

A door turning about a vertical hinge carries a patch of the floor around in the floor's own
plane, and a drawer sliding out carries one along it: the patch's depth agrees with either
hypothesis in every frame, and where its texture is weak or the part itself hides its static
place, so does its colour. The optimised labels of fridge_mono_s1's left door held such a
patch, 559 px of the floor at the image's bottom edge, away from the door (IoU 0.67).

The static region's dominant planes are found in frame 0 (RANSAC, open3d). A plane is
invariant under a part's motion where the part's hinge is along the plane's normal (R) or its
slide lies in the plane (T); an RT part moves off every plane. Per frame, the part's pixels
whose observed point lies on such a plane (within ``abs_tol`` + ``rel_tol`` x depth) form
connected components; a component that touches the plane's static pixels and is no thin strip
(erosion by ``thin_px`` keeps ``min_core`` of it) becomes static. Thin strips are kept: along
a door's bottom edge, 2-3 cm above the floor, mono-like depth cannot tell door from floor
(door_mono_s1: 87 px of the door). A part that mostly lies on such a plane (a slider on the
panel it slides over, ``max_share``) is left alone."""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from video2sim.geometry import backproject


@dataclass
class PlaneConfig:
    ransac_dist: float = 0.02  # m, plane inliers (RANSAC)
    max_planes: int = 3
    min_inlier_share: float = 0.1  # a plane holds at least this share of frame 0's static points
    max_points: int = 40000  # static points given to RANSAC (evenly subsampled)
    abs_tol: float = 0.01  # m: a part pixel on a plane ...
    rel_tol: float = 0.01  # ... within abs_tol + rel_tol x depth of it
    max_angle_deg: float = 8.0  # invariance: hinge within this of the normal, slide within this of the plane
    max_share: float = 0.5  # a part with more of its pixels on the plane is left alone
    thin_px: int = 2  # erosion radius of the thinness test
    min_core: float = 0.3  # a component keeping less than this after the erosion is a thin strip: kept


def static_planes(points: np.ndarray, cfg: PlaneConfig) -> list[np.ndarray]:
    """Dominant planes [4] (unit normal n, offset c: n . x + c = 0) of static points [M, 3],
    largest first, each holding at least cfg.min_inlier_share of the points."""
    import open3d as o3d

    pts = points[:: max(1, len(points) // cfg.max_points)]
    if len(pts) < 3:
        return []
    o3d.utility.random.seed(0)
    rest = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(pts.astype(np.float64)))
    planes = []
    for _ in range(cfg.max_planes):
        if len(rest.points) < max(3, cfg.min_inlier_share * len(pts)):
            break
        model, inliers = rest.segment_plane(cfg.ransac_dist, 3, 200)
        if len(inliers) < cfg.min_inlier_share * len(pts):
            break
        p = np.asarray(model, np.float64)
        planes.append(p / np.linalg.norm(p[:3]))
        rest = rest.select_by_index(inliers, invert=True)
    return planes


def invariant(normal: np.ndarray, motion_type: str, direction: np.ndarray, max_angle_deg: float) -> bool:
    """Whether a part's motion (type, unit axis / slide direction [3]) maps the plane of unit
    ``normal`` [3] onto itself: a turn about the normal, a slide within the plane."""
    c = abs(float(normal @ direction)) / max(float(np.linalg.norm(direction)), 1e-12)
    if motion_type == "R":
        return c >= np.cos(np.radians(max_angle_deg))
    if motion_type == "T":
        return c <= np.sin(np.radians(max_angle_deg))
    return False


def off_plane_labels(labels: np.ndarray, depth: np.ndarray, K: np.ndarray, c2w: np.ndarray, parts: list,
                     planes: list, cfg: PlaneConfig) -> tuple[np.ndarray, dict]:
    """labels [H, W] (0 static, k = parts[k-1], a PartMotion) with the part pixels on an invariant
    static plane given back to static (module doc); depth [H, W] (0 invalid), K [3, 3], c2w [4, 4]
    (OpenCV). Returns (new labels, {part id: pixels given back})."""
    out = labels.copy()
    valid = depth > 0
    X = backproject(depth, K, c2w)  # [H, W, 3]
    tol = cfg.abs_tol + cfg.rel_tol * depth
    core_ker = np.ones((2 * cfg.thin_px + 1,) * 2, np.uint8)
    dropped = {}
    for pl in planes:
        on_plane = valid & (np.abs(X @ pl[:3] + pl[3]) < tol)  # [H, W]
        near_static = cv2.dilate(((labels == 0) & on_plane).astype(np.uint8), np.ones((3, 3), np.uint8)) > 0
        for k, pm in enumerate(parts, start=1):
            if pm.motion_type is None or not invariant(pl[:3], pm.motion_type, np.asarray(pm.direction), cfg.max_angle_deg):
                continue
            mine = labels == k
            on = mine & on_plane
            if not on.any() or on.sum() > cfg.max_share * mine.sum():
                continue
            n, comp = cv2.connectedComponents(on.astype(np.uint8), connectivity=8)
            for c in range(1, n):
                cm = comp == c
                if not (cm & near_static).any():
                    continue
                if (cv2.erode(cm.astype(np.uint8), core_ker) > 0).sum() < cfg.min_core * cm.sum():
                    continue  # a thin strip along the part's border
                out[cm] = 0
                dropped[k] = dropped.get(k, 0) + int(cm.sum())
    return out, dropped


def clean_labels(cap, labels: list, parts: list, cfg: PlaneConfig | None = None) -> tuple[list, dict]:
    """off_plane_labels on every frame's label map [H, W] of a Capture, with the static planes of
    frame 0 (static_planes over its static pixels' points). Returns (label maps, {"planes":
    count, "dropped": {part id: pixels given back, all frames}})."""
    cfg = cfg or PlaneConfig()
    c2w = cap.c2w_cv
    d0 = cap.depth(0)
    X0 = backproject(d0, cap.K_of(0), c2w[0])
    planes = static_planes(X0[(labels[0] == 0) & (d0 > 0)], cfg)
    total: dict = {}
    out = []
    for i, lab in enumerate(labels):
        if not planes or not (lab > 0).any():
            out.append(lab)
            continue
        new, dropped = off_plane_labels(lab, d0 if i == 0 else cap.depth(i), cap.K_of(i), c2w[i], parts, planes, cfg)
        for k, v in dropped.items():
            total[str(k)] = total.get(str(k), 0) + v
        out.append(new)
    return out, {"planes": len(planes), "dropped": total}
