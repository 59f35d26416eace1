"""SDFormat exporter: ``model.sdf`` (SDF 1.10, Gazebo).

- Link poses are written relative to ``__model__`` (the frame-0 world pose); a joint's
  pose is the child link frame (the SDF default), its ``<axis><xyz>`` is in the joint
  frame (the SDF default since 1.7), which equals the model's child-frame axis.
- R -> ``revolute``, T -> ``prismatic``, cylindrical RT -> ``revolute`` + carrier link
  + ``prismatic``; **helical RT -> one native ``screw`` joint** from the parent to the
  part (the carrier link is dropped): ``<screw_thread_pitch>`` = 2*pi*pitch metres per
  revolution (SDF 1.10, positive = right-handed: positive rotation advances along +axis)
  and the deprecated ``<thread_pitch>`` = -1/pitch radians per metre (Gazebo-classic
  convention, positive = left-handed) for older readers. Its limits are the revolute's.
- The base link is welded to ``world`` by a fixed joint.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from lxml import etree

from exporters._common import MeshFiles, ensure_dir, f, link_rgba, rpy, vec, write_meshes
from video2sim.articulation import ArticulatedModel

FILENAME = "model.sdf"
SDF_VERSION = "1.10"


def _pose(parent, T, relative_to=None):
    el = etree.SubElement(parent, "pose", **({"relative_to": relative_to} if relative_to else {}))
    el.text = f"{vec(T[:3, 3])} {vec(rpy(T[:3, :3]))}"
    return el


def _text(parent, tag, value):
    el = etree.SubElement(parent, tag)
    el.text = value
    return el


def screw_joints(model: ArticulatedModel) -> dict[str, tuple[str, float]]:
    """Helical pairs: revolute joint name -> (prismatic follower name, pitch)."""
    out = {}
    for j in model.joints:
        if j.mimic is not None and j.type == "prismatic":
            lead = model.joint(j.mimic.joint)
            carrier = model.link(lead.child)
            coaxial = np.allclose(j.origin[:3, 3], 0, atol=1e-12) and np.allclose(
                j.origin[:3, :3] @ j.axis, lead.axis, atol=1e-12)
            if lead.type == "revolute" and j.parent == carrier.name and carrier.role == "carrier" \
                    and coaxial and j.mimic.offset == 0 and len(model.child_joints(carrier.name)) == 1:
                out[lead.name] = (j.name, j.mimic.multiplier)
    return out


def export(model: ArticulatedModel, out_dir: str | Path, meshes: MeshFiles | None = None) -> Path:
    """Write ``out_dir/model.sdf`` (and the meshes unless ``meshes`` says where they are)."""
    model.validate()
    out = ensure_dir(out_dir)
    meshes = meshes or write_meshes(model, out)
    screws = screw_joints(model)
    followers = {v[0] for v in screws.values()}
    dropped = {model.joint(k).child for k in screws}  # carrier links of screw joints
    poses = model.forward()

    sdf = etree.Element("sdf", version=SDF_VERSION)
    m = etree.SubElement(sdf, "model", name=model.name)
    _text(m, "static", "false")
    for lk in model.links:
        if lk.name in dropped:
            continue
        el = etree.SubElement(m, "link", name=lk.name)
        _pose(el, poses[lk.name], "__model__")
        if lk.inertial is not None:
            ine = etree.SubElement(el, "inertial")
            _pose(ine, np.block([[np.eye(3), lk.inertial.com[:, None]], [np.zeros((1, 3)), np.ones((1, 1))]]))
            _text(ine, "mass", f(lk.inertial.mass))
            I = lk.inertial.inertia
            it = etree.SubElement(ine, "inertia")
            for tag, val in (("ixx", I[0, 0]), ("ixy", I[0, 1]), ("ixz", I[0, 2]),
                             ("iyy", I[1, 1]), ("iyz", I[1, 2]), ("izz", I[2, 2])):
                _text(it, tag, f(val))
        if lk.name in meshes.visual:
            v = etree.SubElement(el, "visual", name="visual")
            _text(etree.SubElement(etree.SubElement(v, "geometry"), "mesh"), "uri", meshes.visual[lk.name])
            mat = etree.SubElement(v, "material")
            c = vec(link_rgba(lk))
            _text(mat, "ambient", c)
            _text(mat, "diffuse", c)
        for i, rel in enumerate(meshes.collision.get(lk.name, [])):
            c = etree.SubElement(el, "collision", name=f"collision_{i}")
            _text(etree.SubElement(etree.SubElement(c, "geometry"), "mesh"), "uri", rel)
    fx = etree.SubElement(m, "joint", name="root_fixed", type="fixed")
    _text(fx, "parent", "world")
    _text(fx, "child", model.root.name)
    for j in model.ordered_joints():
        if j.name in followers:
            continue
        if j.name in screws:
            follower, pitch = screws[j.name]
            child = model.joint(follower).child
            el = etree.SubElement(m, "joint", name=j.name, type="screw")
        else:
            child = j.child
            el = etree.SubElement(m, "joint", name=j.name, type=j.type)
        _text(el, "parent", j.parent)
        _text(el, "child", child)
        if j.name in screws:
            if pitch != 0:
                _text(el, "thread_pitch", f(-1.0 / pitch))
            _text(el, "screw_thread_pitch", f(2 * np.pi * pitch))
        ax = etree.SubElement(el, "axis")
        # the axis is in the joint frame = the child's frame (the follower's for screws)
        _text(ax, "xyz", vec(model.joint(screws[j.name][0]).axis if j.name in screws else j.axis))
        lim = etree.SubElement(ax, "limit")
        _text(lim, "lower", f(j.lower))
        _text(lim, "upper", f(j.upper))
        _text(lim, "effort", f(j.effort))
        _text(lim, "velocity", f(j.velocity))
        dyn = etree.SubElement(ax, "dynamics")
        _text(dyn, "damping", f(j.damping))
        _text(dyn, "friction", "0")
    path = out / FILENAME
    path.write_bytes(etree.tostring(sdf, pretty_print=True, xml_declaration=True, encoding="utf-8"))
    return path
