"""Helpers of tests/test_sim_check*.py: assets exported from a synthetic capture's ground
truth with its ground-truth meshes (so the replay is judged without meshing error), and
the perturbations the check must catch."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from exporters import export_all
from video2sim.articulation import ArticulatedModel, from_ground_truth
from video2sim.collision import CollisionConfig
from video2sim.geometry import rotation_about


def gt_mesh_model(capture: Path) -> ArticulatedModel:
    return from_ground_truth(capture, collision=CollisionConfig(method="hull"), true_meshes=True)


def write_asset(model: ArticulatedModel, out: Path) -> Path:
    """The asset layout `video2sim export` writes (model files + asset.json's link map)."""
    export_all(model, out)
    (out / "asset.json").write_text(json.dumps({
        "version": 1, "model": model.name, "source": {"source": "ground_truth"},
        "links": [{"name": lk.name, "role": lk.role, "part_id": lk.part_id} for lk in model.links],
        "joints": [{"name": j.name, "type": j.type, "parent": j.parent, "child": j.child} for j in model.joints]}))
    return out


def tilt_axis(model: ArticulatedModel, joint: str, degrees: float) -> None:
    """Rotate a joint's axis by ``degrees`` about a direction perpendicular to it."""
    j = model.joint(joint)
    a = np.asarray(j.axis, float)
    perp = np.cross(a, [1.0, 0, 0] if abs(a[0]) < 0.9 else [0, 1.0, 0])
    j.axis = rotation_about(perp / np.linalg.norm(perp), np.radians(degrees)) @ a
    model.validate()


def swap_type(model: ArticulatedModel, joint: str) -> None:
    j = model.joint(joint)
    j.type = "revolute" if j.type == "prismatic" else "prismatic"
    model.validate()
