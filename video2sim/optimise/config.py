"""Every constant of the 2DGS articulated-scene optimisation (paper Sec. 4.4-4.5, 5.4) in
one dataclass, with the ``paper`` preset (the paper's values) and a ``fast`` preset sized
for two CPU cores."""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

from video2sim.depth_align import MONO_LIKE_SPREAD


@dataclass
class OptimConfig:
    # schedule
    iterations: int = 7500  # paper Sec. 5.4
    iter_judge: int = 2000  # motion-type judgement and pruning (paper Sec. 5.4)
    frame_warmup_frac: float = 0.3  # sampled frames grow from [0, 1] to [0, N-1] over this fraction
    # of the iterations when the joint values start at zero (later frames start where earlier ones ended)
    frame_warmup_frac_init: float = 0.0  # the same when they start from the init's: every frame from the start
    # (real init, fast, sensor door: AE 0.67 -> 0.44 deg, per-frame angle error 0.48 -> 0.39 deg). A warm-up helps
    # only from a far-off axis (rend-only test from 10 deg: cabinet drawer 5.6 -> 3.6 deg with 0.3)
    motion_freeze_frac: float = 0.2  # joint values from the init: the motions (axes, joints) are held for this
    # fraction of the iterations while the Gaussians' appearance and geometry settle (fast, real init, sensor, 0 -> 0.2: sample cabinet door
    # PE 1.18 -> 0.23 cm, drawer AE 3.36 -> 1.42 deg; drawer_sensor_s0 per-frame slide error 0.14-0.35 -> 0.05-0.17
    # cm). From a far-off axis (10 deg) it hurts: the Gaussians settle to the wrong motion first
    frame0_share: float = 0.5  # share of the iterations whose frame pair (A, B) includes frame 0. Frame 0 is the
    # canonical state (joints fixed at 0) and the only anchor of the joint values: drawn like any frame (1 in 60) it
    # let every later frame drift together (door_sensor_s0, fast: frames 1-6, where the door is at rest, +0.78 deg;
    # fridge doors +-1.9 to 2.6 deg). 0 -> 0.5 (fast, real init, sensor): rest-frame offset door 0.78 -> 0.13 deg,
    # per-frame joint error door 1.75 -> 1.46 deg, fridge 2.49/4.77/2.06 -> 2.05/4.44/1.38 deg, drawer_sensor_s0
    # (6 drawers) 0.32 -> 0.15 cm; axes about unchanged (AE door 0.21 -> 0.25, drawers 0.35 -> 0.35 deg). Only
    # without a frame warm-up window (the default from init joints): a window samples frame 0 often early on, and
    # with it the rend-only 10-deg test's drawer ended 3.6 -> 4.04 deg
    seed: int = 0
    # loss weights (paper Sec. 5.4)
    lambda_rend: float = 500.0
    lambda_normal: float = 500.0
    lambda_depth: float = 0.0  # not in the paper: rendered vs observed depth (relative, capped at 5 %) of the
    # sampled frames other than frame 0, whose depth made the surfels (losses.depth_loss); for_depth sets it to
    # lambda_depth_mono under monocular-like depth
    lambda_motion: float = 10.0
    lambda_dssim: float = 0.2
    shading: bool = True  # per-part, per-frame colour gain (train.Shading; not in the paper: the paper preset
    # turns it off). For exposure changes and parts whose brightness changes as they turn: a door darkened to 0.6
    # over 16 frames, AE 1.06-1.17 -> 0.88-1.04 deg over thread counts (tests/test_optimise_shading.py). On the
    # synthetic bench (no exposure change) no effect beyond the seed-to-seed spread: cupboard_sensor_s0 mean AE
    # with / without, seeds 1 and 2: 1.20 / 1.20, 1.11 / 1.16 deg; fridge_sensor_s0 seed 1: 0.65 / 0.65
    lr_shading: float = 5e-3
    shading_prior: float = 1.0  # x sum of log_gain^2 (train.Shading.prior)
    use_rend: bool = True  # ablations (--no-rend-loss etc.)
    use_normal: bool = True
    use_motion: bool = True
    use_axis_init: bool = True  # False: every part starts from a default axis (ablation --no-axis-init)
    joint_init: str = "init"  # "init" (the initialisation's per-frame joint values) or "zero" (paper Sec. 5.4)
    joint_param: str = "absolute"  # "absolute" (each frame's phi, alpha) or "increments" (paper Sec. 5.4:
    # per-step dphi, dalpha, cumulated; ill-conditioned under Adam, see motion.py). Measured (fast, real init,
    # sensor): increments from zero -> absolute from the init: door per-frame angle error 1.45 -> 0.48 deg,
    # drawer (5 parts) mean slide-direction error 6.2 -> 0.85 deg (init 1.07), per-frame slide 1.3 -> 0.16 cm.
    # "absolute" from "zero" fails (a frame only moves when sampled: the warm-up cannot carry later
    # frames along): use "increments" with "zero"
    # classification (paper Sec. 4.4, 5.4)
    phi_min: float = 0.05 * math.pi
    alpha_min_frac: float = 0.1  # x radius of the part's enclosing sphere
    explain_min: float = 0.2  # a component (and a part's whole motion) must remove >= this fraction of
    # the part's loss left without it (train.explained, classify.decide). Measured (fast preset) on the
    # sample cabinet, a 40-frame lift chair and drawer, the cupboard / door / swivel bench scenes and the
    # test scenes: true components 0.33-0.82; spurious ones (a door's slide along its hinge, a drawer's
    # tilt, a static patch's drift) -0.31-0.10; 0.2 lies in the gap
    min_part_render_px: float = 64.0  # a part under this many frame-0 pixels at the render resolution (x
    # downscale^2 at the capture's) keeps the init's motion and labels (pipeline.keep_small_parts); the faucet
    # lever is 117 px at 256x192, 29 px at the fast preset's 128x96: optimised, AE 2.9 -> 8.9 deg, IoU 0.51 -> 0.09;
    # the laptop lid (584 px, 146 at 128x96) gains from the optimisation: AE 3.2 -> 2.2 deg, IoU 0.69 -> 0.88
    merge_tiny_parts: bool = True  # a part under min_part_render_px whose frame-0 label touches a larger part's is
    # merged into it after the optimisation (pipeline.merge_tiny_parts; not in the paper)
    explain_min_init: float = 0.1  # the bar for a component the init's track-based model selection also
    # found (classify.decide; not with --no-axis-init). The spurious components measured above were not
    # init-typed; the swivel chair's true rise explains 0.16 (fast, sensor) and was dropped at 0.2
    judge_frames: int = 12  # frames the decision evaluates (evenly spread over the video)
    pitch_rms_frac: float = 0.1  # helical if rms(alpha - pitch phi) <= this x max|alpha| and <= pitch_rms_max
    pitch_rms_max: float = 0.01  # metres
    # scene
    downscale: int = 1  # render at (W / downscale, H / downscale)
    max_gaussians: int = 200_000
    init_opacity: float = 0.5
    scale_factor: float = 1.0  # Gaussian scale = this x pixel footprint
    sh_degree: int | None = None  # None: plain RGB colours
    add_later_frames: bool = True  # static surface unseen in frame 0, from later frames
    later_frame_step: int = 5
    later_occlusion_margin: float = 0.03  # m: behind frame 0's surface by more = unseen there
    part_min_frame0: int = 200  # a part with fewer frame-0 Gaussians (a lid closed edge-on) also takes
    # those of the frame that shows it most, moved back to frame 0 by the init's motion
    background: tuple = (0.0, 0.0, 0.0)
    cull_back_faces: bool = True  # joint values from the init: a surfel seen from behind is not drawn
    # (motion.facing). Without it a door's front-face surfels stand in for its inner face, 2 cm off, once the camera
    # sees that face, and pull it (sample cabinet, fast: per-frame door angle error in frames 1-18 up to 1.0 ->
    # 0.3 deg). From zero joints a door tracked past its angle would vanish instead of being penalised (the paper's
    # zero start: final angle off by 0.73 rad in tests/test_optimise.py with it), so it is off there
    # learning rates (Adam); positions relative to the scene extent as in 2DGS
    lr_means: float = 1.6e-4  # x scene extent
    lr_quats: float = 1e-3
    lr_scales: float = 5e-3
    lr_opacity: float = 0.05
    lr_colors: float = 2.5e-3
    lr_direction: float = 2e-3
    lr_point: float = 2e-3  # m
    lr_dphi: float = 3e-3  # rad
    lr_dalpha: float = 1.5e-3  # m
    lr_phi: float = 3e-3  # rad, joint_param "absolute"
    lr_alpha: float = 1.5e-3  # m, joint_param "absolute"
    lr_final_frac: float = 0.1  # learning rates decay exponentially to this fraction
    # motion loss
    motion_points: int = 400  # track correspondences per part and iteration
    motion_trunc_frac: float | None = 0.05  # x the part's radius: per-point cap of the motion loss (None: off)
    # (0.5 -> 0.05, fast, real init, sensor: door PE 1.46 -> 0.20 cm, drawers' mean AE 0.85 -> 0.36 deg)
    motion_inlier_frac: float | None = 0.1  # x the part's radius: a track's frame t enters L_motion only if the
    # init's motion carries its frame-0 point there within this (None: every valid track). The door's flow
    # tracks go decimetres astray once it is edge-on (median 0.27 m at frame 54 of door_sensor_s0) and pulled
    # its axis
    motion_share_weight: bool = True  # weight a pair's motion loss by the share of the part's tracks valid in
    # both frames (a handful of surviving, often astray, tracks of a door seen edge-on weigh little)
    # frames where a hinged part shows only its other side (optimise/turned.py)
    refit_turned: bool = True  # chain their angles over the labelled depth points (sample cabinet door, fast:
    # per-frame angle error 2.80 -> 1.06 deg; fridge_sensor_s0 door_l 6.73 -> 4.67, freezer 2.73 -> 2.87)
    turned_min_share: float = 0.5  # a frame with less of the part's frame-0 surface facing its camera
    # after it, each R / RT part's axis position and joint values re-fitted to the depth with its direction held
    # (optimise/polish.py; not in the paper), kept where the depth agreement (sigma-weighted) does not drop, fitted
    # only in the frames where the part faces the camera. Sensor bench, mean PE of its 12 R / RT parts 0.77 ->
    # 0.23 cm (door 1.18 -> 0.12, fridge door_l 1.53 -> 0.20; the init's 0.41), mean AE unchanged (0.82 -> 0.80);
    # a mono door's re-fit (0.45 -> 2.1 cm) lost agreement and was refused
    polish_axes: bool = True
    polish_direction: bool = True  # after the held fit, one with the direction free too, from the optimiser's
    # labels (polish.py). Sensor bench, the 12 R / RT parts (fast, seed 0), mean AE 1.07 -> 0.62 deg (swivel 2.14 ->
    # 0.02, cupboard doors 0.37 / 1.81 / 1.24 / 0.99 -> 0.14 / 0.54 / 0.85 / 0.54, lift chair 0.34 -> 0.10, fridge
    # door_l 0.46 -> 0.15), PE 0.25 -> 0.17 cm
    polish_free_tol: float = 2.5e-3  # the free fit is taken unless its depth agreement is this much below the held
    # one's. Where it took a tilted hinge back it scored from 9e-4 above to 1.8e-3 below (swivel_sensor_s0 seed 1,
    # three runs: refused at a tolerance of 1e-3, AE 2.37 deg; 6e-4 below, 1.00 deg; 1.8e-3 below, 0.08 deg); where
    # it tilted a right one 5.5e-3 to 6.5e-3 below (the laptop lid, three runs: 0.93 -> 1.17 deg)
    polish_anchors: int = 6  # frames whose label points are each fitted, their axes averaged (polish.py). Sensor
    # bench (fast, seed 0, all 19 parts): mean AE 0.51 -> 0.27 deg, PE 0.17 -> 0.07 cm (11 hinges 0.41 -> 0.13 deg,
    # 6 drawers 0.36 -> 0.12; seed 1: 0.29 deg, PE 0.09 cm); slowest scene 152 -> 210 s (seed 1: 227 s, fridge)
    polish_max_points: int = 4000  # label points per anchor (the old one-fit polish, same hinges: mean AE 0.50 deg
    # with 2000, 0.43 with 8000: each point carries its anchor's depth noise)
    polish_slides: bool = True  # T parts too (direction and joint values; the sensor drawers 0.36 -> 0.12 deg)
    hold_fitted_slides: bool = True  # a T part whose direction the init fitted to its tracks' pixels (monocular
    # depth; slide_fit.py) keeps that direction here (not in the paper: the paper preset turns it off)
    # under monocular-like depth (the init's preprocess.depth_spread >= mono_spread; for_depth): every loss but
    # L_rend and the polish see depth that disagrees with itself by 1-4 % across views. Mono bench, the 8 R / RT
    # parts of cupboard / laptop / lift chair / swivel / door (fast, seed 0), mean PE init 1.82 cm; optimised with
    # lr_point 4e-3 / 1e-3 / 0: 2.54 / 1.83 / 1.89 cm (AE 2.18 / 2.33 / 2.62 deg; the door needs its point free:
    # 5.97 -> 0.46 / 0.43 / 2.49 cm). The polish, a fit to that depth, raised the mean PE in each of four such
    # runs (+0.07 to +0.13 cm), though its depth agreement rose: it is off there
    mono_spread: float = MONO_LIKE_SPREAD
    lr_point_mono: float | None = 1e-3  # m; None: lr_point
    lambda_depth_mono: float | None = 100.0  # None: lambda_depth. Under monocular depth the parts' surfels carry
    # frame 0's own depth error and the axes move to fit it (fridge_mono_s1 with frame 0's exact depth swapped in:
    # PE 4.80 / 1.88 / 0.25 -> 1.63 / 1.03 / 0.87 cm); the other frames' depth, each wrong in its own way, pulls the
    # motions toward what they agree on. Mono bench (fast, seed 0, 19 parts): mean PE 1.85 -> 1.52 cm, AE 0.96 ->
    # 0.93 deg, IoU 0.852 -> 0.851 (seed 1, fridge + cupboard: AE 0.97 -> 0.88, PE 1.15 -> 1.47: the PE change is
    # within the run-to-run spread); frame 0 included: PE 1.41, AE 0.96; lambda 300: PE 1.75, AE 0.91. A per-part
    # scale of the surfels along frame 0's rays as well: PE 1.66, AE 0.95, IoU 0.844 (it pushed the flat door's
    # slider behind the panel it slides over: IoU 0.97 -> 0.87). Sensor bench at 100: AE 0.262 -> 0.298 deg (the
    # drawers' shared slide 0.13 -> 0.21), PE 0.067 -> 0.072 cm: there the polish fits the axes to the depth already
    polish_axes_mono: bool = False
    # a second start along each hinge's face edge under monocular-like depth, kept per part where a short
    # optimisation from it renders the part better (optimise/starts.py; not in the paper)
    screen_starts: bool = False  # for_depth sets screen_starts_mono under monocular-like depth
    screen_starts_mono: bool = True
    start_iterations: int = 300  # each start's short optimisation (fast preset: 0.3 of the full run)
    start_min_deg: float = 3.0  # an edge direction this close to the axis is not tried
    start_max_deg: float = 25.0  # ... nor one this far (no edge of the face is the hinge)
    start_min_gain: float = 0.02  # relative drop of the part's rendering error the edge start must bring
    plane_labels: bool = True  # the rendered labels' pixels on a static plane that the part's motion maps onto
    # itself (the floor under a door turning about a vertical hinge) go back to static (video2sim/planes.py; not in
    # the paper). Labels re-rendered from the bench checkpoints (fast, seed 0): fridge_mono_s1 door_l IoU 0.666 ->
    # 0.879 (a floor patch of 540 px); held-out drawer_sensor_s2 0.721 / 0.623 -> 0.955 / 0.948, fridge_sensor_s2
    # door 0.798 -> 0.881; the other parts of both suites unchanged but one drawer (0.948 -> 0.945)
    polish_sigma: float = 0.005  # m, the agreement's scale (initialise._depth_score)
    polish_min_gain: float = 0.0
    snap_labels: bool = True  # the rendered label maps' borders re-cut along the image's edges (boundaries.py), as
    # `analyze --init-only` does its own; the optimisation itself starts from unsnapped labels (pipeline.analyze_full)
    # runtime
    device: str = "cpu"
    backend: str = "auto"
    torch_threads: int = 1  # intra-op threads of the (small) torch ops on CPU; the rasteriser has its own
    log_every: int = 10

    def alpha_min(self, radius: float) -> float:
        return self.alpha_min_frac * radius


def for_depth(cfg: OptimConfig, spread: float | None) -> OptimConfig:
    """The configuration for a capture whose depth disagrees with itself across views by
    ``spread`` (depth_align.depth_spread, the init's preprocess block): at or above
    cfg.mono_spread the monocular settings replace lr_point, polish_axes and lambda_depth."""
    if spread is None or spread < cfg.mono_spread:
        return cfg
    return replace(cfg, lr_point=cfg.lr_point if cfg.lr_point_mono is None else cfg.lr_point_mono,
                   polish_axes=cfg.polish_axes and cfg.polish_axes_mono, screen_starts=cfg.screen_starts_mono,
                   lambda_depth=cfg.lambda_depth if cfg.lambda_depth_mono is None else cfg.lambda_depth_mono)


def preset(name: str, **overrides) -> OptimConfig:
    """``paper``: the paper's iterations and thresholds at full resolution. ``fast``: fewer
    iterations at half resolution for 2 CPU cores (the CPU default)."""
    if name == "paper":
        cfg = OptimConfig(sh_degree=3, shading=False, polish_axes=False, hold_fitted_slides=False, lr_point_mono=None,
                          lambda_depth_mono=None, screen_starts_mono=False, plane_labels=False, merge_tiny_parts=False)
    elif name == "fast":
        cfg = OptimConfig(iterations=1000, iter_judge=500, downscale=2, later_frame_step=10,
                          lr_dphi=6e-3, lr_dalpha=3e-3, lr_direction=4e-3, lr_point=4e-3, lr_final_frac=0.05,
                          motion_points=200)
    else:
        raise ValueError(f"unknown preset {name!r}: fast or paper")
    return replace(cfg, **overrides)
