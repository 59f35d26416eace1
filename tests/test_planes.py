"""video2sim/planes.py: part labels on a static plane that the part's motion maps onto itself.

A ray-cast scene: a floor (z = 0) and a door panel standing on it (plane y = 0, 5 cm above
the floor), seen from 3 m away and above. The door's label also holds a floor blob away from
the door and a 2 px floor strip along the door's bottom edge."""

import numpy as np
import pytest

from video2sim.initialise import PartMotion
from video2sim.planes import PlaneConfig, invariant, off_plane_labels, static_planes

W, H = 160, 120
K = np.array([[150.0, 0, 80], [0, 150.0, 60], [0, 0, 1]])


def _camera():
    C = np.array([0.3, -3.0, 1.2])
    z = np.array([0.0, 0.0, 0.8]) - C
    z /= np.linalg.norm(z)
    x = np.cross(z, [0.0, 0.0, 1.0])
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    c2w = np.eye(4)
    c2w[:3, :3] = np.stack([x, y, z], 1)
    c2w[:3, 3] = C
    return c2w


def _scene():
    """(depth [H, W], hit [H, W]: 0 none, 1 floor, 2 door, floor points [H, W, 3], c2w)."""
    c2w = _camera()
    u, v = np.meshgrid(np.arange(W) + 0.5, np.arange(H) + 0.5)
    rays = np.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], np.ones_like(u)], -1) @ c2w[:3, :3].T
    C = c2w[:3, 3]
    with np.errstate(divide="ignore", invalid="ignore"):
        t_floor = np.where(rays[..., 2] < 0, -C[2] / rays[..., 2], np.inf)
        t_door = -C[1] / rays[..., 1]
    P_door = C + t_door[..., None] * rays
    on_door = (np.abs(P_door[..., 0]) < 0.5) & (P_door[..., 2] > 0.05) & (P_door[..., 2] < 2.0) & (t_door > 0)
    t_door = np.where(on_door, t_door, np.inf)
    t = np.minimum(t_floor, t_door)
    hit = np.where(np.isinf(t), 0, np.where(t_door < t_floor, 2, 1))
    depth = np.where(hit > 0, t, 0.0)  # the rays' camera z is 1: t is the z-depth
    return depth, hit, C + np.where(np.isinf(t), 0, t)[..., None] * rays, c2w


def _labels(hit, P):
    lab = (hit == 2).astype(np.int64)
    blob = (hit == 1) & (np.linalg.norm(P[..., :2] - [-1.0, -0.8], axis=-1) < 0.25)
    strip = np.zeros_like(blob)
    for x in range(W):  # the two floor pixels right below the door in each column
        ys = np.nonzero(hit[:, x] == 2)[0]
        if len(ys):
            strip[ys.max() + 1: ys.max() + 3, x] = hit[ys.max() + 1: ys.max() + 3, x] == 1
    lab[blob | strip] = 1
    return lab, blob, strip


def _part(mt, d):
    z = np.zeros(4)
    return PartMotion(mt, np.asarray(d, float), np.array([0.5, 0.0, 0.0]), z, z, None, 1.0)


@pytest.fixture(scope="module")
def scene():
    depth, hit, P, c2w = _scene()
    lab, blob, strip = _labels(hit, P)
    assert blob.sum() > 100 and strip.sum() > 50 and (hit == 2).sum() > 1000  # the scene as intended
    planes = static_planes(P[(lab == 0) & (depth > 0)], PlaneConfig())
    return depth, hit, lab, blob, strip, c2w, planes


def test_floor_plane_found(scene):
    planes = scene[-1]
    assert len(planes) >= 1
    n, c = planes[0][:3], planes[0][3]
    assert abs(abs(n[2]) - 1.0) < 1e-3 and abs(c) < 5e-3  # z = 0 within 1e-3 / 5 mm


@pytest.mark.parametrize("mt, d", [("R", [0.0, 0.0, 1.0]), ("T", [1.0, 0.0, 0.0])])
def test_floor_blob_given_back_door_and_strip_kept(scene, mt, d):
    depth, hit, lab, blob, strip, c2w, planes = scene
    new, dropped = off_plane_labels(lab, depth, K, c2w, [_part(mt, d)], planes, PlaneConfig())
    assert (new[blob] == 0).all()  # the floor blob: static
    assert (new[hit == 2] == 1).all()  # the door: every pixel kept
    assert (new[strip] == 1).all()  # the thin strip along its bottom edge: kept
    assert dropped == {1: int(blob.sum())}


@pytest.mark.parametrize("mt, d", [("R", [1.0, 0.0, 0.0]), ("T", [0.0, 0.0, 1.0]), ("RT", [0.0, 0.0, 1.0])])
def test_motion_that_leaves_the_floor_changes_nothing(scene, mt, d):
    depth, hit, lab, blob, strip, c2w, planes = scene
    new, dropped = off_plane_labels(lab, depth, K, c2w, [_part(mt, d)], planes, PlaneConfig())
    assert dropped == {} and (new == lab).all()


def test_part_mostly_on_the_plane_left_alone(scene):
    depth, hit, lab, blob, strip, c2w, planes = scene
    rug = lab.copy()
    rug[(hit == 1) & (np.arange(H)[:, None] > 70)] = 1  # a slid rug: most of the part (6660 of 11.4k px) on the floor
    new, dropped = off_plane_labels(rug, depth, K, c2w, [_part("T", [1.0, 0.0, 0.0])], planes, PlaneConfig())
    assert dropped == {} and (new == rug).all()


def test_invariance_angles():
    n = np.array([0.0, 0.0, 1.0])
    tilt = np.radians(5.0)
    assert invariant(n, "R", [np.sin(tilt), 0.0, np.cos(tilt)], 8.0)  # 5 deg from the normal
    assert not invariant(n, "R", [np.sin(3 * tilt), 0.0, np.cos(3 * tilt)], 8.0)  # 15 deg
    assert invariant(n, "T", [np.cos(tilt), 0.0, np.sin(tilt)], 8.0)
    assert not invariant(n, "T", [np.cos(3 * tilt), 0.0, np.sin(3 * tilt)], 8.0)
    assert not invariant(n, "RT", [0.0, 0.0, 1.0], 8.0)
