"""The articulation model: parsing ground truth / analysis, joint mapping, limits, and
forward kinematics that reproduce the observed part motions."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest
import trimesh

from video2sim.articulation import (LimitConfig, ModelError, PartMotion, build_model, load_analysis_parts,
                                    load_ground_truth_parts, observed_limits)
from video2sim.collision import CollisionConfig, decompose, inertial_from_pieces
from video2sim.errors import UserError
from video2sim.geometry import screw_transform

SAMPLE = Path(__file__).resolve().parents[1] / "samples" / "cabinet"


def _parts(n=25):
    s = np.linspace(0, 1, n) ** 1.5
    d = np.array([0.3, -0.2, 0.9])
    d /= np.linalg.norm(d)
    return [
        PartMotion(1, "door", "R", np.array([0, 0, -1.0]), np.array([0.4, 0.1, 0.5]), -1.3 * s, np.zeros(n)),
        PartMotion(2, "drawer", "T", np.array([0, -1.0, 0]), None, np.zeros(n), 0.25 * s),
        PartMotion(3, "lift", "RT", d, np.array([0.1, 0.2, 0.3]), 2.0 * s, 0.04 * 2.0 * s, pitch=0.04),
        PartMotion(4, "swivel", "RT", d, np.array([-0.1, 0.0, 0.2]), 1.0 * s, -0.1 * s, pitch=None),
    ]


def _meshes():
    out = {}
    for k, c in enumerate([[0, 0, 0.4], [0.2, 0.1, 0.5], [0, -0.2, 0.2], [0.1, 0.2, 0.5], [-0.1, 0, 0.3]]):
        m = trimesh.creation.box(extents=[0.2 + 0.05 * k, 0.1, 0.15])
        m.apply_translation(c)
        out[k] = m
    return out


@pytest.fixture(scope="module")
def model():
    return build_model("test", _parts(), _meshes(), CollisionConfig(method="hull"))


def test_joint_mapping(model):
    kinds = {j.name: (j.type, j.parent, j.child, None if j.mimic is None else (j.mimic.joint, j.mimic.multiplier))
             for j in model.joints}
    assert kinds == {
        "door_hinge": ("revolute", "base", "door", None),
        "drawer_slide": ("prismatic", "base", "drawer", None),
        "lift_hinge": ("revolute", "base", "lift_carrier", None),
        "lift_slide": ("prismatic", "lift_carrier", "lift", ("lift_hinge", 0.04)),
        "swivel_hinge": ("revolute", "base", "swivel_carrier", None),
        "swivel_slide": ("prismatic", "swivel_carrier", "swivel", None),
    }
    assert [j.name for j in model.actuated_joints] == ["door_hinge", "drawer_slide", "lift_hinge",
                                                        "swivel_hinge", "swivel_slide"]


def test_forward_kinematics_reproduce_part_motions(model):
    """At every frame, the link pose from the observed joint values equals the part's
    screw motion applied to its frame-0 pose (1e-9)."""
    parts = {p.id: p for p in _parts()}
    for t in range(parts[1].num_frames):
        poses = model.forward(model.frame_config(t))
        for lk in model.links:
            if lk.role != "part":
                continue
            p = parts[lk.part_id]
            want = screw_transform(p.direction, p.point if p.point is not None else np.zeros(3),
                                   p.rotation[t], p.translation[t]) @ lk.pose0
            np.testing.assert_allclose(poses[lk.name], want, atol=1e-9)
    # mimic: the helical slide follows the hinge without being given
    q = model.full_config({"lift_hinge": 0.7})
    assert q["lift_slide"] == pytest.approx(0.028, abs=1e-12)


def test_limits_from_observed_range(model):
    lim = LimitConfig()
    door = model.joint("door_hinge")
    pad = max(lim.relative * 1.3, lim.absolute_rad)
    assert (door.lower, door.upper) == pytest.approx((-1.3 - pad, pad), abs=1e-12)
    drawer = model.joint("drawer_slide")
    pad = max(lim.relative * 0.25, lim.absolute_m)
    assert (drawer.lower, drawer.upper) == pytest.approx((-pad, 0.25 + pad), abs=1e-12)
    for j in model.joints:  # every observed value is inside its limits
        assert j.lower < j.values.min() and j.values.max() < j.upper
    assert observed_limits(np.array([0.0, 0.0]), "prismatic", lim) == pytest.approx((-0.005, 0.005))


def test_inertia_from_mesh_with_density():
    """A 0.2 x 0.3 x 0.4 m box at 500 kg/m^3: 12 kg, the textbook tensor, centred."""
    box = trimesh.creation.box(extents=[0.2, 0.3, 0.4])
    box.apply_translation([1, 2, 3])
    ine = inertial_from_pieces(decompose(box, CollisionConfig(method="hull")), 500.0)
    assert ine.mass == pytest.approx(12.0, rel=1e-9)
    np.testing.assert_allclose(ine.com, [1, 2, 3], atol=1e-9)
    np.testing.assert_allclose(np.diag(ine.inertia), 12 / 12 * np.array([0.25, 0.2, 0.13]), rtol=1e-9)


def test_coacd_small_budget_covers_an_l_shape():
    """coacd with a tiny budget splits a concave L into convex pieces whose union volume
    is the L's within 15% (one hull would overshoot by 1/3)."""
    a = trimesh.creation.box(extents=[0.4, 0.1, 0.1])
    b = trimesh.creation.box(extents=[0.1, 0.3, 0.1])
    b.apply_translation([-0.15, 0.2, 0])
    L = trimesh.util.concatenate([a, b])
    L = trimesh.boolean.union([a, b], engine="manifold") if trimesh.boolean.engines_available else L
    cfg = CollisionConfig(method="coacd", max_pieces=4, coacd_preprocess_resolution=20, coacd_resolution=300,
                          coacd_mcts_iterations=20, coacd_mcts_nodes=10)
    pieces = decompose(L, cfg)
    assert 2 <= len(pieces) <= 4 and all(p.is_convex for p in pieces)
    vol = sum(p.volume for p in pieces)
    assert vol == pytest.approx(0.4 * 0.1 * 0.1 + 0.1 * 0.3 * 0.1, rel=0.15)


def test_ground_truth_parts_of_sample():
    parts, gt = load_ground_truth_parts(SAMPLE)
    assert [p.motion_type for p in parts] == [q["motion_type"] for q in gt["parts"]]
    for p, q in zip(parts, gt["parts"]):
        assert p.num_frames == gt["num_frames"]
        np.testing.assert_allclose(p.direction, q["axis_direction"], atol=1e-12)


def _analysis_from_gt(tmp_path):
    parts, gt = load_ground_truth_parts(SAMPLE)
    a = {"version": 1, "frame": "world", "units": {"length": "m", "angle": "rad"},
         "parts": [{k: q[k] for k in ("id", "motion_type", "axis_direction", "axis_point", "rotation",
                                      "translation", "pitch")} for q in gt["parts"]]}
    (tmp_path / "analysis.json").write_text(json.dumps(a))
    shutil.copytree(SAMPLE / "masks", tmp_path / "segmentation")
    return a


def test_analysis_parts_match_ground_truth(tmp_path):
    _analysis_from_gt(tmp_path)
    pa, _ = load_analysis_parts(tmp_path)
    pg, _ = load_ground_truth_parts(SAMPLE)
    for a, g in zip(pa, pg):
        for t in range(a.num_frames):
            np.testing.assert_allclose(a.transform(t), g.transform(t), atol=1e-12)


@pytest.mark.parametrize("breakage,needle", [
    (lambda a: a.update(version=2), "version"),
    (lambda a: a["parts"][0].update(motion_type="X"), "motion_type"),
    (lambda a: a["parts"][0].pop("axis_point"), "axis_point"),
    (lambda a: a["parts"][0].update(axis_direction=[0, 0]), "axis_direction"),
    (lambda a: a["parts"][1].update(translation=[0.0, 1.0]), "translation has shape"),
    (lambda a: a["parts"][1].update(rotation=[0.0] * 7, translation=[0.0] * 7), "frame counts"),
    (lambda a: a.update(parts=[]), "no moving parts"),
])
def test_bad_analysis_is_a_user_error(tmp_path, breakage, needle):
    a = _analysis_from_gt(tmp_path)
    breakage(a)
    (tmp_path / "analysis.json").write_text(json.dumps(a))
    with pytest.raises(UserError, match=needle):
        load_analysis_parts(tmp_path)


def test_validate_rejects_broken_models(model):
    import copy

    m = copy.deepcopy(model)
    m.joint("door_hinge").lower = 5.0
    with pytest.raises(ModelError, match="limits"):
        m.validate()
    m = copy.deepcopy(model)
    m.link("door").pose0 = m.link("door").pose0 @ screw_transform([0, 0, 1], [0, 0, 0], 0.1, 0)
    with pytest.raises(ModelError, match="pose0"):
        m.validate()
    m = copy.deepcopy(model)
    m.joint("lift_slide").mimic.joint = "nope"
    with pytest.raises(ModelError, match="mimics"):
        m.validate()


def test_two_sided_visual_is_seen_from_behind_in_mujoco(tmp_path):
    """An open sheet (a door fused from its front only) is invisible from behind in MuJoCo
    (back faces are culled); two_sided doubles it with reversed winding on its own vertices
    (opposite normals), so both sides render the same area; a closed box is kept as is."""
    import os

    os.environ.setdefault("MUJOCO_GL", "egl")
    import mujoco
    import trimesh

    from video2sim.articulation import two_sided

    # a slightly bulged square (MuJoCo refuses coplanar meshes), faces wound towards +x
    sheet = trimesh.Trimesh([[0, -0.5, -0.5], [0, 0.5, -0.5], [0, 0.5, 0.5], [0, -0.5, 0.5], [0.05, 0, 0]],
                            [[0, 1, 4], [1, 2, 4], [2, 3, 4], [3, 0, 4]])
    both = two_sided(sheet)
    assert len(both.faces) == 8 and len(both.vertices) == 10
    assert np.allclose(both.face_normals[:4], -both.face_normals[4:])
    box = trimesh.creation.box()
    assert two_sided(box) is box

    def pixels(mesh, cam_x):
        path = tmp_path / f"m{len(mesh.faces)}.obj"  # one file per mesh: MuJoCo caches meshes by path
        mesh.export(path)
        xml = f"""<mujoco><asset><mesh name="m" file="{path}" inertia="shell"/></asset>
        <worldbody><light pos="0 0 3"/><geom type="mesh" mesh="m" rgba="1 0 0 1"/>
        <camera name="c" pos="{cam_x} 0 0" xyaxes="0 {1 if cam_x > 0 else -1} 0 0 0 1"/></worldbody></mujoco>"""
        m = mujoco.MjModel.from_xml_string(xml)
        d = mujoco.MjData(m)
        mujoco.mj_forward(m, d)
        with mujoco.Renderer(m, 64, 64) as r:
            r.enable_segmentation_rendering()
            r.update_scene(d, camera="c")
            seg = r.render()
        return int((seg[..., 0] >= 0).sum())  # pixels showing the geom

    front, back = pixels(sheet, 2.0), pixels(sheet, -2.0)
    assert front > 500 and back == 0  # the culling this guards against
    assert pixels(both, 2.0) == front and abs(pixels(both, -2.0) - front) <= 0.02 * front
