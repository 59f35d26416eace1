"""Round trip of every exporter through its official parser (one parametrised test),
MuJoCo behaviour of the MJCF (helical coupling, Menagerie-style stepping)."""

from __future__ import annotations

import os
import shutil
import subprocess

os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np
import pytest
import trimesh

from exporters import FORMATS, export_all
from video2sim.articulation import ArticulatedModel, PartMotion, build_model
from video2sim.collision import CollisionConfig

N = 30
PITCH = 0.012  # m/rad


def _box(extents, center):
    m = trimesh.creation.box(extents=extents)
    m.apply_translation(center)
    m.visual.vertex_colors = np.tile([180, 120, 60, 255], (len(m.vertices), 1))
    return m


def box_model() -> ArticulatedModel:
    """A cabinet with a door (R), a drawer (T), a helical knob (RT, pitch) and a
    cylindrical swivel (RT, no pitch) on an oblique axis; one link frame rotated."""
    s = np.linspace(0, 1, N)
    oblique = np.array([0.2, -0.1, 1.0]) / np.linalg.norm([0.2, -0.1, 1.0])
    parts = [
        PartMotion(1, "door", "R", np.array([0, 0, 1.0]), np.array([0.4, -0.26, 0.4]), 1.2 * s, np.zeros(N)),
        PartMotion(2, "drawer", "T", np.array([0, -1.0, 0]), None, np.zeros(N), 0.3 * s),
        PartMotion(3, "knob", "RT", np.array([0, -1.0, 0]), np.array([-0.2, -0.27, 0.6]), 3.0 * s, PITCH * 3.0 * s,
                   pitch=PITCH),
        PartMotion(4, "swivel", "RT", oblique, np.array([0.0, 0.0, 0.85]), 1.5 * s, 0.1 * s, pitch=None),
    ]
    meshes = {
        0: _box([0.8, 0.5, 0.8], [0, 0, 0.4]),
        1: _box([0.38, 0.02, 0.3], [0.21, -0.26, 0.55]),
        2: _box([0.4, 0.45, 0.15], [-0.15, -0.03, 0.15]),
        3: _box([0.05, 0.04, 0.05], [-0.2, -0.29, 0.6]),
        4: _box([0.3, 0.3, 0.05], [0.0, 0.0, 0.85]),
    }
    model = build_model("cabinet", parts, meshes, CollisionConfig(method="hull"))
    rotate_link_frame(model, "door", trimesh.transformations.euler_matrix(0.3, -0.5, 1.1))
    rotate_link_frame(model, "knob_carrier", trimesh.transformations.euler_matrix(-1.0, 0.4, 0.2))
    model.validate()
    return model


def rotate_link_frame(model: ArticulatedModel, name: str, Rh: np.ndarray) -> None:
    """Re-express link ``name`` in a frame rotated by ``Rh`` (same geometry, new axes)."""
    lk = model.link(name)
    Ri = np.linalg.inv(Rh)
    pj = model.parent_joint(name)
    pj.origin = pj.origin @ Rh
    pj.axis = Ri[:3, :3] @ pj.axis
    for j in model.child_joints(name):
        j.origin = Ri @ j.origin
    lk.pose0 = lk.pose0 @ Rh
    for m in [lk.visual, *lk.collision]:
        if m is not None:
            m.apply_transform(Ri)
    if lk.inertial is not None:
        R = Ri[:3, :3]
        lk.inertial.com = R @ lk.inertial.com
        lk.inertial.inertia = R @ lk.inertial.inertia @ R.T


@pytest.fixture(scope="module")
def asset(tmp_path_factory):
    model = box_model()
    out = tmp_path_factory.mktemp("asset")
    paths = export_all(model, out)
    return model, out, paths


# ----------------------------------------------------------------- readers (official parsers)


def read_mujoco(path):
    import mujoco

    m = mujoco.MjModel.from_xml_path(str(path))
    d = mujoco.MjData(m)
    mujoco.mj_forward(m, d)
    out = {}
    for i in range(m.njnt):
        jt = m.joint(i)
        lim = tuple(m.jnt_range[i]) if m.jnt_limited[i] else None
        out[jt.name] = (d.joint(i).xanchor.copy(), d.joint(i).xaxis.copy(), lim)
    return out


def read_yourdfpy(path):
    import yourdfpy

    u = yourdfpy.URDF.load(str(path), load_meshes=False, build_collision_scene_graph=False)
    out = {}
    for name, j in u.joint_map.items():
        F = u.get_transform(j.parent, u.base_link) @ j.origin
        out[name] = (F[:3, 3], F[:3, :3] @ j.axis, (j.limit.lower, j.limit.upper))
    return out


def read_pybullet(path):
    import pybullet as p

    cid = p.connect(p.DIRECT)
    try:
        body = p.loadURDF(str(path), useFixedBase=True, flags=p.URDF_USE_INERTIA_FROM_FILE, physicsClientId=cid)
        out = {}
        for i in range(p.getNumJoints(body, physicsClientId=cid)):
            info = p.getJointInfo(body, i, physicsClientId=cid)
            st = p.getLinkState(body, i, computeForwardKinematics=True, physicsClientId=cid)
            pos = np.array(st[4])  # URDF link frame origin (= joint frame at zero)
            # PyBullet expresses jointAxis in the child's inertial (principal) frame
            R = np.array(p.getMatrixFromQuaternion(st[1])).reshape(3, 3)
            out[info[1].decode()] = (pos, R @ np.array(info[13]), (info[8], info[9]))
        return out
    finally:
        p.disconnect(cid)


def read_usd(path):
    from pxr import Gf, Usd, UsdGeom, UsdPhysics

    stage = Usd.Stage.Open(str(path))
    cache = UsdGeom.XformCache()
    out = {}
    for prim in stage.Traverse():
        for cls, rev in ((UsdPhysics.RevoluteJoint, True), (UsdPhysics.PrismaticJoint, False)):
            if prim.IsA(cls):
                j = cls(prim)
                body0 = stage.GetPrimAtPath(j.GetBody0Rel().GetTargets()[0])
                W = np.array(cache.GetLocalToWorldTransform(body0)).T  # Gf is row-vector
                q = j.GetLocalRot0Attr().Get()
                R = np.array(Gf.Matrix3d(Gf.Rotation(q)).GetTranspose())
                L = np.eye(4)
                L[:3, :3] = R
                L[:3, 3] = np.array(j.GetLocalPos0Attr().Get())
                F = W @ L
                ax = {"X": 0, "Y": 1, "Z": 2}[j.GetAxisAttr().Get()]
                lo, hi = j.GetLowerLimitAttr().Get(), j.GetUpperLimitAttr().Get()
                if rev:
                    lo, hi = np.radians(lo), np.radians(hi)
                out[prim.GetName()] = (F[:3, 3], F[:3, ax], (lo, hi))
    return out


def read_sdf(path):
    """SDF has no Python parser here: read poses per the SDF 1.10 spec with lxml."""
    from lxml import etree
    from scipy.spatial.transform import Rotation

    def pose(el):
        if el is None:
            return np.eye(4)
        v = np.array(el.text.split(), float)
        T = np.eye(4)
        T[:3, :3] = Rotation.from_euler("xyz", v[3:]).as_matrix()
        T[:3, 3] = v[:3]
        return T

    root = etree.parse(str(path)).getroot()
    assert root.get("version") == "1.10"
    model = root.find("model")
    links = {}
    for lk in model.findall("link"):
        pe = lk.find("pose")
        assert pe is None or pe.get("relative_to") in (None, "__model__")
        links[lk.get("name")] = pose(pe)
    out = {}
    for j in model.findall("joint"):
        if j.get("type") == "fixed":
            continue
        F = links[j.findtext("child")] @ pose(j.find("pose"))  # joint pose defaults to child frame
        ax = np.array(j.findtext("axis/xyz").split(), float)
        lim = (float(j.findtext("axis/limit/lower")), float(j.findtext("axis/limit/upper")))
        out[j.get("name")] = (F[:3, 3], F[:3, :3] @ ax, lim, j.get("type"))
    return out


PARSERS = ["mjcf-mujoco", "urdf-mujoco", "urdf-yourdfpy", "urdf-pybullet", "urdf-check_urdf", "usd-usdcore", "sdf-lxml"]


@pytest.mark.parametrize("parser", PARSERS)
def test_round_trip_joint_frames(asset, parser):
    """Joint axis and origin in the world frame (and limits) as read back by each format's
    parser equal the model's within 1e-6."""
    model, out, paths = asset
    fmt = parser.split("-")[0]
    path = paths[fmt]
    want = model.joint_frames_world()
    expected_names = {j.name for j in model.joints}
    if parser == "urdf-check_urdf":
        exe = shutil.which("check_urdf")
        assert exe, "check_urdf missing: apt-get install liburdfdom-tools (scripts/setup.sh)"
        r = subprocess.run([exe, str(path)], capture_output=True, text=True, timeout=60)
        assert r.returncode == 0, r.stdout + r.stderr
        for lk in model.links:
            assert lk.name in r.stdout
        return
    reader = {"mjcf-mujoco": read_mujoco, "urdf-mujoco": read_mujoco, "urdf-yourdfpy": read_yourdfpy,
              "urdf-pybullet": read_pybullet, "usd-usdcore": read_usd, "sdf-lxml": read_sdf}[parser]
    got = reader(path)
    if fmt == "sdf":  # helical = one native screw joint named after the revolute joint
        expected_names -= {"knob_slide"}
        assert got["knob_hinge"][3] == "screw"
        assert got["swivel_hinge"][3] == "revolute" and got["swivel_slide"][3] == "prismatic"
    assert set(got) == expected_names
    for name in expected_names:
        o, a = want[name]
        j = model.joint(name)
        go, ga, lim = got[name][:3]
        np.testing.assert_allclose(go, o, atol=1e-6, err_msg=f"{parser}: origin of {name}")
        np.testing.assert_allclose(ga, a, atol=1e-6, err_msg=f"{parser}: axis of {name}")
        np.testing.assert_allclose(lim, (j.lower, j.upper), atol=1e-6, err_msg=f"{parser}: limits of {name}")


def test_mimic_round_trip(asset):
    """The helical coupling survives in every format: URDF <mimic> (yourdfpy and MuJoCo's
    URDF import), MJCF equality polycoef, USD mimic attributes, SDF screw pitch."""
    import mujoco
    import yourdfpy
    from lxml import etree
    from pxr import Usd

    from exporters.usd import read_mimics

    model, out, paths = asset
    u = yourdfpy.URDF.load(str(paths["urdf"]), load_meshes=False, build_collision_scene_graph=False)
    mim = u.joint_map["knob_slide"].mimic
    assert mim.joint == "knob_hinge" and mim.multiplier == pytest.approx(PITCH, abs=1e-12)
    assert u.joint_map["swivel_slide"].mimic is None
    for fmt in ("mjcf", "urdf"):
        m = mujoco.MjModel.from_xml_path(str(paths[fmt]))
        assert m.neq == 1
        assert m.joint(int(m.eq_obj1id[0])).name == "knob_slide"
        assert m.joint(int(m.eq_obj2id[0])).name == "knob_hinge"
        np.testing.assert_allclose(m.eq_data[0][:5], [0, PITCH, 0, 0, 0], atol=1e-12)
    mims = read_mimics(Usd.Stage.Open(str(paths["usd"])))
    assert list(mims) == ["/cabinet/joints/knob_slide"]
    leader, c0, mult = mims["/cabinet/joints/knob_slide"]
    assert leader == "/cabinet/joints/knob_hinge" and c0 == 0 and mult == pytest.approx(PITCH, abs=1e-12)
    j = etree.parse(str(paths["sdf"])).getroot().find("model/joint[@name='knob_hinge']")
    assert float(j.findtext("screw_thread_pitch")) == pytest.approx(2 * np.pi * PITCH, abs=1e-12)


def test_usd_physics_parse_and_validate(asset):
    """UsdPhysics parses one articulation with all joints and bodies; the UsdPhysics
    validators report no error."""
    from pxr import Sdf, Usd, UsdPhysics, UsdValidation

    model, out, paths = asset
    stage = Usd.Stage.Open(str(paths["usd"]))
    ret = UsdPhysics.UsdPhysicsLoadStageFromPrimRange(stage, [Sdf.Path("/")])
    kinds = {k: len(v[0]) for k, v in ret.items()}
    bodies = kinds.get(UsdPhysics.ObjectType.RigidBody, 0)
    assert bodies == len(model.links)
    assert kinds.get(UsdPhysics.ObjectType.RevoluteJoint, 0) == sum(j.type == "revolute" for j in model.joints)
    assert kinds.get(UsdPhysics.ObjectType.PrismaticJoint, 0) == sum(j.type == "prismatic" for j in model.joints)
    assert kinds.get(UsdPhysics.ObjectType.Articulation, 0) == 1
    reg = UsdValidation.ValidationRegistry()
    names = [m.name for m in reg.GetAllValidatorMetadata() if m.name.startswith("usdPhysicsValidators:")]
    assert len(names) >= 4, names  # RigidBody, PhysicsJoint, Articulation, Collider checkers
    ctx = UsdValidation.ValidationContext(reg.GetOrLoadValidatorsByName(names))
    errors = [e for e in ctx.Validate(stage) if e.GetType() != UsdValidation.ValidationErrorType.None_]
    assert not errors, [e.GetMessage() for e in errors]


def test_mjcf_helical_coupling(asset):
    """Driving the helical hinge by theta moves the slide by pitch * theta (<= 1e-4)."""
    import mujoco

    model, out, paths = asset
    m = mujoco.MjModel.from_xml_path(str(paths["mjcf"]))
    d = mujoco.MjData(m)
    hinge, slide = m.joint("knob_hinge"), m.joint("knob_slide")
    act = m.actuator("knob_hinge_servo").id
    for theta in (0.5, 1.5, 2.8, 0.2):
        d.ctrl[act] = theta
        for _ in range(1500):
            mujoco.mj_step(m, d)
        th = d.qpos[m.jnt_qposadr[hinge.id]]
        sl = d.qpos[m.jnt_qposadr[slide.id]]
        assert abs(th - theta) < 0.05, (th, theta)
        assert abs(sl - PITCH * th) <= 1e-4, (sl, PITCH * th)
    assert "knob_slide_servo" not in [m.actuator(i).name for i in range(m.nu)]


def step_menagerie_style(xml_path, seconds=1.0, seed=0):
    """Step ``seconds`` under random actuator noise; fail on any MuJoCo warning or NaN
    and on any joint leaving its range (tolerance 1e-3 of the soft limit)."""
    import mujoco

    m = mujoco.MjModel.from_xml_path(str(xml_path))
    d = mujoco.MjData(m)
    rng = np.random.default_rng(seed)
    lo, hi = m.actuator_ctrlrange[:, 0], m.actuator_ctrlrange[:, 1]
    ctrl = 0.5 * (lo + hi)
    for _ in range(int(round(seconds / m.opt.timestep))):
        ctrl = np.clip(ctrl + rng.normal(0, 0.05, m.nu) * (hi - lo), lo, hi)
        d.ctrl[:] = ctrl
        mujoco.mj_step(m, d)
        assert np.all(np.isfinite(d.qpos)) and np.all(np.isfinite(d.qvel))
        for i in range(m.njnt):
            if m.jnt_limited[i]:
                q = d.qpos[m.jnt_qposadr[i]]
                span = m.jnt_range[i, 1] - m.jnt_range[i, 0]
                assert m.jnt_range[i, 0] - 1e-3 * span <= q <= m.jnt_range[i, 1] + 1e-3 * span, (m.joint(i).name, q)
    warn = {mujoco.mjtWarning(i).name: int(d.warning[i].number) for i in range(int(mujoco.mjtWarning.mjNWARNING))}
    assert not any(warn.values()), warn
    return m, d


def test_mjcf_steps_menagerie_style(asset):
    model, out, paths = asset
    m, _ = step_menagerie_style(paths["mjcf"])
    assert m.nu == len(model.actuated_joints)


def test_export_all_layout(asset):
    """The asset folder layout of DESIGN.md: the four model files at the top level,
    meshes/ per link, meshes/collision/ convex pieces per link."""
    model, out, paths = asset
    assert {p.name for p in paths.values()} == {f.filename for f in FORMATS.values()}
    for p in paths.values():
        assert p.parent == out and p.stat().st_size > 0
    for lk in model.links:
        if lk.visual is not None:
            back = trimesh.load(out / "meshes" / f"{lk.name}.obj", force="mesh", process=False)
            np.testing.assert_allclose(back.bounds, lk.visual.bounds, atol=1e-6)
        for i, piece in enumerate(lk.collision):
            back = trimesh.load(out / "meshes" / "collision" / f"{lk.name}_{i}.stl", force="mesh")
            assert back.is_convex
            assert back.volume == pytest.approx(piece.volume, rel=1e-5)


def two_drawer_model() -> ArticulatedModel:
    """Two drawers sliding along -y: the upper one's hull (a reconstruction error) reaches 1 cm
    down over the lower one's and starts 1 cm in front of it. In the video the upper one opens
    first and the lower one opens while it is out, so they never touch in the observed motion;
    the lower one opened alone runs into the closed upper one."""
    s = np.linspace(0, 1, N)
    parts = [PartMotion(1, "lower", "T", np.array([0, -1.0, 0]), None, np.zeros(N), 0.3 * np.clip(2 * s - 1, 0, 1)),
             PartMotion(2, "upper", "T", np.array([0, -1.0, 0]), None, np.zeros(N), 0.3 * np.clip(2 * s, 0, 1))]
    meshes = {0: _box([0.6, 0.6, 0.05], [0, 0, -0.03]),
              1: _box([0.4, 0.4, 0.14], [0, 0, 0.08]),  # y -0.2..0.2, z 0.01..0.15
              2: _box([0.4, 0.24, 0.16], [0, -0.33, 0.22])}  # y -0.45..-0.21, z 0.14..0.30
    return build_model("chest", parts, meshes, CollisionConfig(method="hull"))


def _excluded(xml_path) -> set:
    """The MJCF's <contact><exclude> body pairs, sorted names."""
    import mujoco

    m = mujoco.MjModel.from_xml_path(str(xml_path))
    return {tuple(sorted((m.body(int(sig) >> 16).name, m.body(int(sig) & 0xFFFF).name))) for sig in m.exclude_signature}


def _drive_alone(xml_path, joint: str, seconds: float = 2.0) -> float:
    """Joint ``joint`` driven by its servo to its upper limit, gravity off, the others
    commanded to rest -> the fraction of its range it falls short by."""
    import mujoco

    m = mujoco.MjModel.from_xml_path(str(xml_path))
    m.opt.gravity[:] = 0
    d = mujoco.MjData(m)
    j = m.joint(joint)
    hi = m.jnt_range[j.id, 1]
    d.ctrl[:] = 0.0
    d.ctrl[m.actuator(f"{joint}_servo").id] = hi
    for _ in range(int(round(seconds / m.opt.timestep))):
        mujoco.mj_step(m, d)
    return abs(hi - d.qpos[m.jnt_qposadr[j.id]]) / (m.jnt_range[j.id, 1] - m.jnt_range[j.id, 0])


def test_mjcf_excludes_contacts_of_each_joint_alone(tmp_path):
    """Links whose hulls touch while one joint alone moves over its range from rest are
    excluded from contact, not only those touching in the observed motion: the lower drawer,
    driven alone to its upper limit, gets there within 5 % of its range (without the
    single-joint sweep it runs into the closed upper drawer, > 20 % short), and links
    that never touch (base / upper drawer) stay in contact."""
    from exporters import mjcf

    model = two_drawer_model()
    path = mjcf.export(model, tmp_path / "with")
    pairs = _excluded(path)
    assert ("lower", "upper") in pairs
    assert ("base", "upper") not in pairs
    assert _drive_alone(path, "lower_slide") < 0.05
    old = mjcf.export(model, tmp_path / "without", cfg=mjcf.MjcfConfig(contact_sweep_joint_steps=0))
    assert ("lower", "upper") not in _excluded(old)
    assert _drive_alone(old, "lower_slide") > 0.2  # measured 0.33: it pushes the servo-held upper drawer
