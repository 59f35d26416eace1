"""Synthetic surfel scenes for the splat tests and benchmarks (no assets needed)."""

from __future__ import annotations

import math

import torch


def intrinsics(width: int, height: int, fov_x_deg: float = 60.0, dtype=torch.float32) -> torch.Tensor:
    """K [3, 3] with a centred principal point (cx = W / 2, pixel centres at +0.5)."""
    fx = 0.5 * width / math.tan(math.radians(fov_x_deg) / 2)
    return torch.tensor([[fx, 0.0, width / 2], [0.0, fx, height / 2], [0.0, 0.0, 1.0]], dtype=dtype)


def quat_from_normal(normal: torch.Tensor, spin: torch.Tensor) -> torch.Tensor:
    """Unit quaternions [N, 4] (w, x, y, z) whose rotation takes +z to ``normal`` [N, 3]
    (unit) after a spin of ``spin`` [N] radians about +z."""
    z = torch.tensor([0.0, 0.0, 1.0], dtype=normal.dtype).expand_as(normal)
    axis = torch.linalg.cross(z, normal)
    s = axis.norm(dim=-1, keepdim=True)
    c = (normal * z).sum(-1, keepdim=True)
    angle = torch.atan2(s, c)
    axis = torch.where(s > 1e-8, axis / s.clamp_min(1e-12), torch.tensor([1.0, 0.0, 0.0], dtype=normal.dtype))
    q_align = torch.cat([torch.cos(angle / 2), axis * torch.sin(angle / 2)], dim=-1)
    q_spin = torch.stack([torch.cos(spin / 2), 0 * spin, 0 * spin, torch.sin(spin / 2)], dim=-1)
    w1, x1, y1, z1 = q_align.unbind(-1)
    w2, x2, y2, z2 = q_spin.unbind(-1)
    return torch.stack(
        [
            w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2,
            w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
            w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2,
            w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2,
        ],
        dim=-1,
    )


def random_volume_scene(n: int, width: int, height: int, seed: int = 0, dtype=torch.float32):
    """Randomly oriented surfels filling the view frustum between 1.5 and 3.5 m (a
    stress test: many overlapping layers). Returns means, quats, scales [N, 2],
    opacities, colors [N, 3], viewmat (identity), K."""
    g = torch.Generator().manual_seed(seed)
    K = intrinsics(width, height, dtype=torch.float64)
    fx = float(K[0, 0])
    z = 1.5 + 2.0 * torch.rand(n, generator=g, dtype=torch.float64)
    x = (torch.rand(n, generator=g, dtype=torch.float64) - 0.5) * z * width / fx * 1.1
    y = (torch.rand(n, generator=g, dtype=torch.float64) - 0.5) * z * height / fx * 1.1
    means = torch.stack([x, y, z], -1)
    quats = torch.randn(n, 4, generator=g, dtype=torch.float64)
    s0 = math.sqrt((width / fx * 2.5) * (height / fx * 2.5) / n)
    scales = s0 * torch.exp(0.5 * torch.randn(n, 2, generator=g, dtype=torch.float64))
    opac = 0.1 + 0.89 * torch.rand(n, generator=g, dtype=torch.float64)
    colors = torch.rand(n, 3, generator=g, dtype=torch.float64)
    out = (means, quats, scales, opac, colors, torch.eye(4, dtype=torch.float64), K)
    return tuple(t.to(dtype) for t in out)


def _look_at_viewmat(eye, target, up=(0.0, -1.0, 0.0)) -> torch.Tensor:
    eye, target, up = (torch.tensor(v, dtype=torch.float64) for v in (eye, target, up))
    zc = target - eye
    zc = zc / zc.norm()
    xc = torch.linalg.cross(zc, up)
    xc = xc / xc.norm()
    yc = torch.linalg.cross(zc, xc)
    R = torch.stack([xc, yc, zc])  # rows: camera axes in world
    V = torch.eye(4, dtype=torch.float64)
    V[:3, :3] = R
    V[:3, 3] = -R @ eye
    return V


def surface_scene(n: int, width: int, height: int, seed: int = 0, dtype=torch.float32, jitter: float = 0.01):
    """A room corner with a cabinet, covered by ``n`` surfels sampled where camera rays
    hit the surfaces (like an initialisation from a depth map): back wall, floor, left
    wall and the cabinet's front and side, scales from the local sample spacing,
    normals along the surfaces, opacities in [0.3, 1], random colours, ``jitter``
    metres of noise along the normal. The camera looks slightly down and sideways.
    Returns means, quats, scales [N, 2], opacities, colors [N, 3], viewmat, K."""
    g = torch.Generator().manual_seed(seed)
    f64 = torch.float64
    K = intrinsics(width, height, dtype=f64)
    V = _look_at_viewmat((0.3, -0.4, -0.2), (0.0, 0.1, 2.5))
    R, t = V[:3, :3], V[:3, 3]
    cam = -R.T @ t
    # planes: (point, normal, in-bounds test)
    planes = [
        ((0.0, 0.0, 3.0), (0.0, 0.0, -1.0), lambda p: torch.ones_like(p[:, 0], dtype=torch.bool)),  # back wall
        ((0.0, 0.8, 0.0), (0.0, -1.0, 0.0), lambda p: torch.ones_like(p[:, 0], dtype=torch.bool)),  # floor (y down)
        ((-1.3, 0.0, 0.0), (1.0, 0.0, 0.0), lambda p: torch.ones_like(p[:, 0], dtype=torch.bool)),  # left wall
        ((0.0, 0.0, 1.8), (0.0, 0.0, -1.0),  # cabinet front
         lambda p: (p[:, 0].abs() < 0.45) & (p[:, 1] > -0.2) & (p[:, 1] < 0.8)),
        ((0.45, 0.0, 0.0), (1.0, 0.0, 0.0),  # cabinet side
         lambda p: (p[:, 2] > 1.8) & (p[:, 2] < 2.4) & (p[:, 1] > -0.2) & (p[:, 1] < 0.8)),
        ((0.0, -0.2, 0.0), (0.0, -1.0, 0.0),  # cabinet top
         lambda p: (p[:, 0].abs() < 0.45) & (p[:, 2] > 1.8) & (p[:, 2] < 2.4)),
    ]
    px = torch.rand(n, generator=g, dtype=f64) * width
    py = torch.rand(n, generator=g, dtype=f64) * height
    rays_c = torch.stack([(px - K[0, 2]) / K[0, 0], (py - K[1, 2]) / K[1, 1], torch.ones_like(px)], -1)
    rays = rays_c @ R  # world directions (R^T applied to each row)
    best = torch.full((n,), float("inf"), dtype=f64)
    normal = torch.zeros(n, 3, dtype=f64)
    for q, nrm, inside in planes:
        q, nrm = torch.tensor(q, dtype=f64), torch.tensor(nrm, dtype=f64)
        denom = rays @ nrm
        lam = ((q - cam) @ nrm) / denom.where(denom.abs() > 1e-9, torch.full_like(denom, 1e-9))
        p = cam + lam[:, None] * rays
        ok = (lam > 0.05) & inside(p) & (lam < best)
        best = torch.where(ok, lam, best)
        normal = torch.where(ok[:, None], nrm.expand_as(normal), normal)
    hit = torch.isfinite(best)
    best = torch.where(hit, best, torch.full_like(best, 4.0))
    normal = torch.where(hit[:, None], normal, -rays / rays.norm(dim=-1, keepdim=True))
    means = cam + best[:, None] * rays + jitter * torch.randn(n, 1, generator=g, dtype=f64) * normal
    # footprint of one sample: pixel spacing sqrt(W H / n) at depth z, widened by
    # 1/sqrt(cos) for slanted surfaces (same area as the stretched footprint)
    zc = (means - cam) @ R[2]
    spacing = zc / K[0, 0] * math.sqrt(width * height / n)
    cosang = (normal @ R[2]).abs().clamp_min(0.2)
    scales = (spacing / cosang.sqrt())[:, None].expand(n, 2) * 0.75
    scales = scales * torch.exp(0.2 * torch.randn(n, 2, generator=g, dtype=f64))
    spin = torch.rand(n, generator=g, dtype=f64) * 2 * math.pi
    quats = quat_from_normal(normal, spin)
    opac = 0.3 + 0.7 * torch.rand(n, generator=g, dtype=f64)
    colors = torch.rand(n, 3, generator=g, dtype=f64)
    out = (means, quats, scales, opac, colors, V, K)
    return tuple(t.to(dtype) for t in out)
