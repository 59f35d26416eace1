"""USD exporter (usd-core, UsdPhysics): ``model.usda``, self-contained (meshes inline).

Layout::

    /<model>                     Xform, defaultPrim, PhysicsArticulationRootAPI
      /<model>/<link>            Xform at the link's frame-0 world pose (translate + orient),
                                 PhysicsRigidBodyAPI, PhysicsMassAPI (mass, centerOfMass,
                                 diagonalInertia, principalAxes)
        .../visual               Mesh, vertex ``primvars:displayColor``
        .../collision_<i>        Mesh (purpose guide), PhysicsCollisionAPI,
                                 PhysicsMeshCollisionAPI approximation = convexHull
      /<model>/joints/<joint>    PhysicsRevoluteJoint / PhysicsPrismaticJoint
      /<model>/joints/root_fixed PhysicsFixedJoint world -> base (fixed-base articulation)
      /<model>/environment       Mesh of the static scene (``--with-scene``), no physics

Joints: UsdPhysics joints only take an ``axis`` token X, Y or Z, so every joint uses
``axis = "X"`` and aligns its joint frame with ``localPos0/localRot0`` (in body0 =
parent frame) and ``localPos1/localRot1`` (in body1 = child frame): the joint frame's
+X is the model's joint axis. Revolute limits are in **degrees**, prismatic in metres.
Each independent joint has a ``PhysicsDriveAPI`` (angular / linear) with target 0; note
that angular drive stiffness and damping are per degree.

Helical coupling (mimic-style, documented here because UsdPhysics has no joint
coupling and the registered NewtonMimicAPI only couples joints of the same type):
the follower prismatic joint carries the applied API schema name
``Video2simMimicAPI`` and these custom attributes::

    rel    video2sim:mimic:joint       = </<model>/joints/<leader revolute joint>>
    bool   video2sim:mimic:enabled     = true
    double video2sim:mimic:coef0       = offset   (metres)
    double video2sim:mimic:coef1       = pitch * pi / 180   (metres per degree)
    double video2sim:mimic:multiplier  = pitch    (metres per radian, as URDF <mimic>)

meaning ``follower_position [m] = coef0 + coef1 * leader_angle [deg]``, i.e. the
helical law translation = pitch * rotation. Importers that do not know the schema see
two independent joints (the cylindrical case), which is the safe degradation.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from exporters._common import MeshFiles, ensure_dir, quat_wxyz, rotation_x_to
from video2sim.articulation import ArticulatedModel

FILENAME = "model.usda"
MIMIC_API = "Video2simMimicAPI"


def _quatf(R):
    from pxr import Gf

    w, x, y, z = quat_wxyz(R)
    return Gf.Quatf(float(w), Gf.Vec3f(float(x), float(y), float(z)))


def _mesh_prim(stage, path, mesh, color=None):
    from pxr import Gf, UsdGeom, Vt

    prim = UsdGeom.Mesh.Define(stage, path)
    prim.CreatePointsAttr(Vt.Vec3fArray.FromNumpy(np.asarray(mesh.vertices, np.float32)))
    prim.CreateFaceVertexCountsAttr(Vt.IntArray.FromNumpy(np.full(len(mesh.faces), 3, np.int32)))
    prim.CreateFaceVertexIndicesAttr(Vt.IntArray.FromNumpy(np.asarray(mesh.faces, np.int32).ravel()))
    prim.CreateSubdivisionSchemeAttr(UsdGeom.Tokens.none)
    lo, hi = mesh.bounds
    prim.CreateExtentAttr([Gf.Vec3f(*map(float, lo)), Gf.Vec3f(*map(float, hi))])
    vc = None
    if getattr(mesh.visual, "kind", None) == "vertex":
        vc = np.asarray(mesh.visual.vertex_colors, np.float32)[:, :3] / 255.0
    if vc is not None and len(vc) == len(mesh.vertices):
        pv = UsdGeom.PrimvarsAPI(prim).CreatePrimvar("displayColor", _sdf().ValueTypeNames.Color3fArray,
                                                      UsdGeom.Tokens.vertex)
        pv.Set(Vt.Vec3fArray.FromNumpy(vc))
    elif color is not None:
        prim.CreateDisplayColorAttr([Gf.Vec3f(*map(float, color[:3]))])
    return prim


def _sdf():
    from pxr import Sdf

    return Sdf


def export(model: ArticulatedModel, out_dir: str | Path, meshes: MeshFiles | None = None) -> Path:
    """Write ``out_dir/model.usda``. ``meshes`` is accepted for a uniform signature; the
    USD layer embeds its meshes and does not reference the files."""
    from pxr import Gf, Sdf, Usd, UsdGeom, UsdPhysics

    from exporters._common import link_rgba

    model.validate()
    out = ensure_dir(out_dir)
    path = out / FILENAME
    stage = Usd.Stage.CreateInMemory()
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.z)
    UsdGeom.SetStageMetersPerUnit(stage, 1.0)
    UsdPhysics.SetStageKilogramsPerUnit(stage, 1.0)
    root_path = Sdf.Path(f"/{model.name}")
    root = UsdGeom.Xform.Define(stage, root_path)
    stage.SetDefaultPrim(root.GetPrim())
    UsdPhysics.ArticulationRootAPI.Apply(root.GetPrim())
    scene = UsdPhysics.Scene.Define(stage, "/physicsScene")
    scene.CreateGravityDirectionAttr(Gf.Vec3f(0, 0, -1))
    scene.CreateGravityMagnitudeAttr(9.81)

    poses = model.forward()
    for lk in model.links:
        lp = root_path.AppendChild(lk.name)
        x = UsdGeom.Xform.Define(stage, lp)
        T = poses[lk.name]
        x.AddTranslateOp(UsdGeom.XformOp.PrecisionDouble).Set(Gf.Vec3d(*map(float, T[:3, 3])))
        w, qx, qy, qz = quat_wxyz(T[:3, :3])
        x.AddOrientOp(UsdGeom.XformOp.PrecisionDouble).Set(Gf.Quatd(float(w), Gf.Vec3d(float(qx), float(qy), float(qz))))
        prim = x.GetPrim()
        UsdPhysics.RigidBodyAPI.Apply(prim)
        if lk.inertial is not None:
            mass = UsdPhysics.MassAPI.Apply(prim)
            mass.CreateMassAttr(float(lk.inertial.mass))
            mass.CreateCenterOfMassAttr(Gf.Vec3f(*map(float, lk.inertial.com)))
            ev, axes = lk.inertial.principal
            mass.CreateDiagonalInertiaAttr(Gf.Vec3f(*map(float, ev)))
            mass.CreatePrincipalAxesAttr(_quatf(axes))
        if lk.visual is not None and len(lk.visual.faces):
            _mesh_prim(stage, lp.AppendChild("visual"), lk.visual, link_rgba(lk))
        for i, piece in enumerate(lk.collision):
            cm = _mesh_prim(stage, lp.AppendChild(f"collision_{i}"), piece)
            cm.CreatePurposeAttr(UsdGeom.Tokens.guide)
            UsdPhysics.CollisionAPI.Apply(cm.GetPrim())
            UsdPhysics.MeshCollisionAPI.Apply(cm.GetPrim()).CreateApproximationAttr(UsdPhysics.Tokens.convexHull)

    jroot = root_path.AppendChild("joints")
    UsdGeom.Scope.Define(stage, jroot)
    fixed = UsdPhysics.FixedJoint.Define(stage, jroot.AppendChild("root_fixed"))
    fixed.CreateBody1Rel().SetTargets([root_path.AppendChild(model.root.name)])
    T0 = poses[model.root.name]
    fixed.CreateLocalPos0Attr(Gf.Vec3f(*map(float, T0[:3, 3])))
    fixed.CreateLocalRot0Attr(_quatf(T0[:3, :3]))
    fixed.CreateLocalPos1Attr(Gf.Vec3f(0, 0, 0))
    fixed.CreateLocalRot1Attr(Gf.Quatf(1, 0, 0, 0))

    jpaths = {j.name: jroot.AppendChild(j.name) for j in model.joints}
    for j in model.ordered_joints():
        if j.type == "revolute":
            uj = UsdPhysics.RevoluteJoint.Define(stage, jpaths[j.name])
            lo, hi = np.degrees([j.lower, j.upper])
        else:
            uj = UsdPhysics.PrismaticJoint.Define(stage, jpaths[j.name])
            lo, hi = j.lower, j.upper
        uj.CreateAxisAttr(UsdPhysics.Tokens.x)
        uj.CreateLowerLimitAttr(float(lo))
        uj.CreateUpperLimitAttr(float(hi))
        uj.CreateBody0Rel().SetTargets([root_path.AppendChild(j.parent)])
        uj.CreateBody1Rel().SetTargets([root_path.AppendChild(j.child)])
        Rx = rotation_x_to(j.axis)
        J0 = j.origin.copy()
        J0[:3, :3] = j.origin[:3, :3] @ Rx  # joint frame in the parent frame, +X = axis
        uj.CreateLocalPos0Attr(Gf.Vec3f(*map(float, J0[:3, 3])))
        uj.CreateLocalRot0Attr(_quatf(J0[:3, :3]))
        uj.CreateLocalPos1Attr(Gf.Vec3f(0, 0, 0))  # the child frame is the joint frame at zero
        uj.CreateLocalRot1Attr(_quatf(Rx))
        prim = uj.GetPrim()
        if j.mimic is None:
            kind = "angular" if j.type == "revolute" else "linear"
            drive = UsdPhysics.DriveAPI.Apply(prim, kind)
            inertia = model.effective_inertia(j.name)
            w = 2 * np.pi * 4.0
            kp, kd = inertia * w * w, 2 * np.sqrt(inertia * w * w * inertia)
            if kind == "angular":  # USD angular drive gains are per degree
                kp, kd = kp * np.pi / 180, kd * np.pi / 180
            drive.CreateTypeAttr("force")
            drive.CreateTargetPositionAttr(0.0)
            drive.CreateStiffnessAttr(float(kp))
            drive.CreateDampingAttr(float(kd))
            drive.CreateMaxForceAttr(float(j.effort))
        else:
            prim.AddAppliedSchema(MIMIC_API)
            prim.CreateRelationship("video2sim:mimic:joint", custom=True).SetTargets([jpaths[j.mimic.joint]])
            prim.CreateAttribute("video2sim:mimic:enabled", Sdf.ValueTypeNames.Bool, custom=True).Set(True)
            prim.CreateAttribute("video2sim:mimic:coef0", Sdf.ValueTypeNames.Double, custom=True).Set(
                float(j.mimic.offset))
            leader = model.joint(j.mimic.joint)
            per_unit = np.pi / 180 if leader.type == "revolute" else 1.0
            prim.CreateAttribute("video2sim:mimic:coef1", Sdf.ValueTypeNames.Double, custom=True).Set(
                float(j.mimic.multiplier * per_unit))
            prim.CreateAttribute("video2sim:mimic:multiplier", Sdf.ValueTypeNames.Double, custom=True).Set(
                float(j.mimic.multiplier))
    if model.environment is not None and len(model.environment.faces):
        _mesh_prim(stage, root_path.AppendChild("environment"), model.environment, np.array([0.8, 0.8, 0.8]))
    stage.GetRootLayer().Export(str(path))
    return path


def read_mimics(stage) -> dict[str, tuple[str, float, float]]:
    """Follower joint path -> (leader joint path, coef0 [m], multiplier [m/rad]) of the
    couplings written by :func:`export` (for checkers and importers)."""
    out = {}
    for prim in stage.Traverse():
        if MIMIC_API in prim.GetAppliedSchemas() or prim.HasAttribute("video2sim:mimic:multiplier"):
            targets = prim.GetRelationship("video2sim:mimic:joint").GetTargets()
            out[str(prim.GetPath())] = (str(targets[0]), float(prim.GetAttribute("video2sim:mimic:coef0").Get()),
                                        float(prim.GetAttribute("video2sim:mimic:multiplier").Get()))
    return out
