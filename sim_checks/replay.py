"""Kinematic replay: every frame's observed joint values set in MuJoCo, the model
rendered from that frame's camera, per-link silhouettes and depth compared with the
capture's part masks and depth.

Per moving link (the link carrying part k's geometry) and frame:
- IoU of the rendered silhouette with ``labels == k``. Rendered pixels where the capture
  saw a surface clearly nearer (``occlusion_tol``) and the mask is not part k are taken as
  occluded by something outside the asset (room, furniture, unmeshed base) and left out of
  both; they are counted in ``occluded_fraction``. Frames where both the mask and the
  render have fewer than ``min_pixels`` are skipped (part out of view).
- median |render - capture| depth on the pixels both call part k, against a bar of
  ``depth_median_max_m`` or, for depth that disagrees with itself across views (monocular
  depth), ``depth_spread_factor`` x that spread x the link's median capture depth.
- for the worst-frame criterion, the IoU with a ``boundary_tol_px`` tolerance: pixels that
  only one side calls part k but that lie within that many pixels of the other side's mask
  count as neither agreement nor error. A door seen edge-on is a sliver a few pixels wide,
  where the one-pixel disagreement between two rasterisations (the simulator's render and
  the label maps) alone halves the plain IoU; the mean criterion keeps the plain IoU.
The base: masks do not separate "object static" from the room, so no IoU is defined;
its depth agreement is the median |render - capture| depth on rendered base pixels that
the mask calls static (occluded pixels, as above, left out).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from sim_checks.config import ReplayConfig
from sim_checks.mj import MjArticulation, compile_mjcf
from sim_checks.observations import AssetInfo, Observations
from sim_checks.render import FrameRenderer
from video2sim.errors import UserError

PALETTE = np.array([[230, 25, 75], [60, 180, 75], [0, 130, 200], [245, 130, 48], [145, 30, 180], [70, 240, 240],
                    [240, 50, 230], [210, 245, 60], [250, 190, 212], [0, 128, 128]], np.uint8)


@dataclass
class LinkTrack:
    name: str
    role: str
    part_id: int | None
    iou: list = field(default_factory=list)  # per frame, None where skipped
    iou_tol: list = field(default_factory=list)  # per frame, with the boundary tolerance
    depth_med: list = field(default_factory=list)  # per frame, None where no pixels
    occluded: list = field(default_factory=list)  # per frame fraction of rendered pixels
    depth_diffs: list = field(default_factory=list)  # pooled |diff| samples (float32 arrays)
    depth_seen: list = field(default_factory=list)  # the capture's depth at those samples (float32 arrays)

    def summary(self, cfg: ReplayConfig, spread: float | None) -> dict:
        """Per-link figures; ``spread``: the capture's depth_spread (None without depth)."""
        ious = [v for v in self.iou if v is not None]
        pooled = np.concatenate(self.depth_diffs) if self.depth_diffs else np.zeros(0)
        seen = float(np.median(np.concatenate(self.depth_seen))) if self.depth_seen else None
        out = {"role": self.role, "part_id": self.part_id}
        if self.role == "part":
            tol = np.array([np.nan if v is None else v for v in self.iou_tol], float)
            worst = int(np.nanargmin(tol)) if ious else None
            out.update({
                "iou_mean": float(np.mean(ious)) if ious else None,
                "iou_min": float(tol[worst]) if ious else None,  # boundary-tolerant, see the module doc
                "worst_frame": worst,
                "iou_min_strict": float(np.min(ious)) if ious else None,
                "iou_tol_per_frame": [None if v is None else round(float(v), 4) for v in self.iou_tol],
                "frames_compared": len(ious),
                "iou_per_frame": [None if v is None else round(float(v), 4) for v in self.iou],
            })
        out.update({
            "depth_median_err_m": float(np.median(pooled)) if len(pooled) else None,
            "depth_p90_err_m": float(np.percentile(pooled, 90)) if len(pooled) else None,
            "depth_pixels": int(len(pooled)),
            "depth_median_m": seen,
            "depth_max_m": depth_bar(cfg, spread, seen),
            "depth_median_err_per_frame_m": [None if v is None else round(float(v), 5) for v in self.depth_med],
            "occluded_fraction_mean": float(np.mean(self.occluded)) if self.occluded else None,
        })
        return out


def depth_bar(cfg: ReplayConfig, spread: float | None, depth_m: float | None) -> float:
    """The largest median depth error a link may have: cfg.depth_median_max_m, or
    cfg.depth_spread_factor x the capture's depth spread (relative) x the link's median
    capture depth depth_m where that is larger."""
    if spread is None or depth_m is None:
        return cfg.depth_median_max_m
    return max(cfg.depth_median_max_m, cfg.depth_spread_factor * spread * depth_m)


class _LazyDepths:
    """A capture's depth maps as a sequence read on access: depth_spread looks at a third
    of the frames, and a long full-resolution capture's depth does not fit in memory at once."""

    def __init__(self, cap):
        self.cap = cap

    def __len__(self) -> int:
        return self.cap.num_frames

    def __getitem__(self, t: int) -> np.ndarray:
        return self.cap.depth(int(t))


def capture_depth_spread(cap) -> float:
    """How much the capture's depth disagrees with itself across views (relative;
    video2sim.depth_align.depth_spread through the capture's poses)."""
    from video2sim.depth_align import depth_spread

    return depth_spread(_LazyDepths(cap), cap.K, cap.c2w_cv)


def tolerant_iou(pred: np.ndarray, gt: np.ndarray, tol_px: int) -> float:
    """IoU of two [H, W] bool masks where pixels claimed by one side only but within
    ``tol_px`` (chessboard distance) of the other side's mask are left out of the union."""
    from scipy import ndimage

    inter = pred & gt
    if tol_px <= 0:
        return float(inter.sum() / max((pred | gt).sum(), 1))
    st = np.ones((2 * tol_px + 1, 2 * tol_px + 1), bool)
    near_gt, near_pred = ndimage.binary_dilation(gt, st), ndimage.binary_dilation(pred, st)
    excused = (pred & ~gt & near_gt) | (gt & ~pred & near_pred)
    return float(inter.sum() / max(((pred | gt) & ~excused).sum(), 1))


def joint_parts(asset: AssetInfo, art: MjArticulation) -> dict[str, int]:
    """Leader joint name -> part id (through the child body's link in asset.json)."""
    out = {}
    for j in art.leaders:
        info = asset.links.get(j.body)
        if info is None or info.get("part_id") is None:
            raise UserError(f"joint {j.name} moves body {j.body!r}, which asset.json maps to no part: "
                            "re-export the asset with `video2sim export`")
        out[j.name] = int(info["part_id"])
    return out


def replay(asset: AssetInfo, obs: Observations, cfg: ReplayConfig, want_video: bool = False) -> dict:
    t0 = time.perf_counter()
    cap = obs.capture
    W, H = cap.width, cap.height
    m = compile_mjcf(asset.mjcf, camera=(W, H))
    art = MjArticulation(m)
    jparts = joint_parts(asset, art)
    body_of = {n: m.body(n).id for n in art.body_names()}
    tracks = []
    for name, info in asset.links.items():
        if name not in body_of:
            raise UserError(f"asset.json names link {name!r}, which model.xml lacks: re-export the asset")
        if info.get("role") in ("part", "base"):
            tracks.append(LinkTrack(name, info["role"], info.get("part_id")))
    renderer = FrameRenderer(m, W, H, cfg.renderer)
    c2w = cap.c2w_cv
    has_depth = obs.has_depth()
    frames, joint_log = [], []
    t_render = 0.0
    try:
        for t in range(obs.num_frames):
            q = {jn: obs.joint_value(pid, art.by_name[jn].type, t) for jn, pid in jparts.items()}
            qq = art.set_config(q)
            joint_log.append({k: round(v, 6) for k, v in qq.items()})
            renderer.set_camera(art.d, c2w[t], cap.K_of(t))
            tr = time.perf_counter()
            depth_r, body, rgb = renderer.render(art.d, rgb=want_video)
            t_render += time.perf_counter() - tr
            labels = obs.labels(t)
            if labels.shape != (H, W):
                raise UserError(f"label map of frame {t} is {labels.shape[1]}x{labels.shape[0]}, the capture "
                                f"{W}x{H}: regenerate the masks / segmentation at the capture's size")
            depth_c = cap.depth(t) if has_depth else None
            valid_c = depth_c > 0 if has_depth else None
            for tk in tracks:
                pred = body == body_of[tk.name]
                gt = labels == tk.part_id if tk.role == "part" else labels == 0
                if has_depth:
                    near = valid_c & (depth_c < depth_r - (cfg.occlusion_tol_m + cfg.occlusion_tol_rel * depth_r))
                    occl = pred & ~gt & near if tk.role == "part" else pred & near
                else:
                    occl = np.zeros_like(pred)
                pe = pred & ~occl
                tk.occluded.append(float(occl.sum() / max(pred.sum(), 1)))
                if tk.role == "part":
                    if pe.sum() < cfg.min_pixels and gt.sum() < cfg.min_pixels:
                        tk.iou.append(None)
                        tk.iou_tol.append(None)
                    else:
                        tk.iou.append(float((pe & gt).sum() / max((pe | gt).sum(), 1)))
                        tk.iou_tol.append(tolerant_iou(pe, gt, cfg.boundary_tol_px))
                both = pe & gt & valid_c if has_depth else None
                if has_depth and both.sum() > 0:
                    diff = np.abs(depth_r[both] - depth_c[both]).astype(np.float32)
                    tk.depth_med.append(float(np.median(diff)))
                    tk.depth_diffs.append(diff)
                    tk.depth_seen.append(depth_c[both].astype(np.float32))
                else:
                    tk.depth_med.append(None)
            if want_video:
                frames.append(compose_frame(cap.image(t), rgb, body, labels, tracks, body_of))
    finally:
        renderer.close()
    spread = capture_depth_spread(cap) if has_depth else None
    return {
        "backend": renderer.backend,
        "gl_error": renderer.gl_error,
        "frames": obs.num_frames,
        "size": [W, H],
        "joint_source": obs.source,
        "joint_parts": jparts,
        "has_depth": has_depth,
        "depth_spread": spread,
        "links": {tk.name: tk.summary(cfg, spread) for tk in tracks},
        "joint_values": joint_log,
        "timing": {"replay_s": time.perf_counter() - t0, "render_s": t_render},
        "_video_frames": frames,
    }


def compose_frame(image, rgb, body, labels, tracks, body_of) -> np.ndarray:
    """video frame | simulator render | overlay (render silhouettes over the frame,
    mask outlines of the parts in white)."""
    H, W = body.shape
    sim = rgb if rgb is not None else np.zeros((H, W, 3), np.uint8)
    over = image.astype(np.float32).copy()
    for i, tk in enumerate(tracks):
        sel = body == body_of[tk.name]
        col = PALETTE[i % len(PALETTE)].astype(np.float32)
        over[sel] = 0.45 * over[sel] + 0.55 * col
    edge = np.zeros((H, W), bool)
    for tk in tracks:
        if tk.role != "part":
            continue
        g = labels == tk.part_id
        e = np.zeros_like(g)
        e[1:, :] |= g[1:, :] != g[:-1, :]
        e[:, 1:] |= g[:, 1:] != g[:, :-1]
        edge |= e
    over[edge] = 255
    return np.concatenate([image, sim, over.astype(np.uint8)], axis=1)
