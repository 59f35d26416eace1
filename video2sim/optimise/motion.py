"""Per-part screw motion (paper Sec. 4.4): optimisable unit axis direction r_k, axis point
q_k, per-step rotation dphi_i and translation dalpha_i (i = 0..N-2, zero at the start);
Mat_A = rotate sum_{i<A} dphi_i about the axis, then translate sum_{i<A} dalpha_i along it,
applied to the positions and rotations of GS^k."""

from __future__ import annotations

import numpy as np
import torch


class ScrewMotion(torch.nn.Module):
    def __init__(self, direction, point, num_frames: int, phi=None, alpha=None):
        """direction [3], point [3]; optional initial cumulative joint values phi/alpha [N]."""
        super().__init__()
        d = np.asarray(direction, np.float64)
        d = d / np.linalg.norm(d)
        self.direction = torch.nn.Parameter(torch.tensor(d, dtype=torch.float32))
        self.point = torch.nn.Parameter(torch.tensor(np.asarray(point), dtype=torch.float32))
        steps = lambda v: np.diff(np.asarray(v, np.float64)) if v is not None else np.zeros(num_frames - 1)  # noqa
        self.dphi = torch.nn.Parameter(torch.tensor(steps(phi), dtype=torch.float32))
        self.dalpha = torch.nn.Parameter(torch.tensor(steps(alpha), dtype=torch.float32))
        self.rotates = True  # False after the judgement for T parts
        self.slides = True  # False for R parts

    def unit(self) -> torch.Tensor:
        return self.direction / self.direction.norm()

    def joints(self) -> tuple[torch.Tensor, torch.Tensor]:
        """Cumulative phi [N], alpha [N] from frame 0 (zeroed when the type drops them)."""
        z = self.dphi.new_zeros(1)
        phi = torch.cat([z, torch.cumsum(self.dphi, 0)]) * float(self.rotates)
        alpha = torch.cat([z, torch.cumsum(self.dalpha, 0)]) * float(self.slides)
        return phi, alpha

    def transform(self, frame: int) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Mat_frame as (R [3,3], t [3], q [4] wxyz of R): x -> R x + t."""
        phi, alpha = self.joints()
        return screw(self.unit(), self.point, phi[frame], alpha[frame])

    def project_point(self, centre: torch.Tensor) -> None:
        """Fix the gauge: move the axis point to the axis' closest point to ``centre`` [3]."""
        with torch.no_grad():
            d = self.unit()
            self.direction.copy_(d)
            self.point.copy_(self.point + ((centre - self.point) @ d) * d)


def screw(d: torch.Tensor, q: torch.Tensor, phi: torch.Tensor, alpha: torch.Tensor):
    """Unit direction d [3], point q [3], angle phi [], slide alpha [] -> (R [3,3], t [3], quat [4])."""
    zero = d.new_zeros(())
    Kx = torch.stack([torch.stack([zero, -d[2], d[1]]), torch.stack([d[2], zero, -d[0]]),
                      torch.stack([-d[1], d[0], zero])])
    R = torch.eye(3, dtype=d.dtype, device=d.device) + torch.sin(phi) * Kx + (1 - torch.cos(phi)) * (Kx @ Kx)
    t = q - R @ q + alpha * d
    quat = torch.cat([torch.cos(phi / 2).reshape(1), torch.sin(phi / 2) * d])
    return R, t, quat


def quat_mul(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """Hamilton product of wxyz quaternions a [4] (or [M, 4]) and b [M, 4]."""
    aw, ax, ay, az = a.unbind(-1)
    bw, bx, by, bz = b.unbind(-1)
    return torch.stack([aw * bw - ax * bx - ay * by - az * bz, aw * bx + ax * bw + ay * bz - az * by,
                        aw * by - ax * bz + ay * bw + az * bx, aw * bz + ax * by - ay * bx + az * bw], -1)


def posed(means: torch.Tensor, quats: torch.Tensor, part: torch.Tensor, motions: dict, frame: int):
    """Gaussians of the scene in state ``frame``: means [N,3], quats [N,4] of the frame-0 state,
    part [N] (0 static), motions {part id: ScrewMotion} -> (means [N,3], quats [N,4])."""
    outs_m, outs_q = means, quats
    for k, m in motions.items():
        sel = part == k
        if not bool(sel.any()):
            continue
        R, t, qr = m.transform(frame)
        idx = sel.nonzero().squeeze(1)
        outs_m = outs_m.index_put((idx,), means[idx] @ R.T + t)
        outs_q = outs_q.index_put((idx,), quat_mul(qr, quats[idx]))
    return outs_m, outs_q


def relative(m: ScrewMotion, a: int, b: int):
    """Mat_{A->B} = Mat_B Mat_A^-1 as (R [3,3], t [3])."""
    Ra, ta, _ = m.transform(a)
    Rb, tb, _ = m.transform(b)
    R = Rb @ Ra.T
    return R, tb - R @ ta


class Ablated:
    """A ScrewMotion with its rotation and/or translation switched off (the hypotheses of
    the motion-type decision): same axis, phi x rot, alpha x slide; usable wherever posed()
    and relative() take a motion."""

    def __init__(self, m: ScrewMotion, rot: bool, slide: bool):
        self.m, self.rot, self.slide = m, float(rot), float(slide)

    def transform(self, frame: int):
        phi, alpha = self.m.joints()
        return screw(self.m.unit(), self.m.point, phi[frame] * self.rot, alpha[frame] * self.slide)
