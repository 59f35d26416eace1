"""The paper's constraints (Sec. 4.5): rendering, normal and motion losses."""

from __future__ import annotations

import torch

from video2sim.splat import ssim


def rend_loss(pred: torch.Tensor, gt: torch.Tensor, lambda_dssim: float = 0.2) -> torch.Tensor:
    """(1 - l) L1 + l D-SSIM between rendered and true images [H, W, 3] in [0, 1];
    D-SSIM = 1 - SSIM (2DGS)."""
    l1 = (pred - gt).abs().mean()
    d = 1.0 - ssim(pred.permute(2, 0, 1).contiguous(), gt.permute(2, 0, 1).contiguous())
    return (1 - lambda_dssim) * l1 + lambda_dssim * d


def normal_loss(rendered: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """mean over pixels with a target normal of 1 - |n_hat . n|: rendered [H, W, 3] (alpha-weighted
    normal sum, camera axes), target [H, W, 3] unit depth normals (0 = none)."""
    valid = target.abs().sum(-1) > 0
    if not bool(valid.any()):
        return rendered.sum() * 0.0
    n = rendered[valid]
    n = n / n.norm(dim=-1, keepdim=True).clamp_min(1e-6)
    return (1.0 - (n * target[valid]).sum(-1).abs()).mean()


def depth_loss(depth: torch.Tensor, alpha: torch.Tensor, observed: torch.Tensor, min_alpha: float = 0.5,
               trunc: float = 0.05) -> torch.Tensor:
    """mean over pixels with observed depth and rendered alpha > min_alpha of the relative
    error |depth / alpha - observed| / observed, each capped at ``trunc`` (a depth edge, a
    part where the static scene is rendered): depth [H, W] (sum of w z), alpha [H, W],
    observed [H, W] metres (0 = invalid)."""
    valid = (observed > 0) & (alpha > min_alpha)
    if not bool(valid.any()):
        return depth.sum() * 0.0
    z = depth[valid] / alpha[valid]
    return ((z - observed[valid]).abs() / observed[valid]).clamp_max(trunc).mean()


def motion_loss(R: torch.Tensor, t: torch.Tensor, PA: torch.Tensor, PB: torch.Tensor,
                trunc: float | None = None) -> torch.Tensor:
    """||Mat_{A->B} P_A - P_B|| / |P_A| for one part: R [3,3], t [3], corresponding points
    P_A, P_B [M, 3] (rows valid in both frames). ``trunc`` (metres): each point's distance is
    capped there, so that a track that went astray (a correspondence hundreds of mm off, as
    flow tracks of a door seen edge-on are) adds a constant, not a pull."""
    if len(PA) == 0:
        return R.sum() * 0.0
    d = (PA @ R.T + t - PB).norm(dim=-1)
    if trunc is not None:
        d = d.clamp_max(trunc)
    return d.mean()
