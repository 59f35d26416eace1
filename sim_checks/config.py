"""Thresholds and settings of ``video2sim check`` (every pass/fail figure comes from here
and is written into ``sim_check.json`` next to the measured value)."""

from __future__ import annotations

from dataclasses import asdict, dataclass, field


@dataclass
class ReplayConfig:
    iou_mean_min: float = 0.90  # per moving link, mean over the frames where it is visible
    iou_frame_min: float = 0.75  # per moving link, worst single frame (boundary-tolerant IoU) ...
    boundary_tol_px: int = 1  # ... disagreement within this many pixels of the other mask is excused
    depth_median_max_m: float = 0.02  # median |render - capture| depth on the link's pixels ...
    # ... or, where the capture's depth disagrees with itself across views by more (monocular depth), this many
    # times that spread (video2sim.depth_align.depth_spread, relative) x the link's median capture depth: an asset
    # cannot agree with one frame's depth better than the frames agree with each other. The bench's mono
    # captures' spreads are 1.3-3.9 %; door_mono_s1's analysed asset, whose replay IoU passes (0.93), had median
    # errors of 2.6 cm (base) and 4.0 cm (door) at spread 2.1 %; sensor spreads (0.4-0.9 %) keep the 2 cm bar
    depth_spread_factor: float = 1.0
    min_pixels: int = 20  # frames where mask and render both have fewer pixels are skipped
    # a rendered link pixel is "occluded by something outside the asset" (room, furniture,
    # an unmeshed part of the base) where the capture saw a surface this much nearer
    occlusion_tol_m: float = 0.03
    occlusion_tol_rel: float = 0.03
    renderer: str = "auto"  # auto | gl | raycast
    video: bool = True
    video_fps: int = 10


@dataclass
class PhysicsConfig:
    seconds: float = 1.0  # stepping under random actuator noise
    noise: float = 0.05  # ctrl random-walk step, fraction of the ctrl range
    seed: int = 0
    sweep_seconds: float = 1.5  # per target of an actuator sweep (gravity off)
    reach_tol: float = 0.05  # |q - target| at the end of a sweep, fraction of the range
    overdrive: float = 0.25  # beyond-limit target, fraction of the range
    limit_tol: float = 0.03  # allowed soft-limit penetration, fraction of the range
    dof_pos_tol_m: float = 1e-3  # child-body motion vs the ideal joint motion
    dof_rot_tol_deg: float = 0.1
    pitch_rel_tol: float = 0.01  # measured slide/hinge ratio vs pitch
    pitch_abs_tol_m: float = 2e-4  # max |slide - pitch * hinge| after settling


@dataclass
class CrossSimConfig:
    samples: int = 6  # random configurations (plus zero, all-lower, all-upper)
    seed: int = 0
    pos_tol_m: float = 1e-3
    rot_tol_deg: float = 0.1
    gear_rel_tol: float = 0.01  # PyBullet gear constraint: measured ratio vs pitch
    simulators: tuple = ("pybullet", "yourdfpy", "usd")


@dataclass
class CheckConfig:
    replay: ReplayConfig = field(default_factory=ReplayConfig)
    physics: PhysicsConfig = field(default_factory=PhysicsConfig)
    cross_sim: CrossSimConfig = field(default_factory=CrossSimConfig)
    run_physics: bool = True
    run_cross_sim: bool = True

    def to_dict(self) -> dict:
        d = asdict(self)
        d["cross_sim"]["simulators"] = list(self.cross_sim.simulators)
        return d
