"""Cross-simulator agreement: link poses of the URDF in PyBullet and in yourdfpy, and of
the USD read back with usd-core, against MuJoCo's (MJCF) at sampled joint values.

Configurations: zero, every independent joint at its lower limit, at its upper limit,
and ``samples`` uniform random ones inside the limits. Follower (mimic) joints are set
by each format's own coupling: MJCF equality polycoef (MuJoCo), URDF ``<mimic>``
(yourdfpy applies it itself; PyBullet ignores mimic, so the follower is set from the
URDF's mimic and a JOINT_GEAR constraint couples the pair), the USD
``video2sim:mimic`` attributes (exporters/usd.py). usd-core has no kinematics solver:
the USD's poses are composed from its own data (body Xforms at zero, joint
localPos/localRot 0/1, axis X, values in radians for the motion).

PyBullet's gear constraint is also measured dynamically: the leader driven by position
control, the follower moved only by the constraint, the ratio must equal the pitch.
"""

from __future__ import annotations

import numpy as np

from sim_checks.config import CrossSimConfig
from sim_checks.mj import MjArticulation, compile_mjcf
from sim_checks.observations import AssetInfo
from sim_checks.physics import _pose_err
from video2sim.geometry import rotation_about


def sample_configs(art: MjArticulation, cfg: CrossSimConfig) -> list[dict[str, float]]:
    rng = np.random.default_rng(cfg.seed)
    lead = art.leaders
    out = [{j.name: 0.0 for j in lead}, {j.name: j.lower for j in lead}, {j.name: j.upper for j in lead}]
    for _ in range(cfg.samples):
        out.append({j.name: float(rng.uniform(j.lower, j.upper)) for j in lead})
    return out


def _urdf_mimics(urdf) -> dict[str, tuple[str, float, float]]:
    from lxml import etree

    out = {}
    for j in etree.parse(str(urdf)).getroot().findall("joint"):
        mim = j.find("mimic")
        if mim is not None:
            out[j.get("name")] = (mim.get("joint"), float(mim.get("multiplier", 1)), float(mim.get("offset", 0)))
    return out


# --------------------------------------------------------------------------- PyBullet


class PyBulletURDF:
    def __init__(self, urdf):
        import pybullet as p

        self.p = p
        self.cid = p.connect(p.DIRECT)
        self.body = p.loadURDF(str(urdf), useFixedBase=True, flags=p.URDF_USE_INERTIA_FROM_FILE,
                               physicsClientId=self.cid)
        self.jidx, self.links = {}, {}
        for i in range(p.getNumJoints(self.body, physicsClientId=self.cid)):
            info = p.getJointInfo(self.body, i, physicsClientId=self.cid)
            self.jidx[info[1].decode()] = i
            self.links[info[12].decode()] = i
        self.base = p.getBodyInfo(self.body, physicsClientId=self.cid)[0].decode()
        self.mimics = _urdf_mimics(urdf)
        self.gears = {}
        for f, (lead, mult, _off) in self.mimics.items():
            c = p.createConstraint(self.body, self.jidx[lead], self.body, self.jidx[f], p.JOINT_GEAR, [1, 0, 0],
                                   [0, 0, 0], [0, 0, 0], physicsClientId=self.cid)
            p.changeConstraint(c, gearRatio=-1.0 / mult if mult else 0.0, maxForce=1e5, erp=0.2,
                               physicsClientId=self.cid)
            self.gears[f] = c

    def close(self):
        self.p.disconnect(self.cid)

    def set(self, q: dict[str, float]) -> None:
        qq = dict(q)
        for f, (lead, mult, off) in self.mimics.items():
            qq[f] = mult * qq.get(lead, 0.0) + off
        for name, i in self.jidx.items():
            self.p.resetJointState(self.body, i, qq.get(name, 0.0), 0.0, physicsClientId=self.cid)

    def poses(self) -> dict[str, np.ndarray]:
        p = self.p
        out = {}
        pos, orn = p.getBasePositionAndOrientation(self.body, physicsClientId=self.cid)
        dyn = p.getDynamicsInfo(self.body, -1, physicsClientId=self.cid)
        inv = p.invertTransform(dyn[3], dyn[4])
        bpos, born = p.multiplyTransforms(pos, orn, inv[0], inv[1])
        out[self.base] = _T(bpos, born)
        for name, i in self.links.items():
            st = p.getLinkState(self.body, i, computeForwardKinematics=True, physicsClientId=self.cid)
            out[name] = _T(st[4], st[5])
        return out

    def gear_ratio(self, leader: str, follower: str, target: float, steps: int = 480) -> tuple[float, float]:
        """Drive ``leader`` to ``target`` by position control; the follower moves only by
        the gear constraint. Returns (leader value, follower value)."""
        p = self.p
        self.set({})
        for name, i in self.jidx.items():  # free every joint's default velocity motor
            p.setJointMotorControl2(self.body, i, p.VELOCITY_CONTROL, force=0, physicsClientId=self.cid)
        p.setGravity(0, 0, 0, physicsClientId=self.cid)
        p.setJointMotorControl2(self.body, self.jidx[leader], p.POSITION_CONTROL, targetPosition=target,
                                force=1e4, physicsClientId=self.cid)
        for _ in range(steps):
            p.stepSimulation(physicsClientId=self.cid)
        a = p.getJointState(self.body, self.jidx[leader], physicsClientId=self.cid)[0]
        b = p.getJointState(self.body, self.jidx[follower], physicsClientId=self.cid)[0]
        return float(a), float(b)


def _T(pos, quat_xyzw) -> np.ndarray:
    from scipy.spatial.transform import Rotation

    T = np.eye(4)
    T[:3, :3] = Rotation.from_quat(quat_xyzw).as_matrix()
    T[:3, 3] = pos
    return T


# --------------------------------------------------------------------------- yourdfpy


class YourdfpyURDF:
    def __init__(self, urdf):
        import yourdfpy

        self.u = yourdfpy.URDF.load(str(urdf), load_meshes=False, build_scene_graph=True,
                                    build_collision_scene_graph=False)

    def set(self, q: dict[str, float]) -> None:
        self.u.update_cfg({n: q.get(n, 0.0) for n in self.u.actuated_joint_names})

    def poses(self) -> dict[str, np.ndarray]:
        return {ln: np.asarray(self.u.get_transform(ln, self.u.base_link), float) for ln in self.u.link_map}

    def close(self):
        pass


# --------------------------------------------------------------------------- USD


class UsdArticulation:
    def __init__(self, usd):
        from pxr import Gf, Usd, UsdGeom, UsdPhysics

        from exporters.usd import read_mimics

        stage = Usd.Stage.Open(str(usd))
        cache = UsdGeom.XformCache()

        def mat(q, p):
            T = np.eye(4)
            T[:3, :3] = np.array(Gf.Matrix3d(Gf.Rotation(q)).GetTranspose())
            T[:3, 3] = np.array(p)
            return T

        self.zero, self.joints, self.names = {}, {}, {}
        for prim in stage.Traverse():
            if prim.HasAPI(UsdPhysics.RigidBodyAPI):
                self.zero[str(prim.GetPath())] = np.array(cache.GetLocalToWorldTransform(prim)).T
                self.names[str(prim.GetPath())] = prim.GetName()
        for prim in stage.Traverse():
            for cls, kind in ((UsdPhysics.RevoluteJoint, "revolute"), (UsdPhysics.PrismaticJoint, "prismatic")):
                if prim.IsA(cls):
                    j = cls(prim)
                    ax = {"X": 0, "Y": 1, "Z": 2}[j.GetAxisAttr().Get()]
                    self.joints[str(prim.GetPath())] = dict(
                        name=prim.GetName(), kind=kind, axis=np.eye(3)[ax],
                        body0=str(j.GetBody0Rel().GetTargets()[0]), body1=str(j.GetBody1Rel().GetTargets()[0]),
                        J0=mat(j.GetLocalRot0Attr().Get(), j.GetLocalPos0Attr().Get()),
                        J1=mat(j.GetLocalRot1Attr().Get(), j.GetLocalPos1Attr().Get()))
        self.mimics = read_mimics(stage)
        self.q = {}

    def set(self, q: dict[str, float]) -> None:
        qq = {}
        for path, jd in self.joints.items():
            qq[path] = float(q.get(jd["name"], 0.0))
        for f, (lead, c0, mult) in self.mimics.items():
            qq[f] = c0 + mult * qq[lead]
        self.q = qq

    def poses(self) -> dict[str, np.ndarray]:
        world = {}
        children = {jd["body1"] for jd in self.joints.values()}
        for b in self.zero:
            if b not in children:
                world[b] = self.zero[b]
        pending = dict(self.joints)
        while pending:
            done = [p for p, jd in pending.items() if jd["body0"] in world]
            if not done:
                break
            for p in done:
                jd = pending.pop(p)
                M = np.eye(4)
                v = self.q.get(p, 0.0)
                if jd["kind"] == "revolute":
                    M[:3, :3] = rotation_about(jd["axis"], v)
                else:
                    M[:3, 3] = jd["axis"] * v
                world[jd["body1"]] = world[jd["body0"]] @ jd["J0"] @ M @ np.linalg.inv(jd["J1"])
        return {self.names[b]: T for b, T in world.items()}

    def close(self):
        pass


# --------------------------------------------------------------------------- check


def cross_sim_checks(asset: AssetInfo, cfg: CrossSimConfig) -> dict:
    m = compile_mjcf(asset.mjcf)
    art = MjArticulation(m)
    configs = sample_configs(art, cfg)
    ref = []
    for q in configs:
        art.set_config(q)
        ref.append({b: art.body_pose(b) for b in art.body_names()})
    out, fails = {"configs": configs, "simulators": {}}, []
    openers = {"pybullet": (asset.urdf, PyBulletURDF), "yourdfpy": (asset.urdf, YourdfpyURDF),
               "usd": (asset.usd, UsdArticulation)}
    for name in cfg.simulators:
        path, cls = openers[name]
        if path is None:
            fails.append(f"{name}: the asset has no {'model.urdf' if name != 'usd' else 'model.usda'} to compare")
            continue
        sim = cls(path)
        try:
            per_link: dict[str, list] = {}
            missing = set()
            for q, r in zip(configs, ref):
                sim.set(q)
                got = sim.poses()
                for ln, T in r.items():
                    if ln not in got:
                        missing.add(ln)
                        continue
                    per_link.setdefault(ln, []).append(_pose_err(got[ln], T))
            links = {ln: {"max_pos_err_m": max(e[0] for e in v), "max_rot_err_deg": max(e[1] for e in v)}
                     for ln, v in per_link.items()}
            rec = {"links": links, "missing_links": sorted(missing),
                   "max_pos_err_m": max((v["max_pos_err_m"] for v in links.values()), default=None),
                   "max_rot_err_deg": max((v["max_rot_err_deg"] for v in links.values()), default=None)}
            for ln in sorted(missing):
                fails.append(f"{name}: link {ln} of the MJCF is missing")
            for ln, v in links.items():
                if v["max_pos_err_m"] > cfg.pos_tol_m or v["max_rot_err_deg"] > cfg.rot_tol_deg:
                    fails.append(f"link {ln}: {name} pose differs from MuJoCo by {1e3 * v['max_pos_err_m']:.3f} mm / "
                                 f"{v['max_rot_err_deg']:.3f} deg (> {1e3 * cfg.pos_tol_m:g} mm / {cfg.rot_tol_deg:g} deg)")
            if name == "pybullet":
                gears = []
                for f, (lead, mult, off) in sim.mimics.items():
                    L = art.by_name[lead]
                    target = L.lower + 0.7 * L.span
                    a, b = sim.gear_ratio(lead, f, target)
                    ratio = (b - off) / a if abs(a) > 1e-9 else float("nan")
                    rel = abs(ratio - mult) / max(abs(mult), 1e-12)
                    gears.append({"leader": lead, "follower": f, "leader_value": a, "follower_value": b,
                                  "ratio": ratio, "pitch": mult, "rel_err": rel})
                    if not rel <= cfg.gear_rel_tol:
                        fails.append(f"link {art.by_name[f].body}: PyBullet gear constraint {lead}->{f} gave ratio "
                                     f"{ratio:.5g}, pitch {mult:.5g} ({100 * rel:.2f}% > {100 * cfg.gear_rel_tol:g}%)")
                rec["gear"] = gears
            out["simulators"][name] = rec
        finally:
            sim.close()
    out["passed"] = not fails
    out["failures"] = fails
    return out
