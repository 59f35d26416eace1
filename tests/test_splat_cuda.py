"""gsplat (CUDA) backend against the reference; runs only where CUDA and gsplat exist."""

import importlib.util

import pytest
import torch

from video2sim.splat import render
from video2sim.splat.testing import surface_scene

pytestmark = pytest.mark.skipif(
    not torch.cuda.is_available() or importlib.util.find_spec("gsplat") is None,
    reason="needs CUDA and gsplat",
)


def test_gsplat_backend_matches_reference():
    w, h = 64, 48
    scene = surface_scene(3000, w, h, seed=1, dtype=torch.float32)
    means, quats, scales, opac, colors, V, K = scene
    opac = opac.clamp(max=0.98)  # gsplat clamps alpha at 0.999, the reference at 0.99
    ref = render(means, quats, scales, opac, colors, V, K, w, h, backend="torch")
    params = [t.cuda().requires_grad_(True) for t in (means, quats, scales, opac, colors)]
    out = render(*params, V.cuda(), K.cuda(), w, h, backend="cuda")
    for k in ("rgb", "alpha", "normal"):
        err = (out[k].detach().cpu() - ref[k]).abs()
        assert err.mean().item() < 1e-2, (k, err.mean().item())
        assert err.flatten().quantile(0.99).item() < 5e-2, k
    # gsplat uses the centre depth of each surfel, the reference the ray hit depth:
    # they differ by at most ~ surfel size x slope (a few mm here)
    a = ref["alpha"].clamp_min(1e-3)
    d_err = (out["depth"].detach().cpu() / out["alpha"].detach().cpu().clamp_min(1e-3) - ref["depth"] / a).abs()
    assert d_err[ref["alpha"] > 0.9].median().item() < 1e-2
    (out["rgb"].sum() + out["depth"].sum()).backward()
    for p in params:
        assert p.grad is not None and torch.isfinite(p.grad).all()
