"""`video2sim analyze --init-only`: preprocessing, segmentation and motion-axis
initialisation (paper Sec. 4.2-4.3, "Ours (w/o optim)"), written as DESIGN.md's analysis."""

from __future__ import annotations

import json
import time
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np
from tqdm import tqdm

from video2sim.atomic import write_atomically
from video2sim.capture import Capture, write_label_map
from video2sim.depth_align import MONO_LIKE_SPREAD, depth_spread
from video2sim.errors import UserError
from video2sim.flow import make_flow
from video2sim.geometry import GL_TO_CV
from video2sim.hinges import HingeConfig, check_hinges
from video2sim.initialise import (
    AxisConfig,
    PartMotion,
    detect_parts,
    mask_points,
    refit_dense,
)
from video2sim.screw import apply
from video2sim.segment import (
    SegConfig,
    frame0_support,
    frame_labels,
    grow_labels,
    label_frames,
    prune_parts,
    texture_image,
)
from video2sim.parallel import ParallelConfig, share_slide_directions
from video2sim.slide_fit import SlideFitConfig, fit_slide
from video2sim.small_parts import SmallPartConfig, find_small_parts


@dataclass
class InitConfig:
    track_stride: int = 2
    align_depth: bool = True  # re-align each frame's depth to the others (video2sim/depth_align.py)
    seg: SegConfig = field(default_factory=SegConfig)
    axis: AxisConfig = field(default_factory=AxisConfig)
    small: SmallPartConfig = field(default_factory=SmallPartConfig)  # the small-part path (video2sim/small_parts.py)
    slide: SlideFitConfig = field(default_factory=SlideFitConfig)  # T directions from the tracks' pixels (slide_fit.py)
    hinges: HingeConfig = field(default_factory=HingeConfig)  # turning parts tested against their label's edges (hinges.py)
    parallel: ParallelConfig = field(default_factory=ParallelConfig)  # parallel slides share a direction (parallel.py),
    # the last step of `analyze` (init-only or full)
    flow_model: str | None = None
    # camera poses (video2sim/poses.py): estimated when the capture has none or when asked; then
    # pose_rounds - 1 re-estimations with the found moving parts (dilated) masked out, each
    # followed by the whole analysis again
    estimate_poses: bool = False
    pose_method: str = "auto"  # icp (RGB-D frame-to-model ICP), pnp (SIFT + PnP on depth), auto
    # 2: on the 9 sensor bench scenes the masked round took the worst frame 2.76 -> 0.89 cm (mean
    # 0.47 -> 0.18 cm) and TA 0.947 -> 1.0, AE 1.79 -> 1.58 deg; swivel chair got worse (AE 1.2 -> 6.2)
    pose_rounds: int = 2
    pose_mask_dilate_px: int = 4


@dataclass
class InitResult:
    parts: list[PartMotion]
    labels: list[np.ndarray]  # [N] label maps [H, W], 0 static, k = parts[k-1]
    timing: dict
    tracks: dict  # per part id: X0 [M, 3], Xt [M, N, 3] (NaN = invalid) correspondences
    preprocess: dict = field(default_factory=dict)  # e.g. the depth re-alignment summary
    c2w_cv: np.ndarray | None = None  # [N, 4, 4] the camera-to-world poses (OpenCV axes) the analysis used
    poses: dict = field(default_factory=dict)  # where they came from: analysis.json's "poses" block


def _progress(it, desc, enable=True, **kw):
    return tqdm(it, desc=desc, disable=not enable, leave=False, **kw)


def _analyse(cap: Capture, cfg: InitConfig, c2w: np.ndarray, progress: bool = True) -> InitResult:
    """Detection, dense labels and axes on the camera poses c2w [N, 4, 4] (OpenCV axes)."""
    t0 = time.perf_counter()
    n = cap.num_frames
    if n < 3:
        raise UserError(f"{cap.root} has {n} frames: a motion analysis needs at least 3")
    images = [cap.image(i) for i in _progress(range(n), "load frames", progress)]
    depths = [cap.depth(i) for i in range(n)]
    for i, d in enumerate(depths):
        if (d > 0).mean() < 0.05:
            raise UserError(f"frame {i} has almost no valid depth ({(d > 0).mean():.1%}): check the depth files")
    align = {"applied": False}
    if cfg.align_depth:  # per-frame scale/shift drift (monocular-like depth) breaks every threshold
        from video2sim.depth_align import align_if_drifting

        depths, align = align_if_drifting(depths, cap.K, c2w)
    flow = make_flow(cfg.flow_model)
    fw, bw = [], []
    for i in _progress(range(n - 1), "optical flow", progress):
        fw.append(flow(images[i], images[i + 1]))
        bw.append(flow(images[i + 1], images[i]))
    t_pre = time.perf_counter()

    # tracks from frame 0 (and from the last frame, in the reversed video), re-anchored to the
    # seed frame's appearance; where they die, parts are followed along their axes by depth
    from video2sim.icp import frame_cloud

    clouds = [frame_cloud(d, cap.K, c2w[i]) for i, d in enumerate(depths)]
    spread = depth_spread(depths, cap.K, c2w)
    found = detect_parts(images, depths, fw, bw, cap.K, c2w, clouds, detection_config(cfg, spread))
    found += find_small_parts(images, depths, fw, bw, cap.K, c2w, clouds, found, cfg)  # small handles (DESIGN.md)
    t_init = time.perf_counter()

    # dense labels: frame 0 near the parts' tracks (false parts pruned), the axes refitted to
    # every frame's depth from the labelled surface, then every frame
    textures = [texture_image(im) for im in images]
    found, labs = prune_parts(found, depths, cap.K, c2w, cfg.seg, textures)
    motions = [refit_dense(f.motion, *mask_points(clouds[f.ref], c2w[f.ref], labs[f.ref] == k), f.ref, clouds, cap.K, c2w)
               for k, f in enumerate(found, start=1)]
    Ms = [pm.transforms() for pm in motions]

    def label_all(found, Ms):  # frame 0 near the parts' tracks, grown, then every frame
        X0s = [f.X0 for f in found]
        lab0 = frame_labels(0, X0s, Ms, depths, cap.K, c2w, cfg.seg, textures)
        lab0 = grow_labels(lab0, X0s, Ms, depths, cap.K, c2w, cfg.seg, textures)
        return label_frames(lab0, X0s, Ms, depths, cap.K, c2w, cfg.seg, lambda it: _progress(it, "segmentation", progress),
                            images)

    labels = label_all(found, Ms)
    hinge_info = {}
    if cfg.hinges.enabled:  # a door whose tracks slid: its label's edges as hinges (hinges.py)
        motions, hinge_info = check_hinges(motions, labels, clouds, cap.K, c2w, cfg.hinges, cfg.axis.phi_min,
                                           lambda it: _progress(it, "edge hinges", progress))
        if any(v["replaced"] for v in hinge_info.values()):  # the labels followed the old motion: redo them
            Ms = [pm.transforms() for pm in motions]
            for k, f in enumerate(found):  # a reversed-pass part's points were carried to frame 0 by the old motion
                if hinge_info.get(str(k + 1), {}).get("replaced") and f.ref != 0:
                    found[k] = replace(f, motion=motions[k], X0=apply(np.linalg.inv(Ms[k][f.ref]), f.Xt[:, f.ref]))
            labels = label_all(found, Ms)
    n_labelled = len(found)
    found, motions, labels, kept = _drop_unsupported(found, motions, labels, depths, cap.K, c2w, cfg.seg, label_all)
    hinge_info = {str(new): hinge_info[str(old)] for new, old in enumerate(kept, start=1) if str(old) in hinge_info}
    # after the labels: they test each frame's depth, and the slides fitted to the pixels no longer agree with
    # monocular depth there (drawer_mono_s1 with the labels from them: 2 of 5 drawers lost, IoU 0.87 -> 0.29)
    slides = _fit_slides(found, motions, depths, cap.K, c2w, cfg.slide, spread)
    t_seg = time.perf_counter()
    track_out = {k: {"X0": f.X0, "Xt": f.Xt} for k, f in enumerate(found, start=1)}
    timing = {"preprocess_s": t_pre - t0, "init_s": t_init - t_pre, "segmentation_s": t_seg - t_init,
              "total_s": t_seg - t0}
    pre = {"depth_alignment": align, "depth_spread": spread, "slide_fit": slides, "edge_hinges": hinge_info,
           "frame0_support_dropped": n_labelled - len(kept)}
    return InitResult(motions, labels, timing, track_out, pre, np.asarray(c2w))


def detection_config(cfg: InitConfig, spread: float) -> InitConfig:
    """The config detect_parts runs with under depth whose cross-view spread is ``spread``
    (depth_align.depth_spread): from depth_align.MONO_LIKE_SPREAD on (monocular-like) the
    grouping does not cut groups by their tracks' timing (SegConfig.split_by_timing)."""
    return cfg if spread < MONO_LIKE_SPREAD else replace(cfg, seg=replace(cfg.seg, split_by_timing=False))


def _drop_unsupported(found: list, motions: list, labels: list, depths, K, c2w, cfg: SegConfig, label_all):
    """Drop, one at a time (the least supported first, then every frame labelled again), the parts
    whose final frame-0 label is not where their motion carries their tracks
    (segment.frame0_support < cfg.min_frame0_support): a part of the reversed video whose motion
    joins its tracks to some other surface (fridge_mono_s1: a T "part" labelled on the carcass
    side, whose 131 tracks, carried back, all lie on frame 0's surface and none within 5 cm of
    its label). Returns (found, motions, labels, the kept parts' 1-based ids in the input)."""
    kept = list(range(1, len(found) + 1))
    while found:
        at0 = [frame0_support(f.X0, labels[0] == k, depths[0], K, c2w[0], cfg) for k, f in enumerate(found, start=1)]
        worst = int(np.argmin(at0))
        if at0[worst] >= cfg.min_frame0_support:
            break
        found, motions, kept = (x[:worst] + x[worst + 1:] for x in (found, motions, kept))
        labels = label_all(found, [pm.transforms() for pm in motions]) if found else [np.zeros_like(lab) for lab in labels]
    return found, motions, labels, kept


def _fit_slides(found, motions: list, depths, K, c2w, cfg: SlideFitConfig, spread: float) -> dict:
    """Under depth that disagrees with itself across views (``spread``, depth_align.depth_spread,
    >= cfg.min_spread: monocular-like) each T part's direction and slide values re-fitted to
    its tracks' pixels (slide_fit.py), in ``motions`` in place. Returns {part id: fit info}."""
    out = {}
    if spread >= cfg.min_spread:
        for k, (f, pm) in enumerate(zip(found, motions), start=1):
            if pm.motion_type == "T":
                motions[k - 1], out[str(k)] = fit_slide(pm, f.Xt, K, c2w, cfg)
    return out


def run_init(cap: Capture, cfg: InitConfig, progress: bool = True) -> InitResult:
    """The analysis on the capture's poses, or on estimated ones (the last of :func:`init_rounds`)."""
    if cap.c2w_cv is not None and not cfg.estimate_poses:
        res = _analyse(cap, cfg, cap.c2w_cv, progress)
        res.poses = {"source": "capture"}
        return res
    res = None
    for _, _, res in init_rounds(cap, cfg, progress):
        pass
    return res


def moving_masks(labels: list[np.ndarray], dilate_px: int) -> list[np.ndarray]:
    """Per frame bool [H, W]: the labelled moving parts (label > 0), dilated by ``dilate_px``."""
    import cv2

    if dilate_px <= 0:
        return [lab > 0 for lab in labels]
    ker = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * dilate_px + 1, 2 * dilate_px + 1))
    return [cv2.dilate((lab > 0).astype(np.uint8), ker) > 0 for lab in labels]


def init_rounds(cap: Capture, cfg: InitConfig, progress: bool = True):
    """Estimated poses and the analysis on them, round by round: yields (round, PoseResult,
    InitResult). Round 1 estimates without masks; each later round masks out the previous round's
    moving parts (dilated by cfg.pose_mask_dilate_px) and re-estimates. The world frame is the
    capture's frame-0 pose when it has poses, else frame 0's camera turned z up
    (video2sim.poses.DEFAULT_C2W0). Each InitResult's timing covers every round so far."""
    from video2sim.poses import capture_pose_method, estimate_capture_poses

    if cfg.pose_rounds < 1:
        raise UserError(f"pose_rounds is {cfg.pose_rounds}: estimate the poses at least once (1 = no re-estimation)")
    n = cap.num_frames
    if n < 3:
        raise UserError(f"{cap.root} has {n} frames: a motion analysis needs at least 3")
    method = capture_pose_method(cap, cfg.pose_method)
    given = cap.c2w_cv
    c2w0 = None if given is None else given[0]
    t0 = time.perf_counter()
    poses_s, masks, history = 0.0, None, []
    for r in range(1, cfg.pose_rounds + 1):
        t = time.perf_counter()
        est = estimate_capture_poses(cap, masks, method, c2w0,
                                     lambda it: _progress(it, f"camera poses ({r}/{cfg.pose_rounds})", progress))
        est_s = time.perf_counter() - t
        poses_s += est_s
        res = _analyse(cap, cfg, est.c2w_cv, progress)
        history.append({"round": r, "masked": masks is not None, "poses_s": round(est_s, 3),
                        "analysis_s": round(res.timing["total_s"], 3), "parts": len(res.parts),
                        "fitness_min": round(float(est.fitness.min()), 4), "keyframes": len(est.keyframes)})
        res.timing = {**res.timing, "poses_s": poses_s, "total_s": time.perf_counter() - t0}
        res.poses = {"source": "estimated", "method": method, "rounds": r,
                     "world": "the capture's frame-0 pose" if given is not None else
                              "frame 0's camera turned z up (video2sim.poses.DEFAULT_C2W0)",
                     "mask_dilate_px": cfg.pose_mask_dilate_px, "history": list(history),
                     "transform_matrix": (est.c2w_cv @ GL_TO_CV).tolist()}
        yield r, est, res
        if not res.parts:  # nothing to mask out: another round would repeat this one
            break
        masks = moving_masks(res.labels, cfg.pose_mask_dilate_px)


def analyze_init_only(cap: Capture, cfg: InitConfig, progress: bool = True) -> InitResult:
    """`analyze --init-only`: :func:`run_init`, then its last step (parallel slides share one
    direction, preprocess.parallel_slides), as the full analysis ends with it after the
    optimisation (optimise.pipeline.share_slides). Raises UserError when no part moves."""
    res = run_init(cap, cfg, progress)
    if not res.parts:
        raise UserError("no moving part found: open the part further, or check depth and poses")
    res.parts, res.preprocess["parallel_slides"] = share_parallel_slides(res.parts, res.labels[0], cfg.parallel)
    return res


def label_pixels(labels0: np.ndarray, n: int) -> list[float]:
    """Each part's frame-0 label pixels (labels0 [H, W], part k = label k, k = 1..n): the weight of
    its direction where parallel parts share one (parallel.py)."""
    return [float((labels0 == k).sum()) for k in range(1, n + 1)]


def share_parallel_slides(parts: list, labels0: np.ndarray, cfg: ParallelConfig) -> tuple[list, dict]:
    """parallel.share_slide_directions with each part's frame-0 label pixels (labels0 [H, W],
    part k = parts[k-1]) as its weight."""
    return share_slide_directions(parts, label_pixels(labels0, len(parts)), cfg)


def write_analysis(res: InitResult, out: Path, extra_timing: dict | None = None, capture: Path | None = None) -> None:
    """analysis.json + segmentation/ + init/tracks.npz into ``out``, atomically."""

    def fill(tmp: Path) -> None:
        (tmp / "segmentation").mkdir()
        for i, lab in enumerate(res.labels):
            write_label_map(tmp / "segmentation" / f"{i:05d}.png", lab)
        parts = [pm.as_json(k, int((res.labels[0] == k).sum())) for k, pm in enumerate(res.parts, start=1)]
        timing = {**res.timing, **(extra_timing or {})}
        doc = {"version": 1, "frame": "world", "units": {"length": "m", "angle": "rad"}, "parts": parts,
               "init": {"parts": parts}, "timing": timing}
        if res.preprocess:
            doc["preprocess"] = res.preprocess
        if res.poses:  # where the camera poses came from (estimated ones: transform_matrix, OpenGL axes)
            doc["poses"] = res.poses
        if capture is not None:  # read by `video2sim export` to find the frames again
            doc["capture"] = str(Path(capture).resolve())
        (tmp / "analysis.json").write_text(json.dumps(doc, indent=1))
        (tmp / "init").mkdir()
        np.savez_compressed(tmp / "init" / "tracks.npz",
                            **{f"part{k}_{name}": v for k, d in res.tracks.items() for name, v in d.items()})

    write_atomically(out, fill)
