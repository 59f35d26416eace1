"""Public entry point of the 2DGS rasteriser: one stateless, differentiable function."""

from __future__ import annotations

import torch

from .reference import CHANNELS, render_reference
from .sh import sh_to_rgb

BACKENDS = ("auto", "cpp", "torch", "cuda")


def _as_colors(colors, sh_degree, means, viewmat):
    if sh_degree is None:
        if colors.dim() != 2 or colors.shape[-1] != 3:
            raise ValueError(f"colors must be [N, 3] when sh_degree is None, got {tuple(colors.shape)}")
        return colors
    if colors.dim() != 3 or colors.shape[-1] != 3:
        raise ValueError(f"SH colors must be [N, K, 3], got {tuple(colors.shape)}")
    return sh_to_rgb(sh_degree, colors, means, viewmat)


def _split(img: torch.Tensor) -> dict:
    """[10, H, W] (CHANNELS order) -> the output dict (views, no copies)."""
    c = {name: i for i, name in enumerate(CHANNELS)}
    return {
        "rgb": img[0:3].permute(1, 2, 0),  # [H, W, 3]
        "alpha": img[c["alpha"]],  # [H, W]
        "depth": img[c["depth"]],  # [H, W]  sum of w z (divide by alpha for expected depth)
        "normal": img[c["nx"] : c["nz"] + 1].permute(1, 2, 0),  # [H, W, 3] camera axes
        "distortion": img[c["distortion"]],  # [H, W]
        "median_depth": img[c["median_depth"]],  # [H, W]
    }


def render(
    means: torch.Tensor,  # [N, 3] world
    quats: torch.Tensor,  # [N, 4] (w, x, y, z), need not be unit
    scales: torch.Tensor,  # [N, 2] (or [N, 3]; the third is ignored), metres
    opacities: torch.Tensor,  # [N] in (0, 1) (post-sigmoid)
    colors: torch.Tensor,  # [N, 3] rgb, or [N, K, 3] SH coefficients with sh_degree set
    viewmat: torch.Tensor,  # [4, 4] world-to-camera, OpenCV axes
    K: torch.Tensor,  # [3, 3] intrinsics, pixel centres at +0.5
    width: int,
    height: int,
    *,
    sh_degree: int | None = None,
    background: torch.Tensor | None = None,  # [3], default black
    near: float = 0.01,
    backend: str = "auto",
    num_threads: int | None = None,
) -> dict:
    """Render 2D Gaussian surfels seen by one pinhole camera.

    Returns a dict of tensors: ``rgb`` [H, W, 3], ``alpha`` [H, W], ``depth`` [H, W]
    (sum of w z of the ray-splat hit depths; ``depth / alpha`` is the expected depth),
    ``normal`` [H, W, 3] (sum of w n, camera axes, facing the camera), ``distortion``
    [H, W] and ``median_depth`` [H, W]. Everything is differentiable w.r.t. means, quats,
    scales, opacities, colors (or SH coefficients) and viewmat, so callers may compute
    means/quats with torch ops (e.g. a per-part rigid motion) and get gradients back.
    SH colour follows gsplat: ``max(0, SH(dir) + 0.5)``.

    backend: "cpp" (C++ CPU kernel), "torch" (pure-PyTorch reference, slow), "cuda"
    (gsplat, tensors on a CUDA device), "auto" = cuda for CUDA tensors, else cpp when it
    builds, else torch (with one warning). See reference.py for the exact math.
    """
    if backend not in BACKENDS:
        raise ValueError(f"backend must be one of {BACKENDS}, got {backend!r}")
    if scales.shape[-1] == 3:
        scales = scales[:, :2]
    width, height = int(width), int(height)
    dtype, device = means.dtype, means.device
    K = K.to(dtype=dtype, device=device)
    viewmat = viewmat.to(dtype=dtype, device=device)
    if background is None:
        background = torch.zeros(3, dtype=dtype, device=device)
    background = background.to(dtype=dtype, device=device)

    if backend == "auto":
        if device.type == "cuda":
            backend = "cuda"
        else:
            from ._cpp import load_extension

            backend = "cpp" if load_extension() is not None else "torch"
    if backend == "cuda":
        from ._cuda import render_gsplat

        rgb = _as_colors(colors, sh_degree, means, viewmat)
        return render_gsplat(means, quats, scales, opacities, rgb, viewmat, K, width, height, background, near)
    if device.type != "cpu":
        raise ValueError(f"backend {backend!r} needs CPU tensors, got {device}")
    rgb = _as_colors(colors, sh_degree, means, viewmat)
    if backend == "cpp":
        from ._cpp import default_threads, load_extension, rasterize_cpu

        if load_extension() is None:
            raise RuntimeError("the C++ rasteriser is not available (see the warning above); use backend='torch'")
        img = rasterize_cpu(
            means, quats, scales, opacities, rgb, viewmat, K, width, height, background, near,
            num_threads or default_threads(),
        )
    else:
        img = render_reference(means, quats, scales, opacities, rgb, viewmat, K, width, height, background, near)
    return _split(img)
