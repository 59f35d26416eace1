"""The articulated objects of the synthetic suite (the categories of the paper's Table 1
plus a cylindrical swivel chair and the sample cabinet), built from boxes and cylinders.

Object frame: origin on the floor under the centre of the footprint, z up, the front
faces -y (towards the camera). Every builder returns an :class:`ObjectSpec`.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from video2sim.synth.scene import Body, Joint, Materials

GAP = 0.003  # between neighbouring fronts


@dataclass
class PartSpec:
    """One moving part and how it moves. Schedules are (q_start, q_end, t0, t1): the joint
    eases (smoothstep) from q_start to q_end between normalised times t0 and t1."""

    name: str
    body: str
    motion_type: str  # R | T | RT
    hinge: str | None = None
    slide: str | None = None
    rot: tuple | None = None
    lin: tuple | None = None
    pitch: float | None = None  # helical RT: slide - slide0 = pitch * (hinge - hinge0)


@dataclass
class ObjectSpec:
    root: Body
    parts: list[PartSpec]
    size: tuple  # (W, D, H) of the object, metres
    target: tuple | None = None  # camera look-at point in the object frame (default: bbox centre)
    distance_scale: float = 1.0
    door_opening: tuple | None = None  # (x0, x1, ztop) opening in the back wall
    extra_static: list[Body] = field(default_factory=list)


def carcass(b: Body, w, d, h, th, mat, z0=0.0, shelves=(), inner=None):
    """Hollow box open at the front (y = -d/2): back, sides, top, bottom, shelves."""
    inner = inner or mat
    b.box((w / 2, th / 2, h / 2), (0, d / 2 - th / 2, z0 + h / 2), inner)
    b.box((th / 2, d / 2, h / 2), (-w / 2 + th / 2, 0, z0 + h / 2), mat)
    b.box((th / 2, d / 2, h / 2), (w / 2 - th / 2, 0, z0 + h / 2), mat)
    b.box((w / 2, d / 2, th / 2), (0, 0, z0 + h - th / 2), mat)
    b.box((w / 2, d / 2, th / 2), (0, 0, z0 + th / 2), mat)
    for zs in shelves:
        b.box((w / 2 - th, d / 2 - th, th / 2), (0, -th / 2, z0 + zs), inner)


def hinged_door(name, hinge_x, front_y, zc, w, h, th, mat, side, handle_mat, rng_open, window) -> tuple[Body, PartSpec]:
    """A door panel in front of the carcass; ``side`` 'left' hinges at its left edge."""
    sgn = 1.0 if side == "left" else -1.0
    body = Body(name, pos=(hinge_x, front_y, zc))
    body.joints.append(Joint(f"{name}_hinge", "hinge", (0, 0, -sgn)))  # +q opens towards -y
    body.box((w / 2 - GAP, th / 2, h / 2 - GAP), (sgn * w / 2, -th / 2, 0), mat)
    body.box((0.012, 0.012, min(0.07, h / 6)), (sgn * (w - 0.05), -th - 0.012, 0), handle_mat)
    return body, PartSpec(name, name, "R", hinge=f"{name}_hinge", rot=(0.0, rng_open, *window))


def drawer(name, x, front_y, zc, w, h, depth, th, mat, box_mat, handle_mat, pull, window) -> tuple[Body, PartSpec]:
    body = Body(name, pos=(x, front_y, zc))
    body.joints.append(Joint(f"{name}_slide", "slide", (0, -1, 0)))
    body.box((w / 2 - GAP, th / 2, h / 2 - GAP), (0, -th / 2, 0), mat)  # front
    ih, iw = h / 2 - 0.03, w / 2 - 0.03
    body.box((iw, depth / 2, 0.005), (0, depth / 2, -ih), box_mat)  # bottom
    body.box((0.006, depth / 2, ih * 0.8), (-iw, depth / 2, -ih * 0.2), box_mat)
    body.box((0.006, depth / 2, ih * 0.8), (iw, depth / 2, -ih * 0.2), box_mat)
    body.box((iw, 0.006, ih * 0.8), (0, depth, -ih * 0.2), box_mat)
    body.box((min(0.06, w / 5), 0.012, 0.01), (0, -th - 0.012, h / 4), handle_mat)
    return body, PartSpec(name, name, "T", slide=f"{name}_slide", lin=(0.0, pull, *window))


def _windows(n, rng, lo=0.05, hi=0.95, overlap=0.35):
    """n staggered motion windows in [lo, hi] that overlap a little."""
    span = (hi - lo) / (n - (n - 1) * overlap)
    out = []
    for k in range(n):
        t0 = lo + k * span * (1 - overlap) + rng.uniform(-0.02, 0.02)
        out.append((max(lo, t0), min(hi, t0 + span)))
    return out


def _amp(slow: bool) -> float:
    return 0.45 if slow else 1.0


def cabinet(rng, mats: Materials, slow=False) -> ObjectSpec:
    """The sample: a cabinet with a hinged door (left) and a drawer (top right)."""
    w, d, h, th = 0.8, 0.45, 0.85, 0.02
    mats.add("cab", "wood", rng.uniform([0.5, 0.35, 0.2], [0.8, 0.6, 0.4]), 0.4)
    mats.add("cab_in", "noise", (0.85, 0.82, 0.75), 0.3)
    mats.add("front", "noise", rng.uniform(0.3, 0.8, 3), 0.35)
    mats.add("metal", None, (0.75, 0.75, 0.78), specular=0.3)
    root = Body("object")
    carcass(root, w, d, h, th, "cab", shelves=(0.42,), inner="cab_in")
    root.box((th / 2, d / 2 - th, h / 2 - th), (0, 0, h / 2), "cab_in")  # divider
    root.box((w / 4 - GAP, th / 2, (h - 0.22) / 2 - GAP), (w / 4, -d / 2 - th / 2, (h - 0.22) / 2), "front")
    a = _amp(slow)
    wins = _windows(2, rng)
    door, p1 = hinged_door("door", -w / 2, -d / 2, h / 2, w / 2, h, th, "front", "left", "metal",
                           np.radians(rng.uniform(70, 90)) * a, wins[0])
    drw, p2 = drawer("drawer", w / 4, -d / 2, h - 0.11, w / 2, 0.22, d - 0.06, th, "front", "cab_in", "metal",
                     rng.uniform(0.2, 0.28) * a, wins[1])
    root.children += [door, drw]
    return ObjectSpec(root, [p1, p2], (w, d, h))


def fridge(rng, mats, slow=False) -> ObjectSpec:
    """Three hinged doors: a freezer door on top and French doors below; dark, low-texture fronts."""
    w, d, h, th = 0.72, 0.66, 1.75, 0.03
    dark = rng.uniform(0.08, 0.16)
    mats.add("fr_body", None, (dark, dark, dark * 1.05), specular=0.4)  # low texture
    mats.add("fr_door", None, (dark * 0.9, dark * 0.9, dark), specular=0.4)
    mats.add("fr_in", "noise", (0.9, 0.9, 0.88), 0.25)
    mats.add("metal", None, (0.7, 0.7, 0.72), specular=0.3)
    root = Body("object")
    carcass(root, w, d, h, th, "fr_body", shelves=(0.4, 0.8, 1.3), inner="fr_in")
    root.box((w / 2 - th, d / 2 - th, th / 2), (0, 0, 1.2), "fr_in")  # freezer floor
    a = _amp(slow)
    wins = _windows(3, rng)
    hz = 1.2
    top, p1 = hinged_door("freezer", w / 2, -d / 2, (hz + h) / 2, w, h - hz, th, "fr_door", "right", "metal",
                          np.radians(rng.uniform(70, 95)) * a, wins[0])
    left, p2 = hinged_door("door_l", -w / 2, -d / 2, hz / 2, w / 2, hz, th, "fr_door", "left", "metal",
                           np.radians(rng.uniform(70, 95)) * a, wins[1])
    right, p3 = hinged_door("door_r", w / 2, -d / 2, hz / 2, w / 2, hz, th, "fr_door", "right", "metal",
                            np.radians(rng.uniform(70, 95)) * a, wins[2])
    root.children += [top, left, right]
    return ObjectSpec(root, [p1, p2, p3], (w, d, h))


def door(rng, mats, slow=False) -> ObjectSpec:
    """A room door in the back wall; it swings away into a second room (uncovering it)."""
    w, h, th = 0.86, 2.02, 0.04
    mats.add("door", "wood", rng.uniform([0.55, 0.4, 0.25], [0.85, 0.7, 0.5]), 0.6)
    mats.add("jamb", "noise", rng.uniform(0.7, 0.95, 3), 0.3)
    mats.add("metal", None, (0.75, 0.72, 0.6), specular=0.4)
    root = Body("object")
    jt = 0.06
    root.box((jt / 2, 0.07, h / 2 + jt / 2), (-w / 2 - jt / 2, 0.0, (h + jt) / 2), "jamb")
    root.box((jt / 2, 0.07, h / 2 + jt / 2), (w / 2 + jt / 2, 0.0, (h + jt) / 2), "jamb")
    root.box((w / 2 + jt, 0.07, jt / 2), (0, 0.0, h + jt / 2), "jamb")
    body = Body("door", pos=(-w / 2, -0.02, 0))
    body.joints.append(Joint("door_hinge", "hinge", (0, 0, 1)))  # +q swings away (+y)
    body.box((w / 2 - GAP, th / 2, h / 2 - GAP), (w / 2, th / 2, h / 2), "door")
    body.box((0.03, 0.012, 0.012), (w - 0.09, -0.015, 1.0), "metal")
    body.cyl(0.025, 0.008, (w - 0.09, -0.006, 1.0), "metal", euler=(90, 0, 0))
    root.children.append(body)
    # slow opening: a long, shallow swing
    p = PartSpec("door", "door", "R", hinge="door_hinge",
                 rot=(0.0, np.radians(rng.uniform(40, 55)) * _amp(slow), 0.1, 0.9))
    return ObjectSpec(root, [p], (w + 2 * jt, 0.14, h), door_opening=(-w / 2, w / 2, h), distance_scale=1.0)


def cupboard(rng, mats, slow=False) -> ObjectSpec:
    """Four hinged doors in two pairs."""
    w, d, h, th = 1.4, 0.42, 0.82, 0.02
    mats.add("cup", "wood", rng.uniform([0.5, 0.3, 0.15], [0.8, 0.55, 0.35]), 0.45)
    mats.add("cup_in", "noise", rng.uniform(0.7, 0.9, 3), 0.3)
    mats.add("cup_front", "wood", rng.uniform([0.6, 0.45, 0.3], [0.9, 0.75, 0.6]), 0.35)
    mats.add("metal", None, (0.7, 0.7, 0.72), specular=0.3)
    root = Body("object")
    carcass(root, w, d, h, th, "cup", shelves=(0.4,), inner="cup_in")
    root.box((th / 2, d / 2 - th, h / 2 - th), (0, 0, h / 2), "cup_in")
    a = _amp(slow)
    wins = _windows(4, rng)
    dw = w / 4
    specs = [("door_1", -w / 2, "left"), ("door_2", 0.0, "right"), ("door_3", 0.0, "left"), ("door_4", w / 2, "right")]
    parts = []
    for (name, hx, side), win in zip(specs, wins):
        hx = hx + (GAP if hx == 0.0 and side == "left" else -GAP if hx == 0.0 else 0.0)
        b, p = hinged_door(name, hx, -d / 2, h / 2, dw, h, th, "cup_front", side, "metal",
                           np.radians(rng.uniform(65, 95)) * a, win)
        root.children.append(b)
        parts.append(p)
    return ObjectSpec(root, parts, (w, d, h))


def faucet(rng, mats, slow=False) -> ObjectSpec:
    """A kitchen counter with a sink and a faucet whose small lever lifts (a small handle)."""
    w, d, h = 0.9, 0.55, 0.86
    mats.add("counter", "noise", rng.uniform(0.35, 0.75, 3), 0.25)
    mats.add("cab", "wood", rng.uniform([0.5, 0.35, 0.2], [0.8, 0.6, 0.4]), 0.4)
    mats.add("basin", "brushed", (0.65, 0.66, 0.68), 0.2)
    mats.add("chrome", "brushed", (0.8, 0.8, 0.82), 0.05)
    mats.add("lever", "noise", (0.85, 0.85, 0.9), 0.03)
    root = Body("object")
    root.box((w / 2, d / 2 - 0.02, (h - 0.04) / 2), (0, 0.02, (h - 0.04) / 2), "cab")
    # counter top with a sink hole (x in [-0.22, 0.22], y in [-0.18, 0.12])
    zt = h - 0.02
    root.box((w / 2, (d / 2 - 0.18 + 0.0) / 2, 0.02), (0, (-d / 2 - 0.18) / 2, zt), "counter")
    root.box((w / 2, (d / 2 - 0.12) / 2, 0.02), (0, (d / 2 + 0.12) / 2, zt), "counter")
    root.box(((w / 2 - 0.22) / 2, 0.15, 0.02), (-(w / 2 + 0.22) / 2, -0.03, zt), "counter")
    root.box(((w / 2 - 0.22) / 2, 0.15, 0.02), ((w / 2 + 0.22) / 2, -0.03, zt), "counter")
    root.box((0.22, 0.15, 0.005), (0, -0.03, zt - 0.18), "basin")
    root.box((0.22, 0.005, 0.09), (0, -0.18, zt - 0.09), "basin")
    root.box((0.005, 0.15, 0.09), (-0.22, -0.03, zt - 0.09), "basin")
    root.box((0.005, 0.15, 0.09), (0.22, -0.03, zt - 0.09), "basin")
    fy = 0.19
    col_h = 0.22
    root.cyl(0.022, col_h / 2, (0, fy, h + col_h / 2), "chrome")
    root.box((0.014, 0.11, 0.012), (0, fy - 0.1, h + col_h - 0.03), "chrome")  # spout
    root.box((0.012, 0.012, 0.025), (0, fy - 0.2, h + col_h - 0.055), "chrome")
    lever = Body("lever", pos=(0, fy, h + col_h + 0.008))
    lever.joints.append(Joint("lever_hinge", "hinge", (-1, 0, 0)))  # +q lifts the lever
    lever.cyl(0.016, 0.008, (0, 0, 0), "lever")
    lever.box((0.009, 0.055, 0.007), (0, -0.06, 0.004), "lever")
    root.children.append(lever)
    p = PartSpec("lever", "lever", "R", hinge="lever_hinge",
                 rot=(0.0, np.radians(rng.uniform(30, 40)) * _amp(slow), 0.15, 0.85))
    return ObjectSpec(root, [p], (w, d, h + col_h), target=(0, fy - 0.04, h + col_h - 0.02), distance_scale=0.45)


def laptop(rng, mats, slow=False) -> ObjectSpec:
    """A laptop on a desk; the lid opens about the hinge at the back of the base."""
    mats.add("desk", "wood", rng.uniform([0.5, 0.35, 0.2], [0.8, 0.6, 0.4]), 0.5)
    mats.add("lap", "brushed", rng.uniform(0.4, 0.7, 3), 0.1)
    mats.add("keys", "tiles", (0.25, 0.25, 0.27), 0.06)
    mats.add("screen", "noise", (0.2, 0.25, 0.35), 0.08)
    root = Body("object")
    dh = 0.74
    root.box((0.55, 0.32, 0.015), (0, 0, dh - 0.015), "desk")
    for sx in (-0.5, 0.5):
        for sy in (-0.27, 0.27):
            root.box((0.02, 0.02, (dh - 0.03) / 2), (sx, sy, (dh - 0.03) / 2), "desk")
    lw, ld, lt = 0.32, 0.22, 0.016
    root.box((lw / 2, ld / 2, lt / 2), (0, 0, dh + lt / 2), "lap")
    root.box((lw / 2 - 0.02, ld / 4, 0.001), (0, 0.01, dh + lt + 0.001), "keys")
    lid = Body("lid", pos=(0, ld / 2, dh + lt))
    lid.joints.append(Joint("lid_hinge", "hinge", (-1, 0, 0)))  # q = opening angle from closed
    lid.box((lw / 2, ld / 2, 0.004), (0, -ld / 2, 0.006), "lap")
    lid.box((lw / 2 - 0.012, ld / 2 - 0.012, 0.0008), (0, -ld / 2, 0.0012), "screen")
    root.children.append(lid)
    q0 = np.radians(rng.uniform(15, 30))
    q1 = q0 + np.radians(rng.uniform(70, 90)) * _amp(slow)
    p = PartSpec("lid", "lid", "R", hinge="lid_hinge", rot=(q0, q1, 0.1, 0.9))
    return ObjectSpec(root, [p], (1.1, 0.64, dh + 0.25), target=(0, 0, dh + 0.08), distance_scale=0.55)


def drawer_cabinet(rng, mats, slow=False) -> ObjectSpec:
    """Six drawers (2 columns x 3 rows), each a box with an interior that slides out."""
    w, d, h, th = 0.82, 0.5, 0.96, 0.02
    mats.add("cab", "wood", rng.uniform([0.5, 0.35, 0.2], [0.8, 0.6, 0.4]), 0.4)
    mats.add("box", "noise", rng.uniform(0.6, 0.85, 3), 0.2)
    mats.add("front", "noise", rng.uniform(0.3, 0.85, 3), 0.3)
    mats.add("metal", None, (0.72, 0.72, 0.75), specular=0.3)
    root = Body("object")
    carcass(root, w, d, h, th, "cab", inner="box")
    root.box((th / 2, d / 2 - th, h / 2 - th), (0, 0, h / 2), "cab")
    a = _amp(slow)
    wins = _windows(6, rng, overlap=0.4)
    order = rng.permutation(6)
    parts = []
    rh = (h - 2 * th) / 3
    for k in range(6):
        col, row = k % 2, k // 2
        x = (-0.5 + col) * w / 2
        zc = th + rh * (row + 0.5)
        b, p = drawer(f"drawer_{k + 1}", x, -d / 2, zc, w / 2 - th / 2, rh, d - 0.06, th, "front", "box", "metal",
                      rng.uniform(0.16, 0.3) * a, wins[order[k]])
        root.children.append(b)
        parts.append(p)
    return ObjectSpec(root, parts, (w, d, h))


def flatdoor(rng, mats, slow=False) -> ObjectSpec:
    """A wardrobe with flat sliding doors; the front panel slides sideways."""
    w, d, h, th = 1.5, 0.58, 1.95, 0.025
    mats.add("ward", "wood", rng.uniform([0.5, 0.35, 0.2], [0.8, 0.6, 0.4]), 0.5)
    mats.add("ward_in", "noise", rng.uniform(0.6, 0.9, 3), 0.3)
    mats.add("panel", "noise", rng.uniform(0.3, 0.85, 3), 0.4)
    mats.add("panel2", "fabric", rng.uniform(0.3, 0.85, 3), 0.3)
    root = Body("object")
    carcass(root, w, d, h, th, "ward", shelves=(0.5, 1.4), inner="ward_in")
    root.box((w / 4 + 0.01, 0.01, h / 2 - th), (w / 4 - 0.01, -d / 2 - 0.012, h / 2), "panel2")  # fixed panel
    body = Body("slider", pos=(-w / 4, -d / 2 - 0.04, h / 2))
    body.joints.append(Joint("slider_slide", "slide", (1, 0, 0)))
    body.box((w / 4 + 0.01, 0.01, h / 2 - th), (0, 0, 0), "panel")
    body.box((0.012, 0.01, 0.12), (-w / 4 + 0.05, -0.02, 0), "ward")
    root.children.append(body)
    p = PartSpec("slider", "slider", "T", slide="slider_slide", lin=(0.0, rng.uniform(0.45, 0.65) * _amp(slow), 0.1, 0.85))
    return ObjectSpec(root, [p], (w, d, h))


def _chair(rng, mats) -> tuple[Body, Body]:
    mats.add("plastic", "noise", rng.uniform(0.15, 0.35, 3), 0.15)
    mats.add("seat", "fabric", rng.uniform(0.2, 0.8, 3), 0.12)
    mats.add("chrome", "brushed", (0.75, 0.75, 0.78), 0.05)
    root = Body("object")
    for k in range(5):
        ang = 72.0 * k + rng.uniform(0, 10)
        c, s = np.cos(np.radians(ang)), np.sin(np.radians(ang))
        root.box((0.16, 0.025, 0.02), (0.16 * c, 0.16 * s, 0.06), "plastic", euler=(0, 0, ang))
        root.cyl(0.025, 0.02, (0.3 * c, 0.3 * s, 0.025), "plastic")
    root.cyl(0.045, 0.04, (0, 0, 0.08), "plastic")
    root.cyl(0.025, 0.13, (0, 0, 0.25), "chrome")
    seat = Body("seat", pos=(0, 0, 0.38))
    seat.joints.append(Joint("seat_hinge", "hinge", (0, 0, 1)))
    seat.joints.append(Joint("seat_slide", "slide", (0, 0, 1)))
    seat.cyl(0.035, 0.04, (0, 0, 0.0), "chrome")
    seat.box((0.24, 0.23, 0.045), (0, 0, 0.085), "seat")
    seat.box((0.22, 0.03, 0.22), (0, 0.22, 0.36), "seat")
    seat.box((0.05, 0.025, 0.08), (0, 0.2, 0.18), "plastic")
    for sx in (-0.25, 0.25):
        seat.box((0.02, 0.15, 0.015), (sx, 0.0, 0.26), "plastic")
        seat.box((0.015, 0.015, 0.06), (sx, 0.05, 0.19), "plastic")
    root.children.append(seat)
    return root, seat


def liftchair(rng, mats, slow=False) -> ObjectSpec:
    """An office chair whose seat turns and rises together (helical: slide = pitch * angle)."""
    root, _ = _chair(rng, mats)
    phi = np.radians(rng.uniform(80, 110)) * _amp(slow)
    pitch = float(rng.uniform(0.04, 0.06))
    p = PartSpec("seat", "seat", "RT", hinge="seat_hinge", slide="seat_slide",
                 rot=(0.0, phi, 0.1, 0.9), pitch=pitch)
    return ObjectSpec(root, [p], (0.65, 0.65, 1.0), distance_scale=1.15)


def swivel(rng, mats, slow=False) -> ObjectSpec:
    """The chair as a cylindrical joint: it turns first and rises later (independent)."""
    root, _ = _chair(rng, mats)
    phi = np.radians(rng.uniform(90, 130)) * _amp(slow)
    lift = float(rng.uniform(0.07, 0.1)) * _amp(slow)
    p = PartSpec("seat", "seat", "RT", hinge="seat_hinge", slide="seat_slide",
                 rot=(0.0, phi, 0.05, 0.5), lin=(0.0, lift, 0.5, 0.95))
    return ObjectSpec(root, [p], (0.65, 0.65, 1.0), distance_scale=1.15)


CATEGORIES = {
    "fridge": fridge,
    "door": door,
    "cupboard": cupboard,
    "faucet": faucet,
    "laptop": laptop,
    "drawer": drawer_cabinet,
    "flatdoor": flatdoor,
    "liftchair": liftchair,
    "swivel": swivel,
    "cabinet": cabinet,
}
