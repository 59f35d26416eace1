"""URDF exporter: ``model.urdf``.

- revolute / prismatic joints with ``<limit>`` from the observed range (+ margin) and
  effort/velocity defaults; helical parts as a revolute joint, an intermediate carrier
  link and a prismatic joint carrying ``<mimic joint=hinge multiplier=pitch>``;
  cylindrical parts as the same two joints without the mimic.
- visual: ``meshes/<link>.obj``; collision: one ``<collision>`` per convex piece.
- inertial: the full tensor about the centre of mass (link-frame axes).
- a ``<mujoco><compiler discardvisual="false" fusestatic="false" strippath="false"/>``
  block so that MuJoCo's own URDF import keeps visuals, keeps the base link and resolves
  the relative mesh paths. Other parsers ignore unknown top-level elements.

Note: yourdfpy drops ``<mimic>`` when *it* writes URDF, so this module writes the XML
itself; PyBullet ignores mimic (couple with a JOINT_GEAR constraint, see sim_checks).
"""

from __future__ import annotations

from pathlib import Path

from lxml import etree

from exporters._common import MeshFiles, ensure_dir, f, link_rgba, rpy, vec, write_meshes
from video2sim.articulation import ArticulatedModel

FILENAME = "model.urdf"


def _origin(parent, T) -> None:
    etree.SubElement(parent, "origin", xyz=vec(T[:3, 3]), rpy=vec(rpy(T[:3, :3])))


def export(model: ArticulatedModel, out_dir: str | Path, meshes: MeshFiles | None = None) -> Path:
    """Write ``out_dir/model.urdf`` (and the meshes unless ``meshes`` says where they are)."""
    model.validate()
    out = ensure_dir(out_dir)
    meshes = meshes or write_meshes(model, out)
    robot = etree.Element("robot", name=model.name)
    mj = etree.SubElement(robot, "mujoco")
    etree.SubElement(mj, "compiler", discardvisual="false", fusestatic="false", strippath="false",
                     balanceinertia="false")
    for lk in model.links:
        rgba = link_rgba(lk)
        etree.SubElement(etree.SubElement(robot, "material", name=f"{lk.name}_material"), "color", rgba=vec(rgba))
    for lk in model.links:
        el = etree.SubElement(robot, "link", name=lk.name)
        if lk.inertial is not None:
            ine = etree.SubElement(el, "inertial")
            etree.SubElement(ine, "origin", xyz=vec(lk.inertial.com), rpy="0 0 0")
            etree.SubElement(ine, "mass", value=f(lk.inertial.mass))
            I = lk.inertial.inertia
            etree.SubElement(ine, "inertia", ixx=f(I[0, 0]), ixy=f(I[0, 1]), ixz=f(I[0, 2]),
                             iyy=f(I[1, 1]), iyz=f(I[1, 2]), izz=f(I[2, 2]))
        if lk.name in meshes.visual:
            vis = etree.SubElement(el, "visual", name=f"{lk.name}_visual")
            etree.SubElement(vis, "origin", xyz="0 0 0", rpy="0 0 0")
            etree.SubElement(etree.SubElement(vis, "geometry"), "mesh", filename=meshes.visual[lk.name])
            etree.SubElement(vis, "material", name=f"{lk.name}_material")
        for i, rel in enumerate(meshes.collision.get(lk.name, [])):
            col = etree.SubElement(el, "collision", name=f"{lk.name}_collision_{i}")
            etree.SubElement(col, "origin", xyz="0 0 0", rpy="0 0 0")
            etree.SubElement(etree.SubElement(col, "geometry"), "mesh", filename=rel)
    for j in model.ordered_joints():
        el = etree.SubElement(robot, "joint", name=j.name, type=j.type)
        etree.SubElement(el, "parent", link=j.parent)
        etree.SubElement(el, "child", link=j.child)
        _origin(el, j.origin)
        etree.SubElement(el, "axis", xyz=vec(j.axis))
        etree.SubElement(el, "limit", lower=f(j.lower), upper=f(j.upper), effort=f(j.effort), velocity=f(j.velocity))
        etree.SubElement(el, "dynamics", damping=f(j.damping), friction="0")
        if j.mimic is not None:
            etree.SubElement(el, "mimic", joint=j.mimic.joint, multiplier=f(j.mimic.multiplier),
                             offset=f(j.mimic.offset))
    path = out / FILENAME
    path.write_bytes(etree.tostring(robot, pretty_print=True, xml_declaration=True, encoding="utf-8"))
    return path
