"""The full analysis: initialisation (video2sim.analyze.run_init), then the 2DGS
optimisation, written as DESIGN.md's analysis folder plus the trained Gaussians."""

from __future__ import annotations

import json
import time
from dataclasses import asdict, replace
from pathlib import Path

import numpy as np

from video2sim.atomic import write_atomically
from video2sim.capture import write_label_map
from video2sim.optimise.config import OptimConfig
from video2sim.optimise.gaussians import load_frames
from video2sim.optimise.train import OptimResult, optimise


def run_optimise(cap, init_res, cfg: OptimConfig, progress: bool = True) -> OptimResult:
    """Refine an InitResult (parts, labels = segmentation, tracks) on a Capture (with
    cfg.screen_starts, a hinge may start along its face's edge instead: optimise/starts.py);
    then the frames where a hinged part shows only its other side (optimise/turned.py), and
    the turning parts' axis positions against depth (optimise/polish.py)."""
    frames = load_frames(cap, init_res.labels, cfg.downscale)
    slides = (getattr(init_res, "preprocess", None) or {}).get("slide_fit", {})
    held = frozenset(int(k) for k, v in slides.items() if v.get("taken")) if cfg.hold_fitted_slides else frozenset()
    min_px = cfg.min_part_render_px * cfg.downscale ** 2  # a part under this at the capture's resolution: too small
    small = small_part_ids(init_res, min_px)
    parts, starts, timing = init_res.parts, {}, {}
    if cfg.screen_starts and cfg.use_axis_init:  # monocular-like depth: a hinge may start along its edge
        from video2sim.optimise.starts import screen_starts

        t0 = time.perf_counter()
        parts, starts = screen_starts(frames, parts, init_res.tracks, cfg, held, small)
        timing["starts_s"] = time.perf_counter() - t0
    res = optimise(frames, parts, init_res.tracks, cfg, progress, held, small)
    res.stats["starts"] = starts
    res.timing.update(timing)
    if cfg.merge_tiny_parts:  # too small to judge, and touching a larger part: a piece of it
        res.stats["merged"] = merge_tiny_parts(init_res, res, min_px)
    if cfg.refit_turned:
        refit_turned(cap, init_res.labels, res, cfg.turned_min_share)
    keep_small_parts(init_res, res, min_px)
    res.labels = rendered_labels(cap, init_res, res)
    if cfg.plane_labels:  # floor carried around by a door in its own plane: static (planes.py)
        from video2sim.planes import clean_labels

        res.labels, res.stats["planes"] = clean_labels(cap, res.labels, res.parts)
    if cfg.polish_axes:
        from video2sim.optimise.polish import polish_axes

        fitted = {k for k, (i, pm) in enumerate(zip(res.kept, res.parts), start=1)  # slides fitted to their pixels
                  if i in held and pm.motion_type == "T"}
        res.stats["polished"] = polish_axes(cap, res.labels, res, cfg.polish_min_gain, cfg.polish_sigma,
                                            cfg.turned_min_share, free_direction=cfg.polish_direction,
                                            free_tol=cfg.polish_free_tol, anchors=cfg.polish_anchors,
                                            max_points=cfg.polish_max_points, slides=cfg.polish_slides, skip=fitted)
    return res


def hinge_start(init_res, cfg) -> tuple:
    """The optimisation's start: under monocular-like depth (the init's depth_spread >=
    cfg.hinges_min_spread), the InitResult with its parallel hinges given their shared
    direction (parallel.share_hinge_directions; weights: frame-0 label pixels, pivots: the
    median of each part's frame-0 track points). Returns (that InitResult, info); the init
    block of analysis.json keeps the initialisation's own axes."""
    from video2sim.analyze import label_pixels
    from video2sim.parallel import share_hinge_directions

    spread = (init_res.preprocess or {}).get("depth_spread")
    if spread is None or spread < cfg.hinges_min_spread:
        return init_res, {"groups": [], "turn_deg": {}, "skipped": "depth agrees with itself across views"}
    centres = []
    for k, pm in enumerate(init_res.parts, start=1):  # a part without a finite track point pivots about its axis point
        X0 = np.asarray(init_res.tracks.get(k, {}).get("X0", np.empty((0, 3))), np.float64).reshape(-1, 3)
        X0 = X0[np.isfinite(X0).all(1)]
        centres.append(np.median(X0, axis=0) if len(X0) else np.asarray(pm.point, np.float64))
    parts, info = share_hinge_directions(init_res.parts, label_pixels(init_res.labels[0], len(init_res.parts)),
                                         centres, cfg)
    return (replace(init_res, parts=parts) if info["groups"] else init_res), info


def share_slides(res: OptimResult, cfg) -> None:
    """Parallel slides of the optimised result share one direction (video2sim/parallel.py; in
    place, res.stats["parallel_slides"]); the motions the Gaussians were trained under stay in
    res.trained_parts, as after the polish."""
    from video2sim.analyze import share_parallel_slides

    parts, info = share_parallel_slides(res.parts, res.labels[0], cfg)  # res.labels: run_optimise renders them
    if info["groups"]:
        if res.trained_parts is None:
            res.trained_parts = list(res.parts)
        res.parts = parts
    res.stats["parallel_slides"] = info


def rendered_labels(cap, init_res, res: OptimResult) -> list[np.ndarray]:
    """Label maps [H, W] per frame at the capture's resolution in the retained parts' ids, rendered
    from the optimised scene under the motions its Gaussians were trained with (labels.py); the
    init labels where the render says nothing, and for the parts too small to render
    (keep_small_parts)."""
    from video2sim.optimise.labels import capture_labels

    init_labels = relabel(init_res.labels, res.kept, {int(j): k for j, k in res.stats.get("merged", {}).items()})
    labels, _ = capture_labels(cap, res.scene, res.trained_parts or res.parts, init_labels)
    for k in res.stats.get("init_motion", []):  # a part too small to render: its init labels
        labels = [np.where(lab0 == k, k, np.where(lab == k, 0, lab)) for lab, lab0 in zip(labels, init_labels)]
    return labels


def small_part_ids(init_res, min_px: float) -> frozenset:
    """Ids of the init's parts that cover fewer than min_px pixels of frame 0 at the capture's
    resolution: a few dozen at the render resolution, too few for the losses to measure their
    motion (keep_small_parts) or to judge whether they move (train._judge keeps their init
    type). faucet_sensor_s2's lever, 89 px (22 at the fast preset's 128x96): its motion
    explained 0.105 of its loss, under explain_min 0.2, and it was pruned; faucet_sensor_s0's,
    113 px, explained 0.285."""
    return frozenset(k for k in range(1, len(init_res.parts) + 1) if int((init_res.labels[0] == k).sum()) < min_px)


def merge_tiny_parts(init_res, res: OptimResult, min_px: float) -> dict:
    """Retained parts that cover fewer than min_px pixels of frame 0 (too small for the losses to
    judge, small_part_ids) and whose frame-0 label touches that of a retained part of at least
    min_px are merged into the one they share the most border with (in place: their Gaussians
    take its id; they leave res.parts and res.kept, the rest renumbered 1..). A seat's sliver that
    tracked a motion of its own, 112-188 px: swivel_mono_s1's, swivel_mono_s2's two (held-out),
    swivel_sensor_s2's, each a false part. A small part alone on the static scene (a faucet
    lever) is kept. Returns {input id: input id it was merged into}."""
    import cv2
    import torch

    lab0 = init_res.labels[0]
    tiny = small_part_ids(init_res, min_px)
    ker = np.ones((5, 5), np.uint8)
    into = {}
    for old in res.kept:
        if old not in tiny:
            continue
        ring = lab0[(cv2.dilate((lab0 == old).astype(np.uint8), ker) > 0) & (lab0 != old)]
        touch = {o: int((ring == o).sum()) for o in res.kept if o not in tiny}
        touch = {o: c for o, c in touch.items() if c > 0}
        if touch:
            into[old] = max(touch, key=touch.get)
    if not into:
        return {}
    keep = [k for k, old in enumerate(res.kept, start=1) if old not in into]
    new_id = {res.kept[k - 1]: i for i, k in enumerate(keep, start=1)}
    lut = torch.zeros(len(res.kept) + 1, dtype=torch.long)
    for k, old in enumerate(res.kept, start=1):
        lut[k] = new_id[into.get(old, old)]
    res.scene.part = lut[res.scene.part]
    res.parts = [res.parts[k - 1] for k in keep]
    if res.trained_parts is not None:
        res.trained_parts = [res.trained_parts[k - 1] for k in keep]
    res.kept = [res.kept[k - 1] for k in keep]
    return {str(old): int(k) for old, k in into.items()}


def keep_small_parts(init_res, res: OptimResult, min_px: float) -> None:
    """Retained parts that cover fewer than min_px pixels of frame 0 at the capture's resolution
    take the init's motion back (in place; res.stats["init_motion"] = their new ids): at the
    render resolution they are a few dozen pixels, too few for the losses to measure (the
    faucet lever, 29 px at the fast preset: AE 2.9 -> 8.9 deg, IoU 0.51 -> 0.09)."""
    small = []
    tiny = small_part_ids(init_res, min_px)
    for k, old in enumerate(res.kept, start=1):
        if old in tiny:
            res.parts[k - 1] = init_res.parts[old - 1]
            small.append(k)
    res.stats["init_motion"] = small


def refit_turned(cap, labels: list[np.ndarray], res: OptimResult, min_share: float) -> None:
    """turned.refit_turned_away on every retained R part of ``res`` (in place), with the
    part's trained Gaussians as its frame-0 surface and the init label maps [H, W] (input
    part ids) with the capture's depth as each frame's points; res.stats["turned"] = {part
    id: frames changed}."""
    from video2sim.optimise.motion import surfel_normals
    from video2sim.optimise.turned import facing_share, label_points, refit_turned_away

    c2w = cap.c2w_cv
    means = res.scene.means.detach().cpu().numpy()  # [N, 3]
    normals = surfel_normals(res.scene.quats).cpu().numpy().astype(np.float64)  # [N, 3]
    part = res.scene.part.cpu().numpy()
    done = {}
    for k, (pm, old) in enumerate(zip(res.parts, res.kept), start=1):
        sel = part == k
        if pm.motion_type != "R" or sel.sum() < 10:
            continue
        share = facing_share(means[sel], normals[sel], pm, c2w)
        if not (share[1:] < min_share).any():
            continue
        pts = [label_points(cap.depth(t), cap.K_of(t), c2w[t], labels[t] == old) for t in range(cap.num_frames)]
        res.parts[k - 1], changed = refit_turned_away(pm, share, pts, min_share)
        done[str(k)] = changed
    res.stats["turned"] = done


def relabel(labels: list[np.ndarray], kept: list[int], merged: dict | None = None) -> list[np.ndarray]:
    """Init label maps [H, W] -> retained parts renumbered 1.. (pruned parts -> 0, static; a part
    merged into a retained one, merged {input id: input id}, -> that one's new id)."""
    lut = np.zeros(max([int(lab.max(initial=0)) for lab in labels] + kept + list(merged or {}) + [0]) + 1, np.int64)
    for new, old in enumerate(kept, start=1):
        lut[old] = new
    for old, into in (merged or {}).items():
        lut[old] = lut[into]
    return [lut[lab] for lab in labels]


def as_analysed(cap, init_res):
    """The capture as the initialisation saw it: with the camera poses it used (estimated ones
    replace the capture's, InitConfig.estimate_poses) and its re-aligned depth (monocular drift,
    depth_align.py; Capture.depth_fix). The optimiser once read the raw files: on mono captures
    its Gaussians, normal targets and label depth tests then carried the per-frame drift the
    initialisation had removed."""
    from video2sim.geometry import GL_TO_CV

    c2w = getattr(init_res, "c2w_cv", None)
    if c2w is not None:
        cap = replace(cap, c2w_gl=np.asarray(c2w) @ GL_TO_CV)
    fix = (getattr(init_res, "preprocess", None) or {}).get("depth_alignment", {}).get("scale_shift")
    return cap if fix is None else replace(cap, depth_fix=np.asarray(fix, np.float64))


def write_full(out: Path, init_res, res: OptimResult, cfg: OptimConfig, preset_name: str,
               timing: dict, capture: Path | None = None) -> None:
    """analysis.json (+ init block), segmentation/, gaussians.npz, losses.json, init/tracks.npz
    into ``out`` atomically (temp dir, then rename)."""
    out = Path(out)

    def fill(tmp: Path) -> None:
        labels = relabel(init_res.labels, res.kept) if res.labels is None else res.labels
        if capture is not None and res.labels is not None and cfg.snap_labels:
            from video2sim.boundaries import snap_labels
            from video2sim.capture import load_transforms

            cap = load_transforms(capture)
            labels = snap_labels(labels, [cap.image(i) for i in range(cap.num_frames)])
        (tmp / "segmentation").mkdir()
        for i, lab in enumerate(labels):
            write_label_map(tmp / "segmentation" / f"{i:05d}.png", lab)
        parts = [pm.as_json(k, int((labels[0] == k).sum())) for k, pm in enumerate(res.parts, start=1)]
        init_parts = [pm.as_json(k, int((init_res.labels[0] == k).sum())) for k, pm in enumerate(init_res.parts, 1)]
        doc = {"version": 1, "frame": "world", "units": {"length": "m", "angle": "rad"}, "parts": parts,
               "init": {"parts": init_parts},
               "optimise": {"preset": preset_name, "judged": {str(k): v for k, v in res.judged.items()},
                            "kept_init_ids": res.kept, "stats": res.stats,
                            "segmentation": "rendered from the optimised Gaussians at the capture resolution "
                                            "(optimise/labels.py: front-most part surfels agreeing with the "
                                            "observed depth; the init label maps, retained parts renumbered, "
                                            "where the render does not cover a pixel)"
                                            + ("; borders snapped to the image edges (boundaries.py)"
                                               if cfg.snap_labels and capture is not None else "")
                                            if res.labels is not None
                                            else "the initialisation's label maps; pruned parts are static, the "
                                            "retained parts renumbered",
                            "checkpoint": "gaussians.npz", "config": asdict(cfg)},
               "timing": {**init_res.timing, **res.timing, **timing}}
        if res.trained_parts:  # the checkpoint's Gaussians sit right under these, not under re-fitted axes (polish.py)
            doc["optimise"]["checkpoint_parts"] = [pm.as_json(k, int((labels[0] == k).sum()))
                                                   for k, pm in enumerate(res.trained_parts, start=1)]
        if getattr(init_res, "preprocess", None):
            doc["preprocess"] = init_res.preprocess
        if getattr(init_res, "poses", None):
            doc["poses"] = init_res.poses
        if capture is not None:
            doc["capture"] = str(Path(capture).resolve())
        (tmp / "analysis.json").write_text(json.dumps(doc, indent=1))
        res.scene.save(tmp / "gaussians.npz")
        (tmp / "losses.json").write_text(json.dumps(res.history))
        (tmp / "init").mkdir()
        np.savez_compressed(tmp / "init" / "tracks.npz",
                            **{f"part{k}_{name}": v for k, d in init_res.tracks.items() for name, v in d.items()})

    write_atomically(out, fill)


def analyze_full(capture: Path, out: Path, preset_name: str = "fast", progress: bool = True, init_cfg=None,
                 **overrides) -> tuple:
    """Init + optimisation of a capture folder, written to ``out``. Returns (init_res, result)."""
    from video2sim.analyze import InitConfig, run_init
    from video2sim.capture import load_transforms
    from video2sim.errors import UserError
    from video2sim.optimise.config import for_depth, preset

    t0 = time.perf_counter()
    cfg = preset(preset_name, **overrides)
    cap = load_transforms(capture)
    init_cfg = init_cfg or InitConfig()
    # the optimisation starts from unsnapped labels (boundaries.py): meshed from snapped labels the
    # shipped sample's door missed its replay check (mean IoU 0.876-0.895 < 0.90; unsnapped, as in
    # session 5, 0.92); the snap refines `analyze --init-only`'s segmentation only
    init_cfg = replace(init_cfg, seg=replace(init_cfg.seg, snap_edges=False))
    init_res = run_init(cap, init_cfg, progress=progress)
    if not init_res.parts:
        raise UserError("no moving part found: open the part further, or check depth and poses")
    cap = as_analysed(cap, init_res)
    cfg = for_depth(cfg, (init_res.preprocess or {}).get("depth_spread"))  # monocular-like depth: OptimConfig
    start, hinges = hinge_start(init_res, init_cfg.parallel)
    res = run_optimise(cap, start, cfg, progress)
    res.stats["parallel_hinges"] = hinges
    share_slides(res, init_cfg.parallel)
    write_full(out, init_res, res, cfg, preset_name, {"total_s": time.perf_counter() - t0}, capture)
    return init_res, res
