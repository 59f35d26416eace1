"""A tiny scene description (bodies, box/cylinder geoms, joints, materials) that is
turned into MJCF for MuJoCo, plus the room and static furniture every scene stands in."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from video2sim.synth.textures import make_texture, png_bytes


@dataclass
class Geom:
    type: str  # "box" (size = half extents) | "cylinder" (size = radius, half height)
    size: tuple
    pos: tuple = (0.0, 0.0, 0.0)
    material: str = ""
    euler: tuple | None = None  # degrees, MuJoCo's default xyz intrinsic


@dataclass
class Joint:
    name: str
    type: str  # "hinge" | "slide"
    axis: tuple  # in the body frame
    pos: tuple = (0.0, 0.0, 0.0)


@dataclass
class Body:
    name: str
    pos: tuple = (0.0, 0.0, 0.0)
    euler: tuple | None = None
    geoms: list[Geom] = field(default_factory=list)
    joints: list[Joint] = field(default_factory=list)
    children: list["Body"] = field(default_factory=list)

    def box(self, size, pos=(0, 0, 0), material="", euler=None) -> "Body":
        self.geoms.append(Geom("box", tuple(size), tuple(pos), material, euler))
        return self

    def cyl(self, radius, half_h, pos=(0, 0, 0), material="", euler=None) -> "Body":
        self.geoms.append(Geom("cylinder", (radius, half_h), tuple(pos), material, euler))
        return self


def _f(v) -> str:
    return " ".join(f"{float(x):.6g}" for x in v)


class Materials:
    """Named materials with procedural textures; ``assets`` feeds MjModel.from_xml_string."""

    def __init__(self, rng: np.random.Generator):
        self.rng = rng
        self.assets: dict[str, bytes] = {}
        self.xml: list[str] = []
        self.tile: dict[str, float] = {}  # textured material -> texture tile size, metres
        self._meshes = 0

    def add(self, name: str, kind: str | None, colour, tile_m: float = 0.5, specular: float = 0.05) -> str:
        """``kind=None`` gives a flat, untextured (low-texture) material."""
        colour = tuple(float(c) for c in colour)
        if kind is None:
            self.xml.append(
                f'<material name="{name}" rgba="{_f(colour)} 1" specular="{specular}" shininess="0.2"/>'
            )
            return name
        fname = f"tex_{name}.png"
        self.assets[fname] = png_bytes(make_texture(kind, self.rng, colour))
        self.xml.append(f'<texture name="{name}" type="2d" file="{fname}"/>')
        self.xml.append(
            f'<material name="{name}" texture="{name}" texrepeat="1 1" texuniform="false" '
            f'specular="{specular}" shininess="0.2"/>'
        )
        self.tile[name] = tile_m
        return name

    def textured_box(self, half: tuple, material: str) -> str:
        """A box mesh with texture coordinates in metres / tile size on every face, so the
        texture has the same density on every surface (MuJoCo's own box mapping stretches
        2D textures per face). Returns the mesh asset name."""
        hx, hy, hz = half
        tile = self.tile[material]
        off = self.rng.uniform(0, 1, 2)
        verts, uvs, faces = [], [], []
        # (normal axis, sign, in-plane axes a, b) with a x b = sign * normal -> outward winding
        for n_ax, sgn, a, b in ((0, 1, 1, 2), (0, -1, 2, 1), (1, 1, 2, 0), (1, -1, 0, 2), (2, 1, 0, 1), (2, -1, 1, 0)):
            base = len(verts)
            for ca, cb in ((-1, -1), (1, -1), (1, 1), (-1, 1)):
                v = [0.0, 0.0, 0.0]
                v[n_ax] = sgn * half[n_ax]
                v[a] = ca * half[a]
                v[b] = cb * half[b]
                verts.append(v)
                uvs.append((v[a] / tile + off[0], v[b] / tile + off[1]))
            faces += [(base, base + 1, base + 2), (base, base + 2, base + 3)]
        name = f"box{self._meshes}"
        self._meshes += 1
        self.xml.append(
            f'<mesh name="{name}" vertex="{_f(np.ravel(verts))}" texcoord="{_f(np.ravel(uvs))}" '
            f'face="{" ".join(str(i) for i in np.ravel(faces))}"/>'
        )
        return name


def body_xml(b: Body, mats: Materials, indent: int = 2) -> str:
    pad = " " * indent
    attrs = f'name="{b.name}" pos="{_f(b.pos)}"' + (f' euler="{_f(b.euler)}"' if b.euler else "")
    lines = [f"{pad}<body {attrs}>"]
    for j in b.joints:
        lines.append(
            f'{pad}  <joint name="{j.name}" type="{j.type}" axis="{_f(j.axis)}" pos="{_f(j.pos)}" '
            f'range="-10 10" limited="false" damping="1"/>'
        )
    for k, g in enumerate(b.geoms):
        e = f' euler="{_f(g.euler)}"' if g.euler else ""
        m = f' material="{g.material}"' if g.material else ""
        if g.type == "box" and g.material in mats.tile:
            shape = f'type="mesh" mesh="{mats.textured_box(g.size, g.material)}"'
        else:
            shape = f'type="{g.type}" size="{_f(g.size)}"'
        lines.append(f'{pad}  <geom name="{b.name}_g{k}" {shape} pos="{_f(g.pos)}"{e}{m}/>')
    for c in b.children:
        lines.append(body_xml(c, mats, indent + 2))
    lines.append(f"{pad}</body>")
    return "\n".join(lines)


def scene_xml(world: list[Body], mats: Materials, width: int, height: int) -> str:
    bodies = "\n".join(body_xml(b, mats) for b in world)
    return f"""<mujoco model="video2sim_synth">
  <compiler angle="degree"/>
  <option gravity="0 0 0"/>
  <statistic extent="2" center="0 0 1"/>
  <visual>
    <global offwidth="{max(width, 64)}" offheight="{max(height, 64)}"/>
    <map znear="0.005" zfar="20"/>
    <headlight ambient="0.35 0.35 0.35" diffuse="0.35 0.35 0.35" specular="0 0 0"/>
    <quality shadowsize="0"/>
  </visual>
  <asset>
    {chr(10).join('    ' + x for x in mats.xml).strip()}
  </asset>
  <worldbody>
    <light name="key" directional="true" pos="1 -3 4" dir="-0.3 0.6 -0.75" diffuse="0.45 0.45 0.42" specular="0 0 0" castshadow="false"/>
    <light name="fill" directional="true" pos="-2 -2 3" dir="0.5 0.5 -0.7" diffuse="0.2 0.2 0.22" specular="0 0 0" castshadow="false"/>
    <camera name="cam" pos="0 -2 1.5" quat="1 0 0 0" fovy="55"/>
{bodies}
  </worldbody>
</mujoco>
"""


def build_room(mats: Materials, rng: np.random.Generator, back_y: float, obj_halfwidth: float,
               door_opening: tuple | None = None) -> list[Body]:
    """Floor, back and side walls, and static furniture beside the object.

    ``back_y``: y of the back wall's front face (the object stands against it, facing -y).
    ``door_opening``: (x_min, x_max, z_max) of an opening in the back wall (room door);
    a second room lies behind it so the swinging door uncovers real background.
    """
    floor_kind = rng.choice(["wood", "tiles"])
    floor_col = rng.uniform([0.45, 0.35, 0.25], [0.75, 0.6, 0.45])
    mats.add("floor", floor_kind, floor_col, tile_m=rng.uniform(0.6, 1.0))
    wall_col = rng.uniform(0.6, 0.9, 3)
    mats.add("wall", "noise", wall_col, tile_m=rng.uniform(0.8, 1.5))
    mats.add("wall_plain", "plaster", wall_col * 0.95, tile_m=2.0)  # low-texture side wall
    mats.add("rug", "fabric", rng.uniform(0.3, 0.8, 3), tile_m=0.4)
    mats.add("furn", "wood", rng.uniform([0.35, 0.2, 0.1], [0.7, 0.5, 0.3]), tile_m=0.5)
    mats.add("deco", "noise", rng.uniform(0.2, 0.9, 3), tile_m=0.3)
    mats.add("room2", "tiles", rng.uniform(0.3, 0.7, 3), tile_m=0.5)

    room = Body("room")
    room.box((4.0, 4.0, 0.02), (0, back_y - 2.0, -0.02), "floor")
    wall_h, t = 1.5, 0.05
    if door_opening is None:
        room.box((4.0, t, wall_h), (0, back_y + t, wall_h), "wall")
    else:
        x0, x1, ztop = door_opening
        room.box(((x0 + 4.0) / 2, t, wall_h), ((x0 - 4.0) / 2, back_y + t, wall_h), "wall")
        room.box(((4.0 - x1) / 2, t, wall_h), ((x1 + 4.0) / 2, back_y + t, wall_h), "wall")
        room.box(((x1 - x0) / 2, t, (2 * wall_h - ztop) / 2), ((x0 + x1) / 2, back_y + t, (2 * wall_h + ztop) / 2), "wall")
        # the room behind: floor, far wall, a cabinet and a picture in view of the door
        room.box((3.0, 1.5, 0.02), (0, back_y + 1.6, -0.02), "room2")
        room.box((3.0, t, wall_h), (0, back_y + 3.1, wall_h), "deco")
        room.box((0.4, 0.25, 0.45), ((x0 + x1) / 2 + 0.2, back_y + 2.6, 0.45), "furn")
    room.box((t, 4.0, wall_h), (-4.0, back_y - 2.0, wall_h), "wall_plain")
    room.box((t, 4.0, wall_h), (4.0, back_y - 2.0, wall_h), "wall")
    room.box((rng.uniform(0.6, 1.0), rng.uniform(0.5, 0.8), 0.004), (rng.uniform(-0.4, 0.4), back_y - 1.2, 0.004), "rug")
    # furniture beside the object: a table with a pot on one side, a box shelf on the other
    side = rng.choice([-1.0, 1.0])
    tx = side * (obj_halfwidth + rng.uniform(0.55, 0.8))
    table = Body("table", pos=(tx, back_y - 0.45, 0))
    table.box((0.35, 0.3, 0.02), (0, 0, 0.72), "furn")
    for sx in (-0.3, 0.3):
        for sy in (-0.25, 0.25):
            table.box((0.025, 0.025, 0.35), (sx, sy, 0.35), "furn")
    table.cyl(0.08, 0.1, (0.05, 0.0, 0.84), "deco")
    shelf = Body("shelf", pos=(-side * (obj_halfwidth + rng.uniform(0.45, 0.7)), back_y - 0.2, 0))
    shelf.box((0.25, 0.18, 0.5), (0, 0, 0.5), "deco")
    shelf.box((0.15, 0.12, 0.1), (0.02, 0.0, 1.1), "furn")
    if door_opening is None:  # a picture on the wall above the object
        room.box((0.3, 0.01, 0.2), (rng.uniform(-0.3, 0.3), back_y - 0.01, 2.1), "deco")
    return [room, table, shelf]
