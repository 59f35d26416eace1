"""Real spherical harmonics colour, same basis and convention as gsplat / the 2DGS code.

``colour = max(0, SH(dir) + 0.5)`` with ``dir`` the unit vector from the camera centre
to the splat centre (world frame). Plain torch ops, so gradients reach the SH
coefficients and (through ``dir``) the means.
"""

from __future__ import annotations

import torch

C0 = 0.28209479177387814
C1 = 0.4886025119029199
C2 = (1.0925484305920792, -1.0925484305920792, 0.31539156525252005, -1.0925484305920792, 0.5462742152960396)
C3 = (
    -0.5900435899266435,
    2.890611442640554,
    -0.4570457994644658,
    0.3731763325901154,
    -0.4570457994644658,
    1.445305721320277,
    -0.5900435899266435,
)


def num_sh_coeffs(degree: int) -> int:
    return (degree + 1) ** 2


def sh_basis(degree: int, dirs: torch.Tensor) -> torch.Tensor:
    """Real SH basis [N, (degree+1)^2] of directions dirs [N, 3] (any length)."""
    d = dirs / dirs.norm(dim=-1, keepdim=True).clamp_min(1e-12)
    x, y, z = d.unbind(-1)
    cols = [torch.full_like(x, C0)]
    if degree >= 1:
        cols += [-C1 * y, C1 * z, -C1 * x]
    if degree >= 2:
        xx, yy, zz, xy, yz, xz = x * x, y * y, z * z, x * y, y * z, x * z
        cols += [C2[0] * xy, C2[1] * yz, C2[2] * (2.0 * zz - xx - yy), C2[3] * xz, C2[4] * (xx - yy)]
    if degree >= 3:
        cols += [
            C3[0] * y * (3.0 * xx - yy),
            C3[1] * xy * z,
            C3[2] * y * (4.0 * zz - xx - yy),
            C3[3] * z * (2.0 * zz - 3.0 * xx - 3.0 * yy),
            C3[4] * x * (4.0 * zz - xx - yy),
            C3[5] * z * (xx - yy),
            C3[6] * x * (xx - 3.0 * yy),
        ]
    return torch.stack(cols, dim=-1)


def eval_sh(degree: int, coeffs: torch.Tensor, dirs: torch.Tensor) -> torch.Tensor:
    """coeffs [N, K, 3] (K >= (degree+1)^2), dirs [N, 3] (any length) -> raw SH value [N, 3]."""
    if not 0 <= degree <= 3:
        raise ValueError(f"SH degree must be in 0..3, got {degree}")
    k = num_sh_coeffs(degree)
    if coeffs.shape[-2] < k:
        raise ValueError(f"SH degree {degree} needs {k} coefficients, got {coeffs.shape[-2]}")
    if degree == 0:
        return C0 * coeffs[:, 0]
    basis = sh_basis(degree, dirs)  # [N, k]
    return torch.bmm(basis[:, None, :], coeffs[:, :k]).squeeze(1)  # [N, 3]


def sh_to_rgb(degree: int, coeffs: torch.Tensor, means: torch.Tensor, viewmat: torch.Tensor) -> torch.Tensor:
    """View-dependent colour [N, 3] of splats at ``means`` [N, 3] seen by world-to-camera
    ``viewmat`` [4, 4]; gsplat's convention ``clamp_min(SH + 0.5, 0)``."""
    R = viewmat[:3, :3]
    cam_pos = -(R.transpose(0, 1) @ viewmat[:3, 3])  # [3]
    return torch.clamp_min(eval_sh(degree, coeffs, means - cam_pos) + 0.5, 0.0)
