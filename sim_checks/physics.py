"""Physics sanity of the exported MJCF in MuJoCo.

1. Menagerie-style stepping: ``seconds`` of simulation under a random walk of every
   actuator's control inside its range; fails on any MuJoCo warning counter
   (``data.warning[i].number``) or a non-finite state.
2. Actuator sweeps (gravity off, so the servo's gravity sag does not blur the test):
   each independent joint, driven by its position actuator from joint zero to its upper
   and lower limit, must reach the target, move its child body exactly as the ideal joint
   motion would (rotation about the joint's world axis through its anchor, or translation
   along it) while the other independent joints stay put; driven beyond each limit (control
   limits lifted), it must stop at the limit (soft-limit penetration <= ``limit_tol``).
3. Helical pairs: the leader hinge driven to several angles (gravity on); the follower
   slide, coupled only by the soft equality, must sit at pitch x angle: the measured
   slide/hinge ratio equals the pitch and the residual stays under ``pitch_abs_tol_m``.
"""

from __future__ import annotations

import numpy as np
import mujoco

from sim_checks.config import PhysicsConfig
from sim_checks.mj import MjArticulation, MjJoint, compile_mjcf
from sim_checks.observations import AssetInfo
from video2sim.geometry import rotation_about


def _warnings(d) -> dict[str, int]:
    return {mujoco.mjtWarning(i).name: int(d.warning[i].number) for i in range(int(mujoco.mjtWarning.mjNWARNING))
            if int(d.warning[i].number)}


def _pose_err(A: np.ndarray, B: np.ndarray) -> tuple[float, float]:
    """(position error m, rotation error deg) between two 4x4 poses."""
    dp = float(np.linalg.norm(A[:3, 3] - B[:3, 3]))
    c = (np.trace(A[:3, :3].T @ B[:3, :3]) - 1) / 2
    return dp, float(np.degrees(np.arccos(np.clip(c, -1, 1))))


def noise_stepping(m, cfg: PhysicsConfig) -> dict:
    d = mujoco.MjData(m)
    rng = np.random.default_rng(cfg.seed)
    lo, hi = m.actuator_ctrlrange[:, 0].copy(), m.actuator_ctrlrange[:, 1].copy()
    ctrl = np.clip(np.zeros(m.nu), lo, hi)
    nonfinite_at = None
    steps = int(round(cfg.seconds / m.opt.timestep))
    for k in range(steps):
        ctrl = np.clip(ctrl + rng.normal(0, cfg.noise, m.nu) * (hi - lo), lo, hi)
        d.ctrl[:] = ctrl
        mujoco.mj_step(m, d)
        if not (np.all(np.isfinite(d.qpos)) and np.all(np.isfinite(d.qvel))):
            nonfinite_at = k * m.opt.timestep
            break
    warn = _warnings(d)
    fails = []
    if warn:
        fails.append(f"MuJoCo warnings while stepping {cfg.seconds:g} s under actuator noise: {warn}")
    if nonfinite_at is not None:
        fails.append(f"state became NaN/inf at t = {nonfinite_at:.3f} s under actuator noise")
    return {"seconds": cfg.seconds, "steps": steps, "warnings": warn, "nonfinite_at_s": nonfinite_at,
            "passed": not fails, "failures": fails}


def _ideal_motion(T0, jtype, axis_w, anchor_w, dq) -> np.ndarray:
    M = np.eye(4)
    if jtype == "revolute":
        R = rotation_about(axis_w, dq)
        M[:3, :3] = R
        M[:3, 3] = anchor_w - R @ anchor_w
    else:
        M[:3, 3] = axis_w * dq
    return M @ T0


def _run(m, d, art: MjArticulation, seconds: float, j: MjJoint, track: list | None = None) -> None:
    for _ in range(int(round(seconds / m.opt.timestep))):
        mujoco.mj_step(m, d)
        if track is not None:
            track.append(float(d.qpos[j.qposadr]))


def sweep_joint(asset: AssetInfo, j_name: str, cfg: PhysicsConfig) -> dict:
    m = compile_mjcf(asset.mjcf)
    m.opt.gravity[:] = 0
    art = MjArticulation(m)
    j = art.by_name[j_name]
    d = art.d
    a = j.actuator
    others = [k for k in art.leaders if k.name != j.name]
    out = {"joint": j.name, "link": j.body, "type": j.type, "range": [j.lower, j.upper], "targets": []}
    fails = []
    for target in (j.upper, j.lower):
        mujoco.mj_resetData(m, d)
        d.ctrl[:] = np.clip(0.0, m.actuator_ctrlrange[:, 0], m.actuator_ctrlrange[:, 1])
        mujoco.mj_forward(m, d)
        T0 = art.body_pose(j.body)
        anchor, axis = d.xanchor[j.id].copy(), d.xaxis[j.id].copy()
        q0 = float(d.qpos[j.qposadr])
        others0 = {k.name: float(d.qpos[k.qposadr]) for k in others}
        d.ctrl[a] = target
        _run(m, d, art, cfg.sweep_seconds, j)
        q = float(d.qpos[j.qposadr])
        T1 = art.body_pose(j.body)
        dp, dr = _pose_err(T1, _ideal_motion(T0, j.type, axis, anchor, q - q0))
        drift = max((abs(float(d.qpos[k.qposadr]) - others0[k.name]) / max(k.span, 1e-9) for k in others), default=0.0)
        reach = abs(q - target) / j.span
        # beyond the limit, control limits lifted: the joint limit must stop it
        over = target + np.sign(target - 0.5 * (j.lower + j.upper)) * cfg.overdrive * j.span
        limited = m.actuator_ctrllimited[a]
        m.actuator_ctrllimited[a] = 0
        d.ctrl[a] = over
        traj: list[float] = []
        _run(m, d, art, cfg.sweep_seconds, j, traj)
        m.actuator_ctrllimited[a] = limited
        traj = np.asarray(traj)
        pen = float(np.max(traj - j.upper) if target == j.upper else np.max(j.lower - traj)) / j.span
        warn = _warnings(d)
        rec = {"target": target, "reached": q, "reach_err_frac": reach, "dof_pos_err_m": dp, "dof_rot_err_deg": dr,
               "other_joint_drift_frac": drift, "overdrive_target": float(over),
               "limit_penetration_frac": max(pen, 0.0), "final_at_limit": float(traj[-1]), "warnings": warn}
        out["targets"].append(rec)
        side = "upper" if target == j.upper else "lower"
        where = f"joint {j.name} (link {j.body})"
        if reach > cfg.reach_tol:
            fails.append(f"{where}: driven to its {side} limit {target:.4g} it reached {q:.4g} "
                         f"({100 * reach:.1f}% of the range off > {100 * cfg.reach_tol:.0f}%)")
        if dp > cfg.dof_pos_tol_m or dr > cfg.dof_rot_tol_deg:
            fails.append(f"{where}: link moved off the joint's DOF by {1e3 * dp:.2f} mm / {dr:.3f} deg "
                         f"(> {1e3 * cfg.dof_pos_tol_m:g} mm / {cfg.dof_rot_tol_deg:g} deg)")
        if drift > cfg.reach_tol:
            fails.append(f"{where}: driving it moved other joints by {100 * drift:.1f}% of their range")
        if pen > cfg.limit_tol:
            fails.append(f"{where}: driven past its {side} limit it overshot by {100 * pen:.1f}% of the range "
                         f"(> {100 * cfg.limit_tol:.0f}%)")
        if abs(traj[-1] - target) / j.span > cfg.reach_tol + cfg.limit_tol:
            fails.append(f"{where}: driven past its {side} limit it stopped at {traj[-1]:.4g}, not at {target:.4g}")
        if warn:
            fails.append(f"{where}: MuJoCo warnings during the sweep: {warn}")
    out["passed"] = not fails
    out["failures"] = fails
    return out


def helical_pitch(asset: AssetInfo, follower: str, cfg: PhysicsConfig, observed_pitch: float | None = None) -> dict:
    m = compile_mjcf(asset.mjcf)
    art = MjArticulation(m)
    f = art.by_name[follower]
    L = art.joints[f.leader]
    d = art.d
    pitch = float(f.polycoef[1])
    fails = []
    where = f"helical joint {L.name}/{f.name} (link {f.body})"
    if L.actuator is None:
        return {"leader": L.name, "follower": f.name, "passed": False,
                "failures": [f"{where}: the leader joint has no actuator to drive it"]}
    mujoco.mj_resetData(m, d)
    mujoco.mj_forward(m, d)
    samples = []
    for frac in (0.25, 0.75, 0.5, 0.9):
        target = L.lower + frac * L.span
        d.ctrl[L.actuator] = target
        for _ in range(int(round(cfg.sweep_seconds / m.opt.timestep))):
            mujoco.mj_step(m, d)
        samples.append((float(d.qpos[L.qposadr]), float(d.qpos[f.qposadr])))
    s = np.asarray(samples)
    A = np.stack([s[:, 0], np.ones(len(s))], 1)
    slope, icpt = np.linalg.lstsq(A, s[:, 1], rcond=None)[0]
    resid = float(np.max(np.abs(s[:, 1] - np.array([art.follower_value(f, x) for x in s[:, 0]]))))
    rel = abs(slope - pitch) / max(abs(pitch), 1e-9)
    warn = _warnings(d)
    if rel > cfg.pitch_rel_tol:
        fails.append(f"{where}: measured slide/hinge ratio {slope:.5g} m/rad != pitch {pitch:.5g} "
                     f"({100 * rel:.2f}% > {100 * cfg.pitch_rel_tol:g}%)")
    if resid > cfg.pitch_abs_tol_m:
        fails.append(f"{where}: slide is {1e3 * resid:.3f} mm off pitch x angle (> {1e3 * cfg.pitch_abs_tol_m:g} mm)")
    if warn:
        fails.append(f"{where}: MuJoCo warnings while driving the helical pair: {warn}")
    return {"leader": L.name, "follower": f.name, "link": f.body, "pitch_model": pitch,
            "pitch_observed": observed_pitch, "pitch_measured": float(slope), "ratio_rel_err": float(rel),
            "max_residual_m": resid, "samples": samples, "warnings": warn, "passed": not fails, "failures": fails}


def physics_checks(asset: AssetInfo, cfg: PhysicsConfig, observed_pitch: dict[str, float] | None = None) -> dict:
    m = compile_mjcf(asset.mjcf)
    art = MjArticulation(m)
    noise = noise_stepping(m, cfg)
    sweeps = [sweep_joint(asset, j.name, cfg) for j in art.leaders if j.actuator is not None]
    unact = [f"joint {j.name} (link {j.body}): no actuator drives it" for j in art.leaders if j.actuator is None]
    unact += [f"joint {j.name} (link {j.body}): the MJCF gives it no limits" for j in art.joints if not j.limited]
    helical = [helical_pitch(asset, f.name, cfg, (observed_pitch or {}).get(f.name)) for f in art.followers]
    fails = noise["failures"] + unact + [x for s in sweeps for x in s["failures"]] + \
        [x for h in helical for x in h["failures"]]
    return {"noise": noise, "sweeps": sweeps, "helical": helical, "passed": not fails, "failures": fails}
