"""The optimisation loop (paper Sec. 4.4-4.5): each iteration samples two states A, B,
poses every part's Gaussians with its screw motion, renders both states with their
cameras and minimises lambda_rend L_rend + lambda_normal L_normal + lambda_motion L_motion
(+ lambda_depth L_depth on the frames other than frame 0, not in the paper: OptimConfig);
at iter_judge the parts are classified and the non-moving ones pruned into GS^0."""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np
import torch
from tqdm import tqdm

from video2sim.initialise import PartMotion
from video2sim.optimise.classify import decide, enclosing_radius, fit_pitch
from video2sim.optimise.config import OptimConfig
from video2sim.optimise.gaussians import Frame, GaussianScene, init_scene
from video2sim.optimise.losses import depth_loss, motion_loss, normal_loss, rend_loss
from video2sim.optimise.motion import Ablated, ScrewMotion, facing, posed, relative
from video2sim.splat import render


@dataclass
class OptimResult:
    parts: list[PartMotion]  # retained parts, in order of their (new) ids 1..
    kept: list[int]  # input part id of each retained part
    scene: GaussianScene  # part ids renumbered to the retained parts (0 = static)
    history: list[dict] = field(default_factory=list)  # {"iter", "rend", "normal", "motion", "total"}
    judged: dict = field(default_factory=dict)  # input part id -> type at iter_judge (None: pruned)
    timing: dict = field(default_factory=dict)
    stats: dict = field(default_factory=dict)
    shading: "Shading | None" = None  # the learnt per-part, per-frame colour change (OptimConfig.shading)
    # the motions the Gaussians were trained with, where a later stage re-fitted parts (optimise/polish.py):
    # the label maps are rendered with these, since the Gaussians only sit right under their own motion
    trained_parts: list[PartMotion] | None = None
    labels: list[np.ndarray] | None = None  # [H, W] per frame, capture resolution, retained ids: rendered from
    # the optimised scene (pipeline.rendered_labels)


def _t(a, device):
    return torch.as_tensor(np.asarray(a), dtype=torch.float32, device=device)


def culls(cfg: OptimConfig) -> bool:
    """Whether renders cull surfels seen from behind (OptimConfig.cull_back_faces): only when the
    joint values start from the initialisation's."""
    return cfg.cull_back_faces and cfg.joint_init == "init" and cfg.use_axis_init


def _default_axis(frame0: Frame, centre: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """--no-axis-init: the frame-0 camera's x axis through the part's centroid."""
    return frame0.c2w[:3, 0].copy(), centre


def optimise(frames: list[Frame], parts: list[PartMotion], tracks: dict, cfg: OptimConfig,
             progress: bool = True, hold_direction: frozenset = frozenset(),
             unjudged: frozenset = frozenset(), judge: bool = True) -> OptimResult:
    """frames: N frames at the render resolution (labels = the segmentation, part k = parts[k-1]);
    tracks: {part id: {"X0": [M,3], "Xt": [M,N,3] NaN = invalid}} correspondences for L_motion;
    hold_direction: part ids whose axis direction is not optimised (a slide fitted to the
    tracks' pixels under monocular depth, slide_fit.py: the losses here all see that depth);
    unjudged: part ids too small for the losses to judge (pipeline.small_part_ids): at
    iter_judge they keep the init's type instead of being classified (and maybe pruned);
    ``judge`` False: no part is classified or pruned, each keeps its init type (a short run
    that screens starts, starts.py)."""
    t_start = time.perf_counter()
    threads = torch.get_num_threads()
    if cfg.device == "cpu":
        torch.set_num_threads(cfg.torch_threads)  # small tensor ops: threads only contend
    try:
        return _optimise(frames, parts, tracks, cfg, progress, t_start, hold_direction, unjudged, judge)
    finally:
        torch.set_num_threads(threads)


def _optimise(frames, parts, tracks, cfg: OptimConfig, progress: bool, t_start: float,
               hold_direction: frozenset = frozenset(), unjudged: frozenset = frozenset(),
               judge: bool = True) -> OptimResult:
    torch.manual_seed(cfg.seed)
    rng = np.random.default_rng(cfg.seed)
    dev = torch.device(cfg.device)
    n = len(frames)
    scene, stats = init_scene(frames, len(parts), cfg, dev,
                              {k: pm.transforms() for k, pm in enumerate(parts, start=1) if pm.motion_type})
    P0 = scene.means.detach()
    lo, hi = np.percentile(P0.cpu().numpy(), [2, 98], axis=0)
    extent = float(np.linalg.norm(hi - lo) / 2)
    init_joints = cfg.joint_init == "init" and cfg.use_axis_init  # joint values start from the init's
    init_types = {k: pm.motion_type for k, pm in enumerate(parts, start=1)}
    motions: dict[int, ScrewMotion] = {}
    radius, centre = {}, {}
    for k, pm in enumerate(parts, start=1):
        pts = P0[scene.part == k].cpu().numpy()
        if len(pts) < 10:
            continue
        centre[k] = np.median(pts, axis=0)
        radius[k] = enclosing_radius(pts)
        d, q = (pm.direction, pm.point) if cfg.use_axis_init else _default_axis(frames[0], centre[k])
        phi0, alpha0 = (pm.phi, pm.alpha) if init_joints else (None, None)
        motions[k] = ScrewMotion(d, q, n, phi0, alpha0, param=cfg.joint_param).to(dev)
        motions[k].project_point(_t(centre[k], dev))
    p = scene.params()
    groups = [{"params": [p["means"]], "lr": cfg.lr_means * extent}, {"params": [p["quats"]], "lr": cfg.lr_quats},
              {"params": [p["scales"]], "lr": cfg.lr_scales}, {"params": [p["opacity"]], "lr": cfg.lr_opacity},
              {"params": [p["colors"]], "lr": cfg.lr_colors}]
    shade = Shading(len(parts) + 1, n, dev) if cfg.shading else None  # per-part, per-frame colour gain
    if shade is not None:  # appearance: it settles with the Gaussians while the motions are held
        groups += [{"params": [shade.log_gain], "lr": cfg.lr_shading}]
    n_scene_groups = len(groups)  # the motion groups follow
    held_dir = {}  # part id -> its direction's param group, while held
    for k, m in motions.items():
        if k in hold_direction and cfg.use_axis_init:
            held_dir[k] = len(groups)
        groups += [{"params": [m.direction], "lr": 0.0 if k in held_dir else cfg.lr_direction}, {"params": [m.point], "lr": cfg.lr_point},
                   {"params": [m.dphi], "lr": cfg.lr_dphi if cfg.joint_param == "increments" else cfg.lr_phi},
                   {"params": [m.dalpha], "lr": cfg.lr_dalpha if cfg.joint_param == "increments" else cfg.lr_alpha}]
    opt = torch.optim.Adam(groups, eps=1e-15)
    base_lr = [g["lr"] for g in opt.param_groups]
    gamma = cfg.lr_final_frac ** (1.0 / max(1, cfg.iterations))

    img = [_t(f.image, dev) for f in frames]
    nrm = [_t(f.normal_cam, dev) for f in frames]
    dep = [_t(f.depth, dev) for f in frames] if cfg.lambda_depth > 0 else None
    view = [_t(np.linalg.inv(f.c2w), dev) for f in frames]
    Ks = [_t(f.K, dev) for f in frames]
    h, w = frames[0].depth.shape
    bg = _t(cfg.background, dev)
    trk = {}
    for k in motions:
        if k in tracks and cfg.use_motion:
            Xt = np.asarray(tracks[k]["Xt"], np.float64)  # [M, N, 3]
            ok = np.isfinite(Xt).all(-1)  # [M, N]
            if cfg.use_axis_init and cfg.motion_inlier_frac is not None:
                ok &= _init_inliers(parts[k - 1], Xt, cfg.motion_inlier_frac * radius[k])
            trk[k] = (_t(np.nan_to_num(Xt), dev), torch.as_tensor(ok, device=dev))
    data = {"img": img, "nrm": nrm, "view": view, "Ks": Ks, "w": w, "h": h, "bg": bg, "trk": trk,
            "cull": culls(cfg), "shade": shade}
    history, judged = [], {}
    held = 1  # frames up to this one are in the sampled window
    warmup = cfg.frame_warmup_frac_init if init_joints else cfg.frame_warmup_frac
    bar = tqdm(range(cfg.iterations), desc="optimise", disable=not progress, dynamic_ncols=True)
    t_loop = time.perf_counter()
    for it in bar:
        if judge and it == cfg.iter_judge:
            judged = _judge(scene, motions, radius, cfg, data, stats, init_types, unjudged)
            for k, i in held_dir.items():  # a held slide judged a turn after all: its axis is free again
                if judged.get(k) not in (None, "T"):
                    base_lr[i] = cfg.lr_direction
        hi_frame = n - 1 if warmup <= 0 else max(1, min(n - 1, int(round((n - 1) * (it + 1) / (warmup * cfg.iterations)))))
        if hi_frame > held:  # frames entering the window start where its last frame is (+ their initial steps)
            for m in motions.values():
                m.hold_from(held, hi_frame)
            held = hi_frame
        a, b = rng.choice(hi_frame + 1, 2, replace=False)
        if warmup <= 0 and cfg.frame0_share > 0 and rng.random() < cfg.frame0_share and b != 0:
            a = 0  # the canonical frame anchors the joint values (OptimConfig.frame0_share)
        opacities = torch.sigmoid(scene.opacity_logits)
        scales = scene.log_scales.exp()
        l_r = l_n = l_m = l_d = torch.zeros((), device=dev)
        for f in (a, b):
            use_depth = dep is not None and f != 0  # frame 0's depth made the surfels; the others check it
            if not (cfg.use_rend or cfg.use_normal or use_depth):
                continue
            mu, qu = posed(scene.means, scene.quats, scene.part, motions, int(f))
            out = _draw(mu, qu, scales, opacities, scene, view[f], Ks[f], w, h, bg, cfg, data["cull"], shade, int(f))
            if cfg.use_rend:
                l_r = l_r + rend_loss(out["rgb"], img[f], cfg.lambda_dssim) / 2
            if cfg.use_normal:
                l_n = l_n + normal_loss(out["normal"], nrm[f]) / 2
            if use_depth:
                l_d = l_d + depth_loss(out["depth"], out["alpha"], dep[f]) / 2
        for k, (Xt, ok) in trk.items():
            if k not in motions:
                continue
            both = (ok[:, a] & ok[:, b]).nonzero().squeeze(1)
            share = len(both) / max(1, len(ok)) if cfg.motion_share_weight else 1.0
            if len(both) > cfg.motion_points:
                both = both[torch.randperm(len(both), device=dev)[: cfg.motion_points]]
            R, t = relative(motions[k], int(a), int(b))
            l_m = l_m + share * motion_loss(R, t, Xt[both, a], Xt[both, b], _trunc(cfg, radius[k]))
        loss = cfg.lambda_rend * l_r + cfg.lambda_normal * l_n + cfg.lambda_motion * l_m + cfg.lambda_depth * l_d
        if shade is not None:
            loss = loss + cfg.shading_prior * shade.prior()
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        frozen = init_joints and it + 1 < cfg.motion_freeze_frac * cfg.iterations  # appearance first: OptimConfig
        for i, (g, lr0) in enumerate(zip(opt.param_groups, base_lr)):
            g["lr"] = 0.0 if frozen and i >= n_scene_groups else lr0 * gamma ** (it + 1)
        for k, m in motions.items():
            m.project_point(_t(centre[k], dev))
        if it % cfg.log_every == 0 or it == cfg.iterations - 1:
            rec = {"iter": it, "rend": float(l_r.detach()), "normal": float(l_n.detach()), "motion": float(l_m.detach()),
                   "total": float(loss.detach())}
            history.append(rec)
            bar.set_postfix(rend=f"{rec['rend']:.4f}", normal=f"{rec['normal']:.3f}", motion=f"{rec['motion']:.4f}",
                            parts=len(motions))
    t_end = time.perf_counter()
    if not judge:
        judged = {k: init_types[k] for k in motions}
    elif cfg.iterations <= cfg.iter_judge:
        judged = _judge(scene, motions, radius, cfg, data, stats, init_types, unjudged)
    result_parts, kept = [], []
    new_part = torch.zeros_like(scene.part)
    for k, m in motions.items():
        pm = _to_part(m, judged[k], radius[k], cfg)
        result_parts.append(pm)
        kept.append(k)
        new_part[scene.part == k] = len(kept)
    scene.part = new_part
    its = max(1, cfg.iterations)
    timing = {"optimise_s": t_end - t_start, "scene_init_s": t_loop - t_start, "iter_s": (t_end - t_loop) / its}
    stats.update(gaussians=int(len(scene.means)), width=w, height=h, iterations=cfg.iterations)
    return OptimResult(result_parts, kept, scene, history, judged, timing, stats, shade)


def _init_inliers(pm: PartMotion, Xt: np.ndarray, tol: float) -> np.ndarray:
    """Track entries [M, N] that the init's motion of the part explains: frame t's point within
    ``tol`` metres of the frame-0 point moved by the init's screw (tracks Xt [M, N, 3], NaN =
    invalid; frame 0 always). Flow tracks of a door seen edge-on go decimetres astray while
    still 'valid'; these are left out of L_motion (and of the judgement's track loss)."""
    ok = np.zeros(Xt.shape[:2], bool)
    ok[:, 0] = True
    T = pm.transforms()  # [N, 4, 4]
    for t in range(1, Xt.shape[1]):
        moved = Xt[:, 0] @ T[t, :3, :3].T + T[t, :3, 3]  # [M, 3]
        with np.errstate(invalid="ignore"):
            ok[:, t] = np.linalg.norm(Xt[:, t] - moved, axis=1) < tol
    return ok


class Shading:
    """Per-part, per-frame colour gain (not in the paper): frame f shows part k's (0 = static)
    Gaussians with colour exp(log_gain[k, f]) * c per channel; frame 0 is the reference (gain
    1). A part turning under fixed lights, a camera's headlight and exposure change a surface's
    brightness from frame to frame, which the Gaussians' fixed colours cannot follow; without
    this term the rendering loss pays for it with pose: a wrong axis that matches the
    brightness better. No bias: with one, a part seen by a few pixels (a door edge-on) drifts
    along the gain-bias trade-off. ``prior()`` (sum of log_gain^2) keeps such gains at 1."""

    def __init__(self, num_labels: int, num_frames: int, device):
        self.log_gain = torch.zeros(num_labels, max(num_frames - 1, 0), 3, device=device, requires_grad=True)

    def apply(self, colors: torch.Tensor, part: torch.Tensor, f: int) -> torch.Tensor:
        """colors [N, 3] (evaluated rgb) of Gaussians of part [N] -> as seen in frame f."""
        return colors if f == 0 else colors * self.log_gain[part, f - 1].exp()

    def prior(self) -> torch.Tensor:
        return (self.log_gain ** 2).sum()


def _draw(mu, qu, scales, opacities, scene: GaussianScene, view, K, w: int, h: int, bg, cfg: OptimConfig,
          cull: bool, shade: Shading | None = None, f: int = 0) -> dict:
    """Render posed surfels mu [N, 3], qu [N, 4] as frame f; with ``cull`` a surfel seen from
    behind is not drawn (motion.facing); with ``shade`` its colours are frame f's (Shading)."""
    if cull:
        opacities = opacities * facing(mu, qu, view)
    colors, sh = scene.colors, scene.sh_degree
    if shade is not None:
        if sh is not None:
            from video2sim.splat.sh import sh_to_rgb

            colors, sh = sh_to_rgb(sh, colors, mu, view), None
        colors = shade.apply(colors, scene.part, f)
    return render(mu, qu, scales, opacities, colors, view, K, w, h, sh_degree=sh, background=bg,
                  backend=cfg.backend)


def _trunc(cfg: OptimConfig, radius: float) -> float | None:
    """The motion loss' per-point cap for a part of enclosing radius ``radius``."""
    return None if cfg.motion_trunc_frac is None else cfg.motion_trunc_frac * radius


def _pixel_loss(out: dict, img: torch.Tensor, nrm: torch.Tensor, cfg: OptimConfig) -> torch.Tensor:
    """Per-pixel training loss [H, W] without the (windowed) D-SSIM term, scaled so that its
    sum is the frame's contribution to lambda_rend L_rend + lambda_normal L_normal."""
    h, w = img.shape[:2]
    lm = cfg.lambda_rend * (1 - cfg.lambda_dssim) * (out["rgb"] - img).abs().mean(-1) if cfg.use_rend else 0 * img[..., 0]
    if cfg.use_normal:
        valid = nrm.abs().sum(-1) > 0
        n = out["normal"] / out["normal"].norm(dim=-1, keepdim=True).clamp_min(1e-6)
        ln = torch.where(valid, 1.0 - (n * nrm).sum(-1).abs(), torch.zeros_like(lm))
        lm = lm + cfg.lambda_normal * ln / valid.sum().clamp_min(1) * (h * w)
    return lm / (h * w)


@torch.no_grad()
def explained(scene: GaussianScene, motions: dict, radius: dict, data: dict, cfg: OptimConfig) -> dict:
    """How much of each part's loss its screw components explain (the evidence of the
    motion-type decision, paper Sec. 4.4-4.5): every part is re-evaluated with its rotation,
    its translation, and both switched off (same axis and joint values otherwise), on up to
    cfg.judge_frames frames spread over the video (rendering + normal loss per pixel, motion
    loss of its tracks from frame 0). With L_x the part's loss under hypothesis x, summed over
    the pixels where any hypothesis changes the render (the part's footprint in both poses)
    plus its motion loss: explained[k] = {"R": (L_noR - L) / L_noR, "T": (L_noT - L) / L_noT,
    "motion": (L_static - L) / L_static, ...}, i.e. the fraction of the loss left without a
    component that the component removes (<= 1; <= 0 where it explains nothing)."""
    n = len(data["img"])
    frames = np.unique(np.linspace(1, n - 1, min(n - 1, cfg.judge_frames)).round().astype(int))
    opac, scales = torch.sigmoid(scene.opacity_logits), scene.log_scales.exp()
    hyps = {"noR": (False, True), "noT": (True, False), "static": (False, False)}

    def draw(mo, f):
        mu, qu = posed(scene.means, scene.quats, scene.part, mo, int(f))
        return _draw(mu, qu, scales, opac, scene, data["view"][f], data["Ks"][f], data["w"], data["h"], data["bg"], cfg,
                     data["cull"], data.get("shade"), int(f))

    def track_loss(m, k, f):
        if k not in data["trk"]:
            return 0.0
        Xt, ok = data["trk"][k]
        both = (ok[:, 0] & ok[:, f]).nonzero().squeeze(1)
        share = len(both) / max(1, len(ok)) if cfg.motion_share_weight else 1.0
        R, t = relative(m, 0, int(f))
        return float(cfg.lambda_motion * share * motion_loss(R, t, Xt[both, 0], Xt[both, f], _trunc(cfg, radius[k])))

    full = {}
    for f in frames:
        out = draw(motions, f)
        full[f] = (out["rgb"], out["normal"], _pixel_loss(out, data["img"][f], data["nrm"][f], cfg))
    res = {}
    for k, m in motions.items():
        loss = {x: [] for x in ("full", *hyps)}
        region = {}
        for f in frames:
            rgb0, n0, l0 = full[f]
            maps, diff = {}, torch.zeros_like(l0, dtype=torch.bool)
            for x, (rot, slide) in hyps.items():
                out = draw({**motions, k: Ablated(m, rot, slide)}, f)
                maps[x] = (_pixel_loss(out, data["img"][f], data["nrm"][f], cfg), track_loss(Ablated(m, rot, slide), k, f))
                diff |= ((out["rgb"] - rgb0).abs().sum(-1) > 1e-4) | ((out["normal"] - n0).abs().sum(-1) > 1e-4)
            region[f] = diff
            loss["full"].append(float(l0[diff].sum()) + track_loss(m, k, f))
            for x, (lm, lt) in maps.items():
                loss[x].append(float(lm[diff].sum()) + lt)
        L = {x: float(np.mean(v)) for x, v in loss.items()}
        frac = {x: (L[x] - L["full"]) / L[x] if L[x] > 0 else 0.0 for x in hyps}
        res[k] = {"R": frac["noR"], "T": frac["noT"], "motion": frac["static"], "loss": L,
                  "pixels": float(np.mean([float(r.sum()) for r in region.values()]))}
    return res


def _judge(scene: GaussianScene, motions: dict, radius: dict, cfg: OptimConfig, data: dict, stats: dict,
           init_types: dict, unjudged: frozenset = frozenset()) -> dict:
    """Classify every part (init_types {k: the init's motion type}); prune non-moving ones into
    GS^0; T drops rotation, R translation. The parts in ``unjudged`` (too small to judge) take
    their init type."""
    out = {}
    ev = explained(scene, motions, radius, data, cfg)
    stats["judge"] = {}
    for k in list(motions):
        m = motions[k]
        phi, alpha = (v.detach().cpu().numpy() for v in m.joints())
        mt = decide(phi, alpha, radius[k], ev[k], cfg.phi_min, cfg.alpha_min_frac, cfg.explain_min,
                    init_types.get(k) if cfg.use_axis_init else None, cfg.explain_min_init)
        decided = mt
        if k in unjudged and init_types.get(k):
            mt = init_types[k]  # a few dozen pixels at the render resolution: the losses cannot tell
        stats["judge"][str(k)] = {"type": mt, "decided": decided, "unjudged": k in unjudged,
                                  "max_phi": float(np.abs(phi).max()), "max_alpha": float(np.abs(alpha).max()),
                                  "radius": float(radius[k]), **{x: ev[k][x] for x in ("R", "T", "motion", "pixels")}}
        out[k] = mt
        if mt is None:
            with torch.no_grad():
                # the part's Gaussians stay where frame 0 put them, as static surface
                scene.part[scene.part == k] = 0
            del motions[k]
            continue
        with torch.no_grad():
            if mt == "T":
                m.rotates = False
                m.dphi.zero_()
                m.dphi.requires_grad_(False)
            elif mt == "R":
                m.slides = False
                m.dalpha.zero_()
                m.dalpha.requires_grad_(False)
    return out


def _to_part(m: ScrewMotion, mt: str, radius: float, cfg: OptimConfig) -> PartMotion:
    d = m.unit().detach().cpu().numpy().astype(np.float64)
    q = m.point.detach().cpu().numpy().astype(np.float64)
    phi, alpha = (v.detach().cpu().numpy().astype(np.float64) for v in m.joints())
    main = phi if mt in ("R", "RT") else alpha
    if main[np.argmax(np.abs(main))] < 0:  # positive joint values for the larger excursion
        d, phi, alpha = -d, -phi, -alpha
    pitch = fit_pitch(phi, alpha, cfg.pitch_rms_frac, cfg.pitch_rms_max)[0] if mt == "RT" else None
    return PartMotion(mt, d, q, phi, alpha, pitch, radius)
