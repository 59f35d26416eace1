"""Fused C++ SSIM (rendering loss helper) against the torch formula."""

import pytest
import torch
import torch.nn.functional as F

from video2sim.splat import cpp_available
from video2sim.splat.ssim import _blur_torch, blur, gaussian_window, ssim, ssim_torch

pytestmark = pytest.mark.skipif(not cpp_available(), reason="no C++ compiler")


def test_blur_matches_conv2d():
    x = torch.rand(7, 30, 41, dtype=torch.float64)
    k = gaussian_window(dtype=torch.float64)
    torch.testing.assert_close(blur(x, k), _blur_torch(x, k), rtol=0, atol=1e-14)


def test_fused_ssim_value_and_gradient():
    g = torch.Generator().manual_seed(0)
    a = torch.rand(3, 33, 47, generator=g, dtype=torch.float64, requires_grad=True)
    b = (a.detach() + 0.1 * torch.randn(3, 33, 47, generator=g, dtype=torch.float64)).clamp(0, 1)
    s_fused, s_ref = ssim(a, b), ssim_torch(a, b)
    assert 0.2 < s_ref.item() < 0.99  # a non-trivial pair
    assert abs(s_fused.item() - s_ref.item()) < 1e-12
    g_fused = torch.autograd.grad(s_fused, a)[0]
    g_ref = torch.autograd.grad(s_ref, a)[0]
    torch.testing.assert_close(g_fused, g_ref, rtol=1e-9, atol=1e-15)
    small = a.detach()[:2, :10, :13].clone().requires_grad_(True)
    assert torch.autograd.gradcheck(lambda x: ssim(x, b[:2, :10, :13]), [small], eps=1e-6, atol=1e-7)
    # identical images: SSIM 1
    assert ssim(b, b).item() == pytest.approx(1.0, abs=1e-12)
    # the 3DGS 11x11 window convention: same value as a direct 2D conv with the outer product
    k = gaussian_window(dtype=torch.float64)
    w2 = (k[:, None] * k[None, :]).expand(3, 1, 11, 11)
    mu = F.conv2d(a.detach()[None], w2, padding=5, groups=3)[0]
    torch.testing.assert_close(blur(a.detach(), k), mu, rtol=0, atol=1e-14)
