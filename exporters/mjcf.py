"""MJCF exporter: ``model.xml`` for MuJoCo.

- One body per link, nested as the kinematic tree; body frame = link frame, so a joint
  sits at the body origin with its axis in body coordinates.
- ``hinge`` / ``slide`` joints with ``range`` = the model's limits (``limited`` by
  autolimits); helical parts (prismatic joint mimicking a revolute one) get
  ``<equality><joint joint1=slide joint2=hinge polycoef="0 pitch 0 0 0"/>`` (slide =
  pitch * hinge) with a stiff ``solref``: an equality is a soft constraint, so the
  integrator is ``implicitfast`` and the time constant two time steps.
- Geoms: the visual mesh (class ``visual``: group 2, no contact, ``inertia="shell"`` so
  open observed surfaces compile) and one convex collision geom per piece (class
  ``collision``, group 3). Body inertia is explicit (``<inertial fullinertia>``).
- A ``position`` actuator for every independent DOF (mimic joints are driven through
  their equality), ``ctrlrange`` = the joint range, gains from the DOF's effective
  inertia (natural frequency ``actuator_hz``, damping ratio ``damping_ratio``).
- Pairs of bodies whose collision geoms touch anywhere along the observed motion, or while
  one joint alone moves over its range from the rest pose, are excluded from contact (the
  observed object moved freely, so such contacts are reconstruction artefacts: a drawer
  inside its cabinet's hulls, neighbouring drawers whose hulls fused from monocular depth
  overlap), found by compiling the model once in MuJoCo. The single-joint sweeps are the
  motions a user (and the sim check) drives first, and a real object's parts each open from
  the closed state; the video may have shown a part moving only while others were open
  (drawer_mono_s1: the sixth drawer, driven alone, pushed two closed ones 37 % of their range).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
from lxml import etree

from exporters._common import MeshFiles, ensure_dir, f, link_rgba, quat_wxyz, vec, write_meshes
from video2sim.articulation import ArticulatedModel

FILENAME = "model.xml"


@dataclass
class MjcfConfig:
    timestep: float = 0.002
    actuator_hz: float = 4.0  # natural frequency of each position servo
    damping_ratio: float = 1.0
    equality_solref: tuple[float, float] = (0.004, 1.0)  # time constant >= 2 timesteps
    equality_solimp: tuple[float, float, float] = (0.99, 0.999, 0.001)
    armature: float = 1e-3
    gravcomp: bool = False  # compensate gravity on moving bodies
    exclude_observed_contacts: bool = True
    contact_sweep_frames: int = 24  # frames of the observed motion sampled for the exclusion
    contact_sweep_joint_steps: int = 12  # values of each joint alone (others at rest) sampled too; 0: off


def _build(model: ArticulatedModel, meshes: MeshFiles, cfg: MjcfConfig, excludes: list[tuple[str, str]]):
    root = etree.Element("mujoco", model=model.name)
    etree.SubElement(root, "compiler", angle="radian", autolimits="true", inertiafromgeom="false")
    etree.SubElement(root, "option", timestep=f(cfg.timestep), integrator="implicitfast", gravity="0 0 -9.81")
    vis = etree.SubElement(root, "visual")
    etree.SubElement(vis, "headlight", ambient="0.4 0.4 0.4", diffuse="0.6 0.6 0.6")
    default = etree.SubElement(root, "default")
    etree.SubElement(default, "joint", armature=f(cfg.armature))
    dv = etree.SubElement(default, "default", **{"class": "visual"})
    etree.SubElement(dv, "geom", type="mesh", contype="0", conaffinity="0", group="2", density="0")
    dc = etree.SubElement(default, "default", **{"class": "collision"})
    etree.SubElement(dc, "geom", type="mesh", group="3", condim="3", friction="0.8 0.02 0.001",
                     rgba="0.8 0.3 0.3 0.4", density="0")

    asset = etree.SubElement(root, "asset")
    for lk in model.links:
        if lk.name in meshes.visual:
            etree.SubElement(asset, "mesh", name=f"{lk.name}_visual", file=meshes.visual[lk.name], inertia="shell")
        for i, rel in enumerate(meshes.collision.get(lk.name, [])):
            etree.SubElement(asset, "mesh", name=f"{lk.name}_collision_{i}", file=rel)
    if meshes.environment:
        etree.SubElement(asset, "mesh", name="environment", file=meshes.environment, inertia="shell")

    world = etree.SubElement(root, "worldbody")
    etree.SubElement(world, "light", name="top", pos="0 0 4", dir="0 0 -1", directional="true")
    if meshes.environment:
        etree.SubElement(world, "geom", name="environment", mesh="environment", rgba="0.8 0.8 0.8 1",
                         **{"class": "visual"})

    def add_body(parent_el, link_name, T):
        lk = model.link(link_name)
        attrs = dict(name=lk.name, pos=vec(T[:3, 3]), quat=vec(quat_wxyz(T[:3, :3])))
        if cfg.gravcomp and lk.role != "base":
            attrs["gravcomp"] = "1"
        body = etree.SubElement(parent_el, "body", **attrs)
        if lk.inertial is not None and lk.role != "base":
            I = lk.inertial.inertia
            etree.SubElement(body, "inertial", pos=vec(lk.inertial.com), mass=f(lk.inertial.mass),
                             fullinertia=vec([I[0, 0], I[1, 1], I[2, 2], I[0, 1], I[0, 2], I[1, 2]]))
        pj = model.parent_joint(link_name)
        if pj is not None:
            etree.SubElement(body, "joint", name=pj.name, type="hinge" if pj.type == "revolute" else "slide",
                             pos="0 0 0", axis=vec(pj.axis), range=f"{f(pj.lower)} {f(pj.upper)}",
                             damping=f(pj.damping))
        if lk.name in meshes.visual:
            etree.SubElement(body, "geom", name=f"{lk.name}_visual", mesh=f"{lk.name}_visual",
                             rgba=vec(link_rgba(lk)), **{"class": "visual"})
        for i in range(len(meshes.collision.get(lk.name, []))):
            etree.SubElement(body, "geom", name=f"{lk.name}_collision_{i}", mesh=f"{lk.name}_collision_{i}",
                             **{"class": "collision"})
        for j in model.child_joints(link_name):
            add_body(body, j.child, j.origin)

    add_body(world, model.root.name, np.asarray(model.root.pose0, float))

    if excludes:
        contact = etree.SubElement(root, "contact")
        for a, b in excludes:
            etree.SubElement(contact, "exclude", body1=a, body2=b)
    mimics = [j for j in model.joints if j.mimic is not None]
    if mimics:
        eq = etree.SubElement(root, "equality")
        for j in mimics:
            etree.SubElement(eq, "joint", name=f"{j.name}_coupling", joint1=j.name, joint2=j.mimic.joint,
                             polycoef=vec([j.mimic.offset, j.mimic.multiplier, 0, 0, 0]),
                             solref=vec(cfg.equality_solref), solimp=vec(cfg.equality_solimp))
    act = etree.SubElement(root, "actuator")
    w = 2 * np.pi * cfg.actuator_hz
    for j in model.actuated_joints:
        inertia = model.effective_inertia(j.name) + cfg.armature
        kp = inertia * w * w
        kv = 2 * cfg.damping_ratio * np.sqrt(kp * inertia)
        etree.SubElement(act, "position", name=f"{j.name}_servo", joint=j.name, kp=f(kp), kv=f(kv),
                         ctrlrange=f"{f(j.lower)} {f(j.upper)}")
    return root


def _observed_contacts(path: Path, model: ArticulatedModel, cfg: MjcfConfig) -> list[tuple[str, str]]:
    """Body pairs in contact at any sampled configuration of the observed motion, or of each
    actuated joint alone over its range with the others at rest (the frame-0 values)."""
    import mujoco

    m = mujoco.MjModel.from_xml_path(str(path))
    d = mujoco.MjData(m)
    configs = [{}]
    n = max((len(j.values) for j in model.joints if j.values is not None), default=0)
    if n:
        configs += [model.frame_config(t) for t in np.unique(np.linspace(0, n - 1, cfg.contact_sweep_frames).astype(int))]
    else:
        configs += [{j.name: j.lower for j in model.actuated_joints}, {j.name: j.upper for j in model.actuated_joints}]
    rest = {j.name: float(j.values[0]) for j in model.actuated_joints if j.values is not None}  # mimics follow
    if cfg.contact_sweep_joint_steps:
        configs += [{**rest, j.name: float(v)} for j in model.actuated_joints
                    for v in np.linspace(j.lower, j.upper, cfg.contact_sweep_joint_steps)]
    pairs = set()
    for q in configs:
        qq = model.full_config(q)
        for jname, val in qq.items():
            d.qpos[m.jnt_qposadr[m.joint(jname).id]] = val
        mujoco.mj_kinematics(m, d)
        mujoco.mj_collision(m, d)
        for c in d.contact[: d.ncon]:
            b1, b2 = m.geom_bodyid[c.geom1], m.geom_bodyid[c.geom2]
            n1, n2 = m.body(b1).name, m.body(b2).name
            pairs.add(tuple(sorted((n1, n2))))
    return sorted(pairs)


def export(model: ArticulatedModel, out_dir: str | Path, meshes: MeshFiles | None = None,
           cfg: MjcfConfig | None = None) -> Path:
    """Write ``out_dir/model.xml`` (and the meshes unless ``meshes`` says where they are)."""
    model.validate()
    cfg = cfg or MjcfConfig()
    out = ensure_dir(out_dir)
    meshes = meshes or write_meshes(model, out)
    path = out / FILENAME

    def write(excl):
        root = _build(model, meshes, cfg, excl)
        path.write_bytes(etree.tostring(root, pretty_print=True, xml_declaration=True, encoding="utf-8"))

    write([])
    if cfg.exclude_observed_contacts and any(meshes.collision.values()):
        excl = _observed_contacts(path, model, cfg)
        if excl:
            write(excl)
    return path
