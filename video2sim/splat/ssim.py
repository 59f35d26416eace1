"""SSIM with the usual 11x11 Gaussian window (sigma 1.5, zero padding), as used by the
2DGS / 3DGS rendering loss ``(1 - l) L1 + l (1 - SSIM)``.

The five window averages are one separable blur of a stacked [5C, H, W] tensor; on
CPU it runs in the C++ extension (the PyTorch depthwise conv2d is ~10x slower here),
with the plain conv2d as the fallback and on other devices. Differentiable.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F


def gaussian_window(size: int = 11, sigma: float = 1.5, dtype=torch.float32) -> torch.Tensor:
    x = torch.arange(size, dtype=torch.float64) - size // 2
    g = torch.exp(-(x**2) / (2 * sigma**2))
    return (g / g.sum()).to(dtype)


def _blur_torch(x: torch.Tensor, k: torch.Tensor) -> torch.Tensor:  # x [C, H, W]
    c, r = x.shape[0], k.numel() // 2
    y = F.conv2d(x[None], k.view(1, 1, 1, -1).expand(c, 1, 1, -1), padding=(0, r), groups=c)
    return F.conv2d(y, k.view(1, 1, -1, 1).expand(c, 1, -1, 1), padding=(r, 0), groups=c)[0]


class _BlurCPU(torch.autograd.Function):
    @staticmethod
    def forward(ctx, x, k, nthreads):
        from ._cpp import load_extension

        ctx.k, ctx.nthreads = k, nthreads
        return load_extension().blur_separable(x.contiguous(), k, nthreads)

    @staticmethod
    def backward(ctx, g):
        from ._cpp import load_extension

        # a symmetric kernel with zero padding is self-adjoint
        return load_extension().blur_separable(g.contiguous(), ctx.k, ctx.nthreads), None, None


def blur(x: torch.Tensor, k: torch.Tensor, num_threads: int | None = None) -> torch.Tensor:
    """Separable 'same' blur of x [C, H, W] with the symmetric 1D kernel k [taps]."""
    k = k.to(dtype=x.dtype, device=x.device)
    if x.device.type == "cpu":
        from ._cpp import default_threads, load_extension

        if load_extension() is not None:
            return _BlurCPU.apply(x, k.contiguous(), num_threads or default_threads())
    return _blur_torch(x, k)


class _SSIMCPU(torch.autograd.Function):
    @staticmethod
    def forward(ctx, a, b, k, c1, c2, nthreads):
        from ._cpp import load_extension

        a, b = a.contiguous(), b.contiguous()
        mean, d = load_extension().ssim_forward(a, b, k, c1, c2, nthreads)
        ctx.save_for_backward(a, b, d, k)
        ctx.nthreads = nthreads
        return mean

    @staticmethod
    def backward(ctx, g):
        from ._cpp import load_extension

        a, b, d, k = ctx.saved_tensors
        ga = load_extension().ssim_backward(a, b, d, k, float(g), ctx.nthreads)
        return ga, None, None, None, None, None


def ssim(a: torch.Tensor, b: torch.Tensor, window: int = 11, sigma: float = 1.5,
         c1: float = 0.01**2, c2: float = 0.03**2, num_threads: int | None = None) -> torch.Tensor:
    """Mean SSIM of images a, b [C, H, W] (values in [0, 1]).

    On CPU with the C++ extension the whole SSIM is one fused op whose gradient flows to
    ``a`` only (``b`` is the target; a ``b`` that requires grad takes the torch path)."""
    k = gaussian_window(window, sigma, a.dtype)
    if a.device.type == "cpu" and not b.requires_grad:
        from ._cpp import default_threads, load_extension

        if load_extension() is not None:
            return _SSIMCPU.apply(a, b.to(a.dtype), k, c1, c2, num_threads or default_threads())
    return ssim_torch(a, b, window, sigma, c1, c2, num_threads)


def ssim_torch(a, b, window: int = 11, sigma: float = 1.5, c1: float = 0.01**2, c2: float = 0.03**2,
               num_threads: int | None = None) -> torch.Tensor:
    """Reference SSIM from torch ops (the blur may still use the C++ kernel)."""
    k = gaussian_window(window, sigma, a.dtype)
    c = a.shape[0]
    stats = blur(torch.cat([a, b, a * a, b * b, a * b], dim=0), k, num_threads)
    mu_a, mu_b, eaa, ebb, eab = stats.split(c, dim=0)
    saa, sbb, sab = eaa - mu_a * mu_a, ebb - mu_b * mu_b, eab - mu_a * mu_b
    s = ((2 * mu_a * mu_b + c1) * (2 * sab + c2)) / ((mu_a * mu_a + mu_b * mu_b + c1) * (saa + sbb + c2))
    return s.mean()
