"""The C++ CPU kernel against the pure-PyTorch reference (forward and backward)."""

import math
import warnings

import pytest
import torch

from video2sim.splat import _cpp, cpp_available, render
from video2sim.splat.reference import quat_to_rotmat
from video2sim.splat.testing import random_volume_scene, surface_scene

pytestmark = pytest.mark.skipif(not cpp_available(), reason="no C++ compiler")

OUTPUTS = ("rgb", "alpha", "depth", "normal", "distortion", "median_depth")
PARAMS = ("means", "quats", "scales", "opacities", "colors", "viewmat")


def run(backend, scene, w, h, bg, seed=1, sh_degree=None):
    params = [t.detach().clone().requires_grad_(True) for t in scene[:6]]
    out = render(*params, scene[6], w, h, backend=backend, background=bg, sh_degree=sh_degree)
    g = torch.Generator().manual_seed(seed)
    loss = sum((out[k] * torch.randn(out[k].shape, generator=g, dtype=out[k].dtype)).sum() for k in OUTPUTS)
    loss.backward()
    return {k: v.detach() for k, v in out.items()}, {k: p.grad for k, p in zip(PARAMS, params)}


def rel_err(a, b):
    return ((a - b).norm() / b.norm().clamp_min(1e-30)).item()


@pytest.mark.parametrize("make", [random_volume_scene, surface_scene])
def test_cpp_matches_reference_float64(make):
    w, h = 40, 36  # partial edge tiles in both directions
    scene = make(400, w, h, seed=3, dtype=torch.float64)
    bg = torch.tensor([0.2, 0.1, 0.4], dtype=torch.float64)
    out_c, grad_c = run("cpp", scene, w, h, bg)
    out_r, grad_r = run("torch", scene, w, h, bg)
    for k in OUTPUTS:  # same math, same order of operations: round-off only
        torch.testing.assert_close(out_c[k], out_r[k], rtol=1e-9, atol=1e-9, msg=k)
    for k in PARAMS:
        assert rel_err(grad_c[k], grad_r[k]) < 1e-8, k
        assert grad_r[k].abs().max() > 0, k  # the check is not vacuous


def test_cpp_matches_reference_float32_random_scene():
    w, h = 64, 48
    scene = random_volume_scene(1500, w, h, seed=5)
    bg = torch.tensor([0.0, 0.5, 1.0])
    out_c, grad_c = run("cpp", scene, w, h, bg)
    out_r, grad_r = run("torch", scene, w, h, bg)
    for k in ("rgb", "alpha", "normal"):
        torch.testing.assert_close(out_c[k], out_r[k], rtol=0, atol=1e-4, msg=k)
    # depths of grazing surfels are ill-conditioned in float32 (both backends are equally
    # far from float64 there): bound the worst pixel loosely and the 99.9th percentile tightly
    for k in ("depth", "distortion", "median_depth"):
        err = (out_c[k] - out_r[k]).abs()
        assert err.max().item() < 2e-2, k
        assert err.flatten().quantile(0.999).item() < 1e-3, k
    for k in PARAMS:
        assert rel_err(grad_c[k], grad_r[k]) < 2e-2, (k, rel_err(grad_c[k], grad_r[k]))


def test_sh_degree_1_gradients_match():
    w, h = 48, 32
    means, quats, scales, opac, _, V, K = surface_scene(600, w, h, seed=2, dtype=torch.float64)
    g = torch.Generator().manual_seed(0)
    sh = 0.3 * torch.randn(600, 4, 3, generator=g, dtype=torch.float64)
    scene = (means, quats, scales, opac, sh, V, K)
    out_c, grad_c = run("cpp", scene, w, h, None, sh_degree=1)
    out_r, grad_r = run("torch", scene, w, h, None, sh_degree=1)
    torch.testing.assert_close(out_c["rgb"], out_r["rgb"], rtol=1e-9, atol=1e-9)
    assert grad_c["colors"].shape == (600, 4, 3)
    for k in ("means", "colors"):
        assert rel_err(grad_c[k], grad_r[k]) < 1e-8, k
    assert grad_r["colors"][:, 1:].abs().max() > 0  # view-dependent terms get gradients


def axis_angle_to_matrix(w):
    theta = w.norm()
    k = w / theta
    Kx = torch.zeros(3, 3, dtype=w.dtype)
    Kx[0, 1], Kx[0, 2], Kx[1, 2] = -k[2], k[1], -k[0]
    Kx = Kx - Kx.T
    return torch.eye(3, dtype=w.dtype) + torch.sin(theta) * Kx + (1 - torch.cos(theta)) * (Kx @ Kx)


def matrix_to_quat(R):  # batch-free, for a rotation away from 180 degrees
    w = torch.sqrt(1 + R[0, 0] + R[1, 1] + R[2, 2]) / 2
    return torch.stack([w, (R[2, 1] - R[1, 2]) / (4 * w), (R[0, 2] - R[2, 0]) / (4 * w), (R[1, 0] - R[0, 1]) / (4 * w)])


def quat_mul(a, b):
    w1, x1, y1, z1 = a.unbind(-1)
    w2, x2, y2, z2 = b.unbind(-1)
    return torch.stack([w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2, w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
                        w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2, w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2], -1)


def test_gradients_flow_through_a_rigid_part_motion():
    """Callers move a part with torch ops (rotation about an axis + translation) applied
    to means and quats; d loss / d (axis-angle, translation) must agree between backends."""
    w, h = 48, 40
    means, quats, scales, opac, colors, V, K = surface_scene(500, w, h, seed=4, dtype=torch.float64)
    part = torch.arange(500) % 3 == 0
    pivot = torch.tensor([0.0, 0.2, 2.0], dtype=torch.float64)
    grads = {}
    for backend in ("cpp", "torch"):
        omega = torch.tensor([0.05, -0.1, 0.08], dtype=torch.float64, requires_grad=True)
        trans = torch.tensor([0.02, 0.0, -0.03], dtype=torch.float64, requires_grad=True)
        R = axis_angle_to_matrix(omega)
        moved = (means - pivot) @ R.T + pivot + trans
        m = torch.where(part[:, None], moved, means)
        q = torch.where(part[:, None], quat_mul(matrix_to_quat(R).expand(500, 4), quats), quats)
        out = render(m, q, scales, opac, colors, V, K, w, h, backend=backend)
        loss = out["rgb"].square().sum() + out["depth"].sum() + out["normal"][..., 2].sum()
        loss.backward()
        grads[backend] = (omega.grad.clone(), trans.grad.clone())
    # sanity of the helper: the quaternion of R rotates like R
    torch.testing.assert_close(quat_to_rotmat(matrix_to_quat(axis_angle_to_matrix(torch.tensor(
        [0.3, 0.2, -0.1], dtype=torch.float64)))[None])[0], axis_angle_to_matrix(torch.tensor(
            [0.3, 0.2, -0.1], dtype=torch.float64)), atol=1e-12, rtol=0)
    for i in range(2):
        assert grads["torch"][i].abs().max() > 0
        torch.testing.assert_close(grads["cpp"][i], grads["torch"][i], rtol=1e-7, atol=1e-9)


def test_threads_do_not_change_the_result():
    w, h = 96, 64
    scene = surface_scene(3000, w, h, seed=7)
    params = [t.clone().requires_grad_(True) for t in scene[:6]]
    res = []
    for nt in (1, 3):
        for p in params:
            p.grad = None
        out = render(*params, scene[6], w, h, backend="cpp", num_threads=nt)
        (out["rgb"].sum() + out["depth"].sum()).backward()
        res.append((out["rgb"].detach().clone(), [p.grad.clone() for p in params]))
    torch.testing.assert_close(res[0][0], res[1][0], rtol=0, atol=0)  # per-tile work: bitwise equal
    for a, b in zip(res[0][1], res[1][1]):
        assert rel_err(a, b) < 1e-5  # per-thread partial sums are added in another order


def test_a_backward_is_repeatable_run_to_run():
    """Same inputs, same thread count (3): the gradients are bitwise equal over 6 runs. Each
    thread sums its tiles' gradients into its own buffer; handed out by an atomic counter, the
    tiles went to whichever thread was free, the sums' order changed from run to run, and a
    1000-iteration optimisation with identical inputs ended 0.07 vs 0.32 deg apart on a drawer."""
    w, h = 96, 64
    scene = surface_scene(3000, w, h, seed=7)
    params = [t.clone().requires_grad_(True) for t in scene[:6]]
    grads = []
    for _ in range(6):
        for p in params:
            p.grad = None
        out = render(*params, scene[6], w, h, backend="cpp", num_threads=3)
        (out["rgb"].sum() + out["depth"].sum() + out["normal"].sum()).backward()
        grads.append([p.grad.clone() for p in params])
    for g in grads[1:]:
        for a, b in zip(grads[0], g):
            torch.testing.assert_close(a, b, rtol=0, atol=0)


def test_fallback_without_compiler_warns_once_and_uses_reference(monkeypatch):
    monkeypatch.setattr(_cpp, "_ext", None)
    monkeypatch.setattr(_cpp, "_tried", False)
    monkeypatch.setattr(_cpp, "_compiler_available", lambda: False)
    scene = surface_scene(200, 32, 32, seed=1)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        a = render(*scene, 32, 32)  # backend "auto"
        b = render(*scene, 32, 32)
    assert sum(issubclass(c.category, RuntimeWarning) for c in caught) == 1
    ref = render(*scene, 32, 32, backend="torch")
    torch.testing.assert_close(a["rgb"], ref["rgb"], rtol=0, atol=0)
    torch.testing.assert_close(b["depth"], ref["depth"], rtol=0, atol=0)
    with pytest.raises(RuntimeError):
        render(*scene, 32, 32, backend="cpp")
    assert math.isfinite(float(a["rgb"].sum()))


def test_a_killed_builds_stale_lock_is_cleared_and_a_live_one_kept(tmp_path):
    """torch's build lock outlives a build killed mid-way; every later load then waits on it forever."""
    import os
    import time

    lock = tmp_path / "lock"
    lock.touch()
    _cpp._clear_stale_lock(tmp_path)  # a build in progress (fresh lock): left alone
    assert lock.exists()
    old = time.time() - _cpp.STALE_LOCK_S - 5
    os.utime(lock, (old, old))
    with pytest.warns(RuntimeWarning, match="stale build lock"):
        _cpp._clear_stale_lock(tmp_path)
    assert not lock.exists()
    _cpp._clear_stale_lock(tmp_path)  # no lock: nothing to do
