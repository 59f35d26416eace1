"""The check camera: a sphere at a known world point lands where geometry.project puts
it (off-centre principal point, fx != fy), with the right z-depth, in both the OpenGL
and the mj_multiRay renderer; both renderers agree on a real asset."""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np
import pytest

from sim_checks.mj import compile_mjcf
from sim_checks.render import FrameRenderer
from video2sim.geometry import intrinsic_matrix, look_at, project

XML = """<mujoco><worldbody><body name="ball" pos="0.3 -0.2 0.1">
<geom type="sphere" size="0.08" group="2"/></body></worldbody></mujoco>"""


@pytest.mark.parametrize("backend", ["gl", "raycast"])
def test_camera_projection(tmp_path, backend):
    p = tmp_path / "m.xml"
    p.write_text(XML)
    W, H = 160, 120
    K = intrinsic_matrix(140.0, 155.0, 70.3, 66.1)
    c2w = look_at(np.array([1.2, -1.5, 0.9]), np.array([0.0, 0.0, 0.0]))
    m = compile_mjcf(p, camera=(W, H))
    import mujoco

    d = mujoco.MjData(m)
    mujoco.mj_forward(m, d)
    r = FrameRenderer(m, W, H, backend)
    try:
        r.set_camera(d, c2w, K)
        depth, body, _ = r.render(d)
    finally:
        r.close()
    assert r.backend == backend
    centre = np.array([0.3, -0.2, 0.1])
    uv, z = project(centre[None], K, c2w)
    v, u = np.nonzero(body == m.body("ball").id)
    assert len(u) > 50
    np.testing.assert_allclose([u.mean() + 0.5, v.mean() + 0.5], uv[0], atol=0.5)
    # nearest surface point along the optical ray through the centre pixel: z - r * (z / dist)
    i, j = int(uv[0, 1]), int(uv[0, 0])
    dist = np.linalg.norm(centre - c2w[:3, 3])
    assert depth[i, j] == pytest.approx(z[0] * (1 - 0.08 / dist), abs=2e-3)
    assert np.all(depth[body < 0] == 0)


def test_raycast_matches_gl(synth_capture, tmp_path):
    from sim_check_helpers import gt_mesh_model, write_asset
    from sim_checks import CheckConfig, run_check

    cap = synth_capture("cabinet", frames=20, width=128, height=96)
    asset = write_asset(gt_mesh_model(cap), tmp_path / "asset")
    res = {}
    for be in ("gl", "raycast"):
        c = CheckConfig(run_physics=False, run_cross_sim=False)
        c.replay.video = False
        c.replay.renderer = be
        res[be] = run_check(asset, cap, cfg=c)["replay"]
        assert res[be]["backend"] == be
    for name in ("door", "drawer"):
        a, b = res["gl"]["links"][name], res["raycast"]["links"][name]
        assert abs(a["iou_mean"] - b["iou_mean"]) <= 0.01
        assert abs(a["depth_median_err_m"] - b["depth_median_err_m"]) <= 1e-3
