"""The intermediate articulation model that every exporter reads (and nothing else).

A model is a tree of rigid links joined by 1-DOF joints (revolute or prismatic), all
given at the configuration "joint zero = frame 0 of the capture":

- ``Link.pose0`` is the link frame's world pose at zero; meshes are in the link frame.
- ``Joint.origin`` is the child link frame in the parent link frame at zero (the URDF
  convention: the joint frame *is* the child frame) and ``Joint.axis`` a unit vector in
  that frame. The child's pose at joint value q is ``parent @ origin @ motion(axis, q)``.
- ``Joint.mimic`` couples a joint to another: ``q = multiplier * q_leader + offset``.

Part motions (DESIGN.md ``analysis.json`` / ``ground_truth.json``) map onto joints as:
R -> one revolute joint; T -> one prismatic joint; RT -> a revolute joint into an
intermediate massless "carrier" link, then a prismatic joint on the same axis into the
part; where the motion is helical (``pitch`` not null) the prismatic joint mimics the
revolute one with ``multiplier = pitch`` (translation = pitch * rotation), otherwise the
two are independent (cylindrical). Joint zero is the frame-0 pose, so the value of a
joint at frame t is ``rotation[t]`` (revolute) or ``translation[t]`` (prismatic), and the
joint limits are the observed range of those values widened by a margin.

Link frames of moving parts sit on the joint axis (at ``axis_point``), axes parallel to
the world's; the base link's frame is the world frame.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from video2sim.errors import UserError, read_json
from video2sim.geometry import rotation_about, screw_transform

if TYPE_CHECKING:  # imported lazily at run time (heavy)
    import trimesh

    from video2sim.collision import CollisionConfig
    from video2sim.meshing import MeshingConfig

JOINT_TYPES = ("revolute", "prismatic")
MOTION_TYPES = ("R", "T", "RT")


class ModelError(ValueError):
    """An articulation model that breaks an invariant (a bug upstream, not user input)."""


# --------------------------------------------------------------------------- model


@dataclass
class Inertial:
    mass: float  # kg
    com: np.ndarray  # [3] centre of mass in the link frame
    inertia: np.ndarray  # [3, 3] about the centre of mass, link-frame axes

    def validate(self, where: str) -> None:
        if not (np.isfinite(self.mass) and self.mass > 0):
            raise ModelError(f"{where}: mass {self.mass} is not positive")
        I = np.asarray(self.inertia, float)
        if I.shape != (3, 3) or not np.allclose(I, I.T, atol=1e-12) or not np.all(np.isfinite(I)):
            raise ModelError(f"{where}: inertia is not a finite symmetric 3x3 matrix")
        ev = np.linalg.eigvalsh(I)
        if ev.min() <= 0:
            raise ModelError(f"{where}: inertia is not positive definite (eigenvalues {ev})")
        # triangle inequality of principal moments (physically realisable)
        if ev[0] + ev[1] < ev[2] * (1 - 1e-6):
            raise ModelError(f"{where}: principal moments {ev} break the triangle inequality")

    @property
    def principal(self) -> tuple[np.ndarray, np.ndarray]:
        """(moments [3], rotation [3, 3] whose columns are the principal axes, det +1)."""
        ev, vec = np.linalg.eigh(np.asarray(self.inertia, float))
        if np.linalg.det(vec) < 0:
            vec[:, 0] = -vec[:, 0]
        return ev, vec


@dataclass
class Link:
    name: str
    pose0: np.ndarray  # [4, 4] world pose of the link frame at joint zero
    visual: "trimesh.Trimesh | None" = None  # link frame, vertex colours kept
    collision: list = field(default_factory=list)  # list[trimesh.Trimesh], convex, link frame
    inertial: Inertial | None = None
    part_id: int | None = None  # the capture's part id (None: base or carrier)
    role: str = "part"  # "base" | "part" | "carrier"


@dataclass
class Mimic:
    joint: str  # leader joint name
    multiplier: float
    offset: float = 0.0


@dataclass
class Joint:
    name: str
    type: str  # "revolute" | "prismatic"
    parent: str
    child: str
    origin: np.ndarray  # [4, 4] child frame in the parent frame at joint zero
    axis: np.ndarray  # [3] unit, in the child (joint) frame
    lower: float
    upper: float
    effort: float = 50.0  # N or N m
    velocity: float = 2.0  # m/s or rad/s
    damping: float = 1.0
    mimic: Mimic | None = None
    values: np.ndarray | None = None  # observed value per capture frame (replay)
    part_id: int | None = None


@dataclass
class ArticulatedModel:
    name: str
    links: list[Link]
    joints: list[Joint]
    environment: "trimesh.Trimesh | None" = None  # static scene (world frame), optional
    meta: dict = field(default_factory=dict)

    # ------------------------------------------------------------------ lookups
    @property
    def root(self) -> Link:
        children = {j.child for j in self.joints}
        roots = [lk for lk in self.links if lk.name not in children]
        if len(roots) != 1:
            raise ModelError(f"model {self.name!r} has {len(roots)} root links, expected 1")
        return roots[0]

    def link(self, name: str) -> Link:
        for lk in self.links:
            if lk.name == name:
                return lk
        raise KeyError(name)

    def joint(self, name: str) -> Joint:
        for j in self.joints:
            if j.name == name:
                return j
        raise KeyError(name)

    def parent_joint(self, link_name: str) -> Joint | None:
        for j in self.joints:
            if j.child == link_name:
                return j
        return None

    def child_joints(self, link_name: str) -> list[Joint]:
        return [j for j in self.joints if j.parent == link_name]

    def ordered_joints(self) -> list[Joint]:
        """Joints in parent-before-child order."""
        out, frontier = [], [self.root.name]
        while frontier:
            name = frontier.pop(0)
            for j in self.child_joints(name):
                out.append(j)
                frontier.append(j.child)
        return out

    @property
    def actuated_joints(self) -> list[Joint]:
        return [j for j in self.joints if j.mimic is None]

    # ------------------------------------------------------------------ kinematics
    def full_config(self, q: dict[str, float] | None = None) -> dict[str, float]:
        """Values of every joint: given ones, mimic joints from their leaders, else 0."""
        q = dict(q or {})
        out = {}
        for j in self.joints:
            if j.mimic is None:
                out[j.name] = float(q.get(j.name, 0.0))
        for j in self.joints:
            if j.mimic is not None:
                lead = out[j.mimic.joint]
                out[j.name] = float(q.get(j.name, j.mimic.multiplier * lead + j.mimic.offset))
        return out

    def frame_config(self, t: int) -> dict[str, float]:
        """The observed joint values at capture frame ``t``."""
        return {j.name: float(j.values[t]) for j in self.joints if j.values is not None}

    def forward(self, q: dict[str, float] | None = None) -> dict[str, np.ndarray]:
        """World pose [4, 4] of every link frame at configuration ``q``."""
        qq = self.full_config(q)
        poses = {self.root.name: np.asarray(self.root.pose0, float)}
        for j in self.ordered_joints():
            poses[j.child] = poses[j.parent] @ j.origin @ joint_motion(j.type, j.axis, qq[j.name])
        return poses

    def joint_frames_world(self, q: dict[str, float] | None = None) -> dict[str, tuple[np.ndarray, np.ndarray]]:
        """Per joint: (origin [3], unit axis [3]) in the world frame at configuration ``q``
        (the joint frame is the child frame before the joint's own motion)."""
        qq = self.full_config(q)
        poses = self.forward(qq)
        out = {}
        for j in self.joints:
            F = poses[j.parent] @ j.origin
            out[j.name] = (F[:3, 3].copy(), F[:3, :3] @ unit(j.axis))
        return out

    def subtree(self, link_name: str) -> list[str]:
        out = [link_name]
        for j in self.child_joints(link_name):
            out += self.subtree(j.child)
        return out

    def effective_inertia(self, joint_name: str) -> float:
        """Inertia (kg m^2, revolute) or mass (kg, prismatic) that a DOF drives at joint
        zero, mimic followers included (a follower of multiplier k adds k^2 times its load)."""
        poses = self.forward()
        frames = self.joint_frames_world()

        def moved(j: Joint) -> float:
            o, a = frames[j.name]
            total = 0.0
            for ln in self.subtree(j.child):
                lk = self.link(ln)
                if lk.inertial is None:
                    continue
                m = lk.inertial.mass
                if j.type == "prismatic":
                    total += m
                else:
                    R = poses[ln][:3, :3]
                    c = R @ lk.inertial.com + poses[ln][:3, 3]
                    Iw = R @ lk.inertial.inertia @ R.T
                    r = np.cross(c - o, a)
                    total += float(a @ Iw @ a) + m * float(r @ r)
            return total

        joint = self.joint(joint_name)
        val = moved(joint)
        for j in self.joints:
            if j.mimic is not None and j.mimic.joint == joint.name:
                val += j.mimic.multiplier**2 * moved(j)
        return max(val, 1e-9)

    # ------------------------------------------------------------------ checks
    def validate(self) -> None:
        """Raise :class:`ModelError` on any broken invariant."""
        names = [lk.name for lk in self.links]
        if len(set(names)) != len(names):
            raise ModelError(f"duplicate link names in {names}")
        jnames = [j.name for j in self.joints]
        if len(set(jnames)) != len(jnames) or set(jnames) & set(names):
            raise ModelError(f"joint names {jnames} are not unique (or clash with link names)")
        for n in names + jnames:
            if not re.fullmatch(r"[A-Za-z_][A-Za-z0-9_]*", n):
                raise ModelError(f"name {n!r} is not an identifier (needed by USD prim paths)")
        root = self.root
        if not np.allclose(np.asarray(root.pose0)[3], [0, 0, 0, 1]):
            raise ModelError("root pose is not a rigid transform")
        seen_child = set()
        for j in self.joints:
            if j.type not in JOINT_TYPES:
                raise ModelError(f"joint {j.name}: type {j.type!r} not in {JOINT_TYPES}")
            if j.parent not in names or j.child not in names:
                raise ModelError(f"joint {j.name} joins unknown links {j.parent!r} -> {j.child!r}")
            if j.child in seen_child:
                raise ModelError(f"link {j.child} has two parent joints")
            seen_child.add(j.child)
            if abs(np.linalg.norm(j.axis) - 1) > 1e-9:
                raise ModelError(f"joint {j.name}: axis {j.axis} is not a unit vector")
            R = np.asarray(j.origin)[:3, :3]
            if not np.allclose(R.T @ R, np.eye(3), atol=1e-9) or np.linalg.det(R) < 0:
                raise ModelError(f"joint {j.name}: origin rotation is not a rotation")
            if not (np.isfinite(j.lower) and np.isfinite(j.upper) and j.lower < j.upper):
                raise ModelError(f"joint {j.name}: limits [{j.lower}, {j.upper}] are empty or not finite")
            if j.mimic is not None:
                lead = [k for k in self.joints if k.name == j.mimic.joint]
                if not lead or lead[0].mimic is not None:
                    raise ModelError(f"joint {j.name} mimics {j.mimic.joint!r}, which is no actuated joint")
        if len(self.ordered_joints()) != len(self.joints):
            raise ModelError("joints do not form a tree rooted at the base link")
        for lk in self.links:
            if lk.role != "base":
                if lk.inertial is None:
                    raise ModelError(f"moving link {lk.name} has no inertial")
            if lk.inertial is not None:
                lk.inertial.validate(f"link {lk.name}")
        # forward kinematics at zero must reproduce the stored link poses
        poses = self.forward()
        for lk in self.links:
            if not np.allclose(poses[lk.name], lk.pose0, atol=1e-9):
                raise ModelError(f"link {lk.name}: pose0 disagrees with the joint origins")


def unit(v) -> np.ndarray:
    v = np.asarray(v, dtype=np.float64)
    n = np.linalg.norm(v)
    if not np.isfinite(n) or n < 1e-12:
        raise ModelError(f"vector {v} has no direction")
    return v / n


def joint_motion(jtype: str, axis, q: float) -> np.ndarray:
    """4x4 motion of a joint of ``jtype`` about/along unit ``axis`` by value ``q``."""
    T = np.eye(4)
    if jtype == "revolute":
        T[:3, :3] = rotation_about(unit(axis), q)
    elif jtype == "prismatic":
        T[:3, 3] = unit(axis) * q
    else:
        raise ModelError(f"unknown joint type {jtype!r}")
    return T


def translation(p) -> np.ndarray:
    T = np.eye(4)
    T[:3, 3] = p
    return T


# --------------------------------------------------------------------------- part motions


@dataclass
class PartMotion:
    """One moving part as analysis.json / ground_truth.json describe it (world frame)."""

    id: int
    name: str
    motion_type: str  # "R" | "T" | "RT"
    direction: np.ndarray  # [3] unit
    point: np.ndarray | None  # [3] on the axis (R, RT); may be None for T
    rotation: np.ndarray  # [N] rad, cumulative from frame 0 (zeros for T)
    translation: np.ndarray  # [N] m, cumulative from frame 0 (zeros for R)
    pitch: float | None = None  # RT helical: translation = pitch * rotation

    def transform(self, t: int) -> np.ndarray:
        """The part's 4x4 rigid motion from frame 0 to frame t (world frame)."""
        q = self.point if self.point is not None else np.zeros(3)
        return screw_transform(self.direction, q, float(self.rotation[t]), float(self.translation[t]))

    @property
    def num_frames(self) -> int:
        return len(self.rotation)


def _parse_part(p: dict, n_frames: int | None, src: str) -> PartMotion:
    where = f"{src}: part {p.get('id', '?')}"
    for key in ("id", "motion_type", "axis_direction"):
        if key not in p:
            raise UserError(f"{where} lacks {key!r}: regenerate {src} (DESIGN.md 'Analysis')")
    mt = p["motion_type"]
    if mt not in MOTION_TYPES:
        raise UserError(f"{where}: motion_type {mt!r} is not one of R, T, RT: fix {src}")
    d = np.asarray(p["axis_direction"], dtype=np.float64)
    if d.shape != (3,) or not np.all(np.isfinite(d)) or np.linalg.norm(d) < 1e-9:
        raise UserError(f"{where}: axis_direction {p['axis_direction']} is not a 3-vector: fix {src}")
    d = d / np.linalg.norm(d)
    point = p.get("axis_point")
    if point is not None:
        point = np.asarray(point, dtype=np.float64)
        if point.shape != (3,) or not np.all(np.isfinite(point)):
            raise UserError(f"{where}: axis_point {p['axis_point']} is not a 3-vector: fix {src}")
    elif mt in ("R", "RT"):
        raise UserError(f"{where}: a {mt} part needs axis_point: fix {src}")
    rot = p.get("rotation")
    tr = p.get("translation")
    if mt in ("R", "RT") and rot is None:
        raise UserError(f"{where}: a {mt} part needs per-frame 'rotation': fix {src}")
    if mt in ("T", "RT") and tr is None:
        raise UserError(f"{where}: a {mt} part needs per-frame 'translation': fix {src}")
    n = n_frames or len(rot if rot is not None else tr)
    rot = np.zeros(n) if rot is None or mt == "T" else np.asarray(rot, dtype=np.float64)
    tr = np.zeros(n) if tr is None or mt == "R" else np.asarray(tr, dtype=np.float64)
    for arr, key in ((rot, "rotation"), (tr, "translation")):
        if arr.shape != (n,) or not np.all(np.isfinite(arr)):
            raise UserError(f"{where}: {key} has shape {arr.shape}, expected ({n},) finite values: fix {src}")
    pitch = p.get("pitch")
    if pitch is not None:
        if mt != "RT":
            pitch = None  # a pitch is meaningless outside RT
        elif not np.isfinite(pitch):
            raise UserError(f"{where}: pitch {pitch} is not finite: fix {src}")
        else:
            pitch = float(pitch)
    name = str(p.get("name") or f"part{int(p['id'])}")
    return PartMotion(int(p["id"]), name, mt, d, point, rot, tr, pitch)


def load_ground_truth_parts(capture_dir: str | Path) -> tuple[list[PartMotion], dict]:
    """Parts of a synthetic capture's ``ground_truth.json`` (and the raw dict)."""
    p = Path(capture_dir) / "ground_truth.json"
    if not p.exists():
        raise UserError(f"{capture_dir} has no ground_truth.json: --from-ground-truth needs a `video2sim synth` capture")
    gt = read_json(p, "regenerate it with video2sim synth")
    n = gt.get("num_frames")
    parts = [_parse_part(q, n, str(p)) for q in gt.get("parts", [])]
    if not parts:
        raise UserError(f"{p} lists no parts: regenerate the capture with video2sim synth")
    return parts, gt


def load_analysis_parts(analysis_dir: str | Path) -> tuple[list[PartMotion], dict]:
    """Parts of an ``analysis.json`` (DESIGN.md) and the raw dict."""
    analysis_dir = Path(analysis_dir)
    p = analysis_dir / "analysis.json"
    if not p.exists():
        raise UserError(f"{analysis_dir} has no analysis.json: run `video2sim analyze CAPTURE --out {analysis_dir}` first")
    an = read_json(p, "rerun video2sim analyze")
    if an.get("version") != 1:
        raise UserError(f"{p} has version {an.get('version')!r}, expected 1: rerun video2sim analyze")
    parts = [_parse_part(q, None, str(p)) for q in an.get("parts", [])]
    if not parts:
        raise UserError(f"{p} lists no moving parts: nothing to articulate (rerun analyze, or export the scene as static)")
    lengths = {q.num_frames for q in parts}
    if len(lengths) != 1:
        raise UserError(f"{p}: parts have different frame counts {sorted(lengths)}: rerun video2sim analyze")
    return parts, an


# --------------------------------------------------------------------------- building


@dataclass
class LimitConfig:
    """Joint limits = observed range of joint values, widened by
    ``max(relative * range, absolute)`` on each side."""

    relative: float = 0.05
    absolute_rad: float = 0.02
    absolute_m: float = 0.005


@dataclass
class BuildConfig:
    density: float = 400.0  # kg/m^3 (wood-like furniture)
    limits: LimitConfig = field(default_factory=LimitConfig)
    effort: float = 50.0  # floor; raised to hold 3x the joint's gravity load
    velocity: float = 2.0
    damping_rate: float = 1.0  # passive damping = damping_rate [1/s] x effective inertia
    carrier_mass: float = 0.01  # kg, the RT intermediate link
    min_mass: float = 0.05  # kg, floor for thin or tiny observed links


def observed_limits(values: np.ndarray, kind: str, cfg: LimitConfig) -> tuple[float, float]:
    lo = min(float(np.min(values)), 0.0)
    hi = max(float(np.max(values)), 0.0)
    pad = max(cfg.relative * (hi - lo), cfg.absolute_rad if kind == "revolute" else cfg.absolute_m)
    return lo - pad, hi + pad


def _ident(s: str) -> str:
    s = re.sub(r"[^A-Za-z0-9_]", "_", s)
    return s if re.match(r"[A-Za-z_]", s) else f"_{s}"


def build_model(
    name: str,
    parts: list[PartMotion],
    link_meshes: dict,
    collision: "CollisionConfig | None" = None,
    build: BuildConfig | None = None,
    environment=None,
    meta: dict | None = None,
    progress: bool = False,
) -> ArticulatedModel:
    """Assemble a model from part motions and frame-0 world-frame meshes
    (``link_meshes[0]`` the base, ``link_meshes[k]`` part k; missing ones are allowed but a
    moving link then gets a small default box inertia). Collision pieces are decomposed
    with ``collision`` and inertia comes from them with ``build.density``."""
    from video2sim.collision import CollisionConfig, decompose, inertial_from_pieces

    from tqdm import tqdm

    collision = collision or CollisionConfig()
    build = build or BuildConfig()
    bar = tqdm(total=len(parts) + 1, desc=f"collision ({collision.method})", disable=not progress, leave=False)

    def make_link(lname, pose0, world_mesh, role, part_id):
        lk = Link(lname, pose0, role=role, part_id=part_id)
        if world_mesh is not None and len(world_mesh.faces):
            m = world_mesh.copy()
            m.apply_transform(np.linalg.inv(pose0))
            lk.visual = two_sided(m)
            lk.collision = decompose(m, collision)
            if role != "base" and lk.collision:
                lk.inertial = inertial_from_pieces(lk.collision, build.density, min_mass=build.min_mass)
        if role != "base" and lk.inertial is None:
            lk.inertial = box_inertial(build.min_mass, np.full(3, 0.05))
        bar.update()
        return lk

    base = make_link("base", np.eye(4), link_meshes.get(0), "base", None)
    links, joints = [base], []
    used = {"base"}
    for part in sorted(parts, key=lambda q: q.id):
        lname = _ident(part.name)
        while lname in used:
            lname = f"{lname}_{part.id}"
        used.add(lname)
        mesh = link_meshes.get(part.id)
        if part.point is not None:
            anchor = part.point
        elif mesh is not None and len(mesh.vertices):
            anchor = np.asarray(mesh.bounding_box.centroid, float)
        else:
            anchor = np.zeros(3)
        pose0 = translation(anchor)
        d = part.direction
        common = dict(effort=build.effort, velocity=build.velocity, damping=0.0, part_id=part.id)
        if part.motion_type == "R":
            lo, hi = observed_limits(part.rotation, "revolute", build.limits)
            joints.append(Joint(f"{lname}_hinge", "revolute", "base", lname, pose0.copy(), d.copy(), lo, hi,
                                values=part.rotation.copy(), **common))
        elif part.motion_type == "T":
            lo, hi = observed_limits(part.translation, "prismatic", build.limits)
            joints.append(Joint(f"{lname}_slide", "prismatic", "base", lname, pose0.copy(), d.copy(), lo, hi,
                                values=part.translation.copy(), **common))
        else:
            carrier = f"{lname}_carrier"
            used.add(carrier)
            c = Link(carrier, pose0.copy(), role="carrier", part_id=part.id,
                     inertial=box_inertial(build.carrier_mass, np.full(3, 0.02)))
            links.append(c)
            rlo, rhi = observed_limits(part.rotation, "revolute", build.limits)
            joints.append(Joint(f"{lname}_hinge", "revolute", "base", carrier, pose0.copy(), d.copy(), rlo, rhi,
                                values=part.rotation.copy(), **common))
            if part.pitch is not None:
                tvals = part.pitch * part.rotation
                plo, phi = sorted((part.pitch * rlo, part.pitch * rhi))
                olo, ohi = observed_limits(part.translation, "prismatic", build.limits)
                plo, phi = min(plo, olo), max(phi, ohi)
                if phi - plo < 1e-6:  # pitch ~ 0: keep a non-empty range
                    plo, phi = plo - 1e-3, phi + 1e-3
                mimic = Mimic(f"{lname}_hinge", part.pitch, 0.0)
            else:
                tvals = part.translation.copy()
                plo, phi = observed_limits(part.translation, "prismatic", build.limits)
                mimic = None
            joints.append(Joint(f"{lname}_slide", "prismatic", carrier, lname, np.eye(4), d.copy(), plo, phi,
                                mimic=mimic, values=tvals, **common))
        links.append(make_link(lname, pose0, mesh, "part", part.id))
    bar.close()
    model = ArticulatedModel(_ident(name), links, joints, environment=environment, meta=dict(meta or {}))
    for j in model.joints:  # damping and effort scaled to what each joint moves
        load = model.effective_inertia(j.name)
        j.damping = build.damping_rate * load
        mass = sum(model.link(n).inertial.mass for n in model.subtree(j.child))
        lever = 1.0
        if j.type == "revolute":
            o, a = model.joint_frames_world()[j.name]
            poses = model.forward()
            lever = max((np.linalg.norm(np.cross(poses[n][:3, :3] @ model.link(n).inertial.com + poses[n][:3, 3] - o, a))
                         for n in model.subtree(j.child)), default=0.0)
        j.effort = max(build.effort, 3.0 * 9.81 * mass * lever)
    model.validate()
    return model


def two_sided(mesh):
    """The visual mesh of a link fused from one side (a door seen only from the front) is an
    open sheet; simulators' renderers cull back faces (MuJoCo does), so the part would vanish
    when seen from behind. Open meshes get every face a second time with the opposite
    winding, on vertices of their own (so each side keeps its outward normal and colour);
    watertight meshes are returned as they are."""
    import trimesh

    if len(mesh.faces) == 0 or mesh.is_watertight:
        return mesh
    n = len(mesh.vertices)
    out = trimesh.Trimesh(np.vstack([mesh.vertices, mesh.vertices]),
                          np.vstack([mesh.faces, mesh.faces[:, ::-1] + n]), process=False)
    vc = getattr(mesh.visual, "vertex_colors", None)
    if mesh.visual.kind == "vertex" and vc is not None and len(vc) == n:
        out.visual.vertex_colors = np.vstack([vc, vc])
    return out


def box_inertial(mass: float, size) -> Inertial:
    x, y, z = np.asarray(size, float)
    I = mass / 12.0 * np.diag([y * y + z * z, x * x + z * z, x * x + y * y])
    return Inertial(float(mass), np.zeros(3), I)


# --------------------------------------------------------------------------- constructors


def from_ground_truth(
    capture_dir: str | Path,
    meshing: "MeshingConfig | None" = None,
    collision: "CollisionConfig | None" = None,
    build: BuildConfig | None = None,
    with_scene: bool = False,
    progress: bool = False,
    true_meshes: bool = False,
) -> ArticulatedModel:
    """Model of a synthetic capture from its ground-truth motions. The meshes are fused
    from the capture's depth and ground-truth masks (the real meshing path), or, with
    ``true_meshes``, the scene's own geometry (``gt_meshes/``): the asset the check must
    pass, free of meshing error."""
    from video2sim.capture import load_transforms

    capture = load_transforms(capture_dir)
    parts, gt = load_ground_truth_parts(capture_dir)
    if gt.get("num_frames") not in (None, capture.num_frames):
        raise UserError(f"{capture_dir}: ground_truth.json has {gt.get('num_frames')} frames, "
                        f"transforms.json {capture.num_frames}: regenerate the capture")
    if true_meshes:
        meshes, env = _true_meshes(Path(capture_dir), gt, with_scene)
    else:
        from video2sim.meshing import mesh_links

        if progress:
            print(f"meshing {len(parts) + 1} links (TSDF fusion of {capture.num_frames} frames)")
        meshes = mesh_links(capture, parts, capture.gt_mask, meshing, with_scene=with_scene)
        env = meshes.pop("scene", None)
    name = str(gt.get("category") or Path(capture_dir).name)
    return build_model(name, parts, meshes, collision, build, environment=env,
                       meta={"source": "ground_truth", "capture": str(capture_dir),
                             "meshes": "true" if true_meshes else "fused"}, progress=progress)


def _true_meshes(capture_dir: Path, gt: dict, with_scene: bool) -> tuple[dict, "trimesh.Trimesh | None"]:
    """``{0: static object, k: part k}`` world-frame frame-0 meshes a synthetic capture
    ships (and its room, ``with_scene``)."""
    import trimesh

    def load(rel: str | None, what: str) -> trimesh.Trimesh:
        path = capture_dir / rel if rel else None
        if path is None or not path.exists():
            raise UserError(f"{capture_dir}: the {what} mesh {rel!r} named in ground_truth.json is missing: "
                            "regenerate the capture with video2sim synth, or drop --true-meshes")
        return trimesh.load(path, force="mesh")

    meshes = {0: load(gt.get("static_mesh"), "static")}
    for q in gt["parts"]:
        meshes[int(q["id"])] = load(q.get("mesh"), f"part {q.get('id')}")
    return meshes, load(gt.get("scene_mesh"), "scene") if with_scene else None


def from_analysis(
    analysis_dir: str | Path,
    capture_dir: str | Path,
    meshing: "MeshingConfig | None" = None,
    collision: "CollisionConfig | None" = None,
    build: BuildConfig | None = None,
    with_scene: bool = False,
    progress: bool = False,
) -> ArticulatedModel:
    """Model from ``analysis.json`` (motions) and its ``segmentation/`` label maps, meshed
    from the capture's depth."""
    from video2sim.capture import load_transforms, read_label_map
    from video2sim.meshing import mesh_links

    from video2sim.poses import analysed_capture

    analysis_dir = Path(analysis_dir)
    capture = analysed_capture(load_transforms(capture_dir), analysis_dir)  # its estimated poses and re-aligned depth
    parts, an = load_analysis_parts(analysis_dir)
    if parts[0].num_frames != capture.num_frames:
        raise UserError(f"{analysis_dir}/analysis.json has {parts[0].num_frames} frames but the capture "
                        f"{capture_dir} has {capture.num_frames}: pass the capture that was analysed")
    seg = analysis_dir / "segmentation"
    missing = [i for i in range(capture.num_frames) if not (seg / f"{i:05d}.png").exists()]
    if missing:
        raise UserError(f"{seg} lacks label maps for frames {missing[:5]}...: rerun video2sim analyze")

    def labels(i: int) -> np.ndarray:
        return read_label_map(seg / f"{i:05d}.png")

    if progress:
        print(f"meshing {len(parts) + 1} links (TSDF fusion of {capture.num_frames} frames)")
    meshes = mesh_links(capture, parts, labels, meshing, with_scene=with_scene)
    env = meshes.pop("scene", None)
    return build_model(Path(capture_dir).name or "model", parts, meshes, collision, build, environment=env,
                       meta={"source": "analysis", "analysis": str(analysis_dir), "capture": str(capture_dir)},
                       progress=progress)
