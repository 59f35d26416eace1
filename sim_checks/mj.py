"""The exported MJCF in MuJoCo: joints, mimic couplings (equality polycoef) and a
kinematic configuration setter shared by the replay, physics and cross-simulator checks.

The MJCF equality that couples a helical pair is soft and ``mj_forward`` does not
enforce it, so a kinematic configuration sets the follower joint itself from the
equality's polynomial (``joint1 = c0 + c1 q2 + c2 q2^2 + ...``)."""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

os.environ.setdefault("MUJOCO_GL", "egl")
import mujoco  # noqa: E402

from video2sim.errors import UserError  # noqa: E402


@dataclass
class MjJoint:
    name: str
    id: int
    type: str  # "revolute" | "prismatic"
    qposadr: int
    dofadr: int
    body: str  # child body = link name
    lower: float
    upper: float
    actuator: int | None  # position actuator driving it, if any
    limited: bool = True
    leader: int | None = None  # joint id this one follows through an equality
    polycoef: np.ndarray | None = None

    @property
    def span(self) -> float:
        return self.upper - self.lower


def compile_mjcf(path: Path, camera: tuple[int, int] | None = None) -> mujoco.MjModel:
    """Compile ``model.xml``; with ``camera=(W, H)`` add a world camera ``v2s_check_cam``
    with explicit intrinsics (resolution, sensor size, focal / principal pixels)."""
    try:
        spec = mujoco.MjSpec.from_file(str(path))
        if camera is not None:
            W, H = camera
            cam = spec.worldbody.add_camera(name="v2s_check_cam")
            cam.resolution = [W, H]
            cam.sensor_size = [W * PIXEL, H * PIXEL]
            cam.focal_pixel = [float(W), float(W)]
            cam.principal_pixel = [0.0, 0.0]
            spec.visual.global_.offwidth = max(int(W), spec.visual.global_.offwidth)
            spec.visual.global_.offheight = max(int(H), spec.visual.global_.offheight)
        return spec.compile()
    except ValueError as exc:  # MjSpec raises ValueError on XML / compile errors
        raise UserError(f"MuJoCo cannot load {path}: {str(exc).splitlines()[0]}: re-export the asset")


PIXEL = 1e-3  # sensor length units per pixel of the check camera


class MjArticulation:
    """Joints of a compiled model and a kinematic setter."""

    def __init__(self, m: mujoco.MjModel):
        self.m = m
        self.d = mujoco.MjData(m)
        act_of = {}
        for a in range(m.nu):
            if int(m.actuator_trntype[a]) == int(mujoco.mjtTrn.mjTRN_JOINT):
                act_of[int(m.actuator_trnid[a, 0])] = a
        self.joints: list[MjJoint] = []
        for i in range(m.njnt):
            jt = int(m.jnt_type[i])
            if jt not in (int(mujoco.mjtJoint.mjJNT_HINGE), int(mujoco.mjtJoint.mjJNT_SLIDE)):
                raise UserError(f"joint {m.joint(i).name!r} is neither hinge nor slide: "
                                "check only supports assets written by `video2sim export`")
            lo, hi = m.jnt_range[i]  # kept even where the limit is disabled (limited="false")
            self.joints.append(MjJoint(m.joint(i).name, i, "revolute" if jt == int(mujoco.mjtJoint.mjJNT_HINGE)
                                       else "prismatic", int(m.jnt_qposadr[i]), int(m.jnt_dofadr[i]),
                                       m.body(int(m.jnt_bodyid[i])).name, float(lo), float(hi), act_of.get(i),
                                       limited=bool(m.jnt_limited[i])))
        for e in range(m.neq):
            if int(m.eq_type[e]) == int(mujoco.mjtEq.mjEQ_JOINT) and m.eq_obj2id[e] >= 0:
                f = self.joints[int(m.eq_obj1id[e])]
                f.leader = int(m.eq_obj2id[e])
                f.polycoef = np.array(m.eq_data[e][:5], float)
        self.by_name = {j.name: j for j in self.joints}

    @property
    def leaders(self) -> list[MjJoint]:
        return [j for j in self.joints if j.leader is None]

    @property
    def followers(self) -> list[MjJoint]:
        return [j for j in self.joints if j.leader is not None]

    def follower_value(self, j: MjJoint, q_leader: float) -> float:
        return float(np.polyval(j.polycoef[::-1], q_leader))

    def full_config(self, q: dict[str, float]) -> dict[str, float]:
        out = {j.name: float(q.get(j.name, 0.0)) for j in self.leaders}
        for j in self.followers:
            out[j.name] = self.follower_value(j, out[self.joints[j.leader].name])
        return out

    def set_config(self, q: dict[str, float]) -> dict[str, float]:
        """Set every leader joint from ``q`` (missing: 0) and each follower from its
        coupling; run kinematics. Returns the full configuration."""
        qq = self.full_config(q)
        self.d.qpos[:] = 0
        for name, v in qq.items():
            self.d.qpos[self.by_name[name].qposadr] = v
        mujoco.mj_kinematics(self.m, self.d)
        return qq

    def body_pose(self, name: str) -> np.ndarray:
        b = self.m.body(name).id
        T = np.eye(4)
        T[:3, :3] = self.d.xmat[b].reshape(3, 3)
        T[:3, 3] = self.d.xpos[b]
        return T

    def body_names(self) -> list[str]:
        return [self.m.body(i).name for i in range(1, self.m.nbody)]
