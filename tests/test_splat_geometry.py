"""Rendering checks against known geometry and gradcheck of the pure-PyTorch reference
(and of the C++ kernel, which supports float64)."""

import math

import pytest
import torch

from video2sim.splat import cpp_available, render
from video2sim.splat.testing import intrinsics, quat_from_normal

BACKENDS = ["torch", pytest.param("cpp", marks=pytest.mark.skipif(not cpp_available(), reason="no C++ compiler"))]


def single_surfel(z=2.0, sigma=0.05, opacity=0.8, dtype=torch.float64):
    W, H = 32, 24
    K = intrinsics(W, H, fov_x_deg=50.0, dtype=dtype)
    # centre on the ray of pixel (row 12, col 16), i.e. continuous (16.5, 12.5)
    x = (16.5 - K[0, 2]) / K[0, 0] * z
    y = (12.5 - K[1, 2]) / K[1, 1] * z
    means = torch.tensor([[x, y, z]], dtype=dtype)
    quats = torch.tensor([[1.0, 0.0, 0.0, 0.0]], dtype=dtype)  # normal +z: faces away, gets flipped
    scales = torch.full((1, 2), sigma, dtype=dtype)
    opac = torch.tensor([opacity], dtype=dtype)
    colors = torch.tensor([[0.2, 0.5, 0.9]], dtype=dtype)
    return means, quats, scales, opac, colors, torch.eye(4, dtype=dtype), K, W, H


@pytest.mark.parametrize("backend", BACKENDS)
def test_single_surfel_depth_normal_and_falloff(backend):
    z, sigma, o = 2.0, 0.05, 0.8
    means, quats, scales, opac, colors, V, K, W, H = single_surfel(z, sigma, o)
    out = render(means, quats, scales, opac, colors, V, K, W, H, backend=backend)
    a = out["alpha"]
    # at the centre pixel: G = 1, alpha = o, depth = z, normal faces the camera (-z)
    assert a[12, 16].item() == pytest.approx(o, abs=1e-6)
    assert (out["depth"][12, 16] / a[12, 16]).item() == pytest.approx(z, abs=1e-9)
    assert out["median_depth"][12, 16].item() == pytest.approx(z, abs=1e-9)
    n = out["normal"][12, 16] / a[12, 16]
    torch.testing.assert_close(n, torch.tensor([0.0, 0.0, -1.0], dtype=n.dtype), atol=1e-9, rtol=0)
    torch.testing.assert_close(out["rgb"][12, 16], o * colors[0], atol=1e-6, rtol=0)
    # 2 px to the right: plane hit at u = 2 z / (fx sigma), alpha = o exp(-u^2 / 2)
    # (the low-pass filter term 2 * 2^2 = 8 px^2 is larger than u^2 here)
    u = 2.0 * z / (K[0, 0].item() * sigma)
    assert u * u < 8.0
    assert a[12, 18].item() == pytest.approx(o * math.exp(-0.5 * u * u), abs=1e-6)
    # a fronto-parallel surfel has the same depth everywhere it covers
    cover = a > 1e-3
    torch.testing.assert_close((out["depth"][cover] / a[cover]), torch.full_like(a[cover], z), atol=1e-9, rtol=0)
    assert out["distortion"].abs().max().item() < 1e-12  # one layer: no distortion


def plane_scene(dtype=torch.float64, n_side=90):
    """A tilted plane of opaque surfels 1.5-2.5 m in front of the camera."""
    W, H = 64, 48
    K = intrinsics(W, H, fov_x_deg=60.0, dtype=dtype)
    normal = torch.tensor([0.3, -0.2, -1.0], dtype=dtype)
    normal = normal / normal.norm()
    p0 = torch.tensor([0.0, 0.0, 2.0], dtype=dtype)
    # an orthonormal basis of the plane
    e1 = torch.linalg.cross(normal, torch.tensor([0.0, 1.0, 0.0], dtype=dtype))
    e1 = e1 / e1.norm()
    e2 = torch.linalg.cross(normal, e1)
    s = torch.linspace(-2.2, 2.2, n_side, dtype=dtype)
    a, b = torch.meshgrid(s, s, indexing="ij")
    means = p0 + a.reshape(-1, 1) * e1 + b.reshape(-1, 1) * e2
    n = means.shape[0]
    spacing = 4.4 / (n_side - 1)
    g = torch.Generator().manual_seed(0)
    quats = quat_from_normal(normal.expand(n, 3).clone(), torch.rand(n, generator=g, dtype=dtype) * 6.28)
    scales = torch.full((n, 2), 0.9 * spacing, dtype=dtype)
    opac = torch.full((n,), 0.95, dtype=dtype)
    colors = torch.rand(n, 3, generator=g, dtype=dtype)
    return means, quats, scales, opac, colors, torch.eye(4, dtype=dtype), K, W, H, normal, p0


@pytest.mark.parametrize("backend", BACKENDS)
def test_plane_renders_its_depth_within_1mm(backend):
    means, quats, scales, opac, colors, V, K, W, H, normal, p0 = plane_scene(torch.float32)
    out = render(means, quats, scales, opac, colors, V, K, W, H, backend=backend)
    v, u = torch.meshgrid(torch.arange(H) + 0.5, torch.arange(W) + 0.5, indexing="ij")
    ray = torch.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], torch.ones_like(u)], -1)
    z_true = (normal @ p0) / (ray @ normal)  # z-depth of the plane along each pixel's ray
    a = out["alpha"]
    assert a.min().item() > 0.99  # the plane covers the whole image
    err_expected = (out["depth"] / a - z_true).abs().max().item()
    err_median = (out["median_depth"] - z_true).abs().max().item()
    assert err_expected < 1e-3, err_expected
    assert err_median < 1e-3, err_median
    n = out["normal"] / a[..., None]
    facing = normal if float(normal @ p0) < 0 else -normal  # rendered normals face the camera
    assert (n - facing).abs().max().item() < 1e-4


def tiny_scene(dtype=torch.float64, seed=0):
    g = torch.Generator().manual_seed(seed)
    W, H = 20, 18  # two tiles wide: exercises tile borders
    K = intrinsics(W, H, fov_x_deg=60.0, dtype=dtype)
    means = torch.tensor([[0.05, 0.02, 1.0], [-0.08, -0.04, 1.2], [0.02, 0.06, 1.4]], dtype=dtype)
    quats = torch.randn(3, 4, generator=g, dtype=dtype)
    scales = torch.tensor([[0.06, 0.04], [0.05, 0.08], [0.09, 0.07]], dtype=dtype)
    opac = torch.tensor([0.7, 0.6, 0.9], dtype=dtype)
    colors = torch.rand(3, 3, generator=g, dtype=dtype)
    V = torch.eye(4, dtype=dtype)
    ang = 0.1
    V[:3, :3] = torch.tensor([[math.cos(ang), 0, math.sin(ang)], [0, 1, 0], [-math.sin(ang), 0, math.cos(ang)]])
    V[:3, 3] = torch.tensor([0.01, -0.02, 0.05])
    return means, quats, scales, opac, colors, V, K, W, H


@pytest.mark.parametrize("backend", BACKENDS)
def test_gradcheck_float64(backend):
    means, quats, scales, opac, colors, V, K, W, H = tiny_scene()
    g = torch.Generator().manual_seed(1)
    weights = {k: torch.randn(s, generator=g, dtype=torch.float64) for k, s in
               [("rgb", (H, W, 3)), ("alpha", (H, W)), ("depth", (H, W)), ("normal", (H, W, 3)),
                ("distortion", (H, W)), ("median_depth", (H, W))]}

    def f(means, quats, scales, opac, colors, V):
        out = render(means, quats, scales, opac, colors, V, K, W, H, backend=backend,
                     background=torch.tensor([0.1, 0.3, 0.2], dtype=torch.float64))
        return sum((out[k] * w).sum() for k, w in weights.items())

    inputs = [t.clone().requires_grad_(True) for t in (means, quats, scales, opac, colors, V)]
    # a smooth function except at measure-zero kinks (min, clamps, culling thresholds)
    assert torch.autograd.gradcheck(f, inputs, eps=1e-6, atol=1e-5, rtol=1e-4)
