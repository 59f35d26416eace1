"""CUDA backend: gsplat's 2DGS rasteriser behind video2sim's ``render`` conventions.

Written against gsplat's documented ``gsplat.rasterization_2dgs`` (v1.x):

    render_colors, render_alphas, render_normals, surf_normals, render_distort,
    render_median, meta = rasterization_2dgs(means [N,3], quats [N,4] (wxyz),
        scales [N,3], opacities [N], colors [N,D], viewmats [C,4,4], Ks [C,3,3],
        width, height, near_plane=..., render_mode="RGB+D", distloss=True, ...)

with colors [C, H, W, D(+1 depth channel)], alphas [C, H, W, 1], normals [C, H, W, 3]
in camera axes, distort [C, H, W, 1], median [C, H, W, 1]. It was not run on a GPU
here (this project's machine has none); tests/test_splat_cuda.py checks it against the
reference wherever CUDA and gsplat exist.

Known differences from the reference (documented, tolerated by that test): gsplat
clamps alpha at 0.999 (not 0.99), uses the splat *centre* depth for the depth channel,
the distortion and the median depth (the reference uses the ray-splat hit depth), and
culls with a fixed 3-sigma radius. Colours are evaluated by video2sim (sh.py) and
passed post-activation, so the SH convention is identical.
"""

from __future__ import annotations

import torch


def render_gsplat(means, quats, scales, opacities, colors, viewmat, K, width, height, background, near):
    """Same inputs/outputs as ``render`` (colors already [N, 3] rgb); CUDA tensors."""
    try:
        from gsplat import rasterization_2dgs
    except ImportError as exc:  # optional dependency, CUDA only
        raise RuntimeError("backend='cuda' needs gsplat (pip install gsplat) and a CUDA device") from exc
    if not means.is_cuda:
        raise ValueError("backend='cuda' needs CUDA tensors")
    n = means.shape[0]
    scales3 = torch.cat([scales, torch.zeros(n, 1, dtype=scales.dtype, device=scales.device)], dim=-1)
    colors_, alphas, normals, _surf, distort, median, _meta = rasterization_2dgs(
        means=means,
        quats=quats,
        scales=scales3,
        opacities=opacities,
        colors=colors,
        viewmats=viewmat[None],
        Ks=K[None],
        width=width,
        height=height,
        near_plane=near,
        render_mode="RGB+D",
        distloss=True,
        backgrounds=None,
        packed=False,
    )
    colors_, alphas, normals = colors_[0], alphas[0, ..., 0], normals[0]
    rgb = colors_[..., :3] + (1.0 - alphas)[..., None] * background  # gsplat: T_final = 1 - alpha
    return {
        "rgb": rgb,
        "alpha": alphas,
        "depth": colors_[..., 3],
        "normal": normals,
        "distortion": distort[0, ..., 0],
        "median_depth": median[0, ..., 0],
    }
