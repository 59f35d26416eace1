"""Per-part screw motion (paper Sec. 4.4): optimisable unit axis direction r_k, axis point
q_k and per-frame joint values; Mat_A = rotate phi_A about the axis, then translate alpha_A
along it, applied to the positions and rotations of GS^k.

The joint values have two parameterisations (``param``):
  "increments" (the paper, Sec. 5.4): per-step dphi_i, dalpha_i (i = 0..N-2), phi_A = sum_{i<A} dphi_i.
      With Adam (per-parameter normalised steps) this is ill-conditioned: a gradient on a late
      frame moves every earlier increment by ~lr per iteration in the same direction.
  "absolute": phi_A, alpha_A for A = 1..N-1 (phi_0 = alpha_0 = 0) directly; a frame's gradient
      moves that frame only.
"""

from __future__ import annotations

import numpy as np
import torch


class ScrewMotion(torch.nn.Module):
    def __init__(self, direction, point, num_frames: int, phi=None, alpha=None, param: str = "increments"):
        """direction [3], point [3]; optional initial cumulative joint values phi/alpha [N] (zero
        otherwise); ``param`` "increments" (self.dphi, self.dalpha [N-1] are per-step values) or
        "absolute" (they are the values of frames 1..N-1)."""
        super().__init__()
        if param not in ("increments", "absolute"):
            raise ValueError(f"unknown joint parameterisation {param!r}: increments or absolute")
        self.param = param
        d = np.asarray(direction, np.float64)
        d = d / np.linalg.norm(d)
        self.direction = torch.nn.Parameter(torch.tensor(d, dtype=torch.float32))
        self.point = torch.nn.Parameter(torch.tensor(np.asarray(point), dtype=torch.float32))

        # the initial cumulative values [N] from frame 0 (zero without): the parameters start there, and
        # frames entering the warm-up window keep their steps (hold_from)
        cum = lambda v: torch.zeros(num_frames, dtype=torch.float64) if v is None else torch.tensor(  # noqa: E731
            np.asarray(v, np.float64) - float(v[0]))
        phi64, alpha64 = cum(phi), cum(alpha)  # [N] float64: the steps are taken before rounding
        self.register_buffer("phi_init", phi64.float())
        self.register_buffer("alpha_init", alpha64.float())
        self.dphi = torch.nn.Parameter(self._params_of(phi64).float())
        self.dalpha = torch.nn.Parameter(self._params_of(alpha64).float())
        self.rotates = True  # False after the judgement for T parts
        self.slides = True  # False for R parts

    def _params_of(self, v: torch.Tensor) -> torch.Tensor:
        """Cumulative values [N] (v[0] taken as the zero) -> the [N-1] parameters of self.param."""
        v = v - v[0]
        return torch.diff(v) if self.param == "increments" else v[1:].clone()

    @torch.no_grad()
    def set_joints(self, phi: torch.Tensor | None = None, alpha: torch.Tensor | None = None) -> None:
        """Overwrite the joint values with cumulative phi / alpha [N] (phi[0] taken as the zero)."""
        for v, par in ((phi, self.dphi), (alpha, self.dalpha)):
            if v is not None:
                par.copy_(self._params_of(torch.as_tensor(v, dtype=par.dtype, device=par.device)))

    @torch.no_grad()
    def hold_from(self, start: int, stop: int) -> None:
        """Frames start+1..stop (entering the sampled window during the warm-up) start where
        frame ``start`` is now plus their initial steps from it (zero without initial values),
        as cumulative increments do by construction: a correction found for the window's last
        frame carries over to the frames after it."""
        if stop <= start:
            return
        for par, init in ((self.dphi, self.phi_init), (self.dalpha, self.alpha_init)):
            if self.param == "increments":
                par[start:stop] = torch.diff(init)[start:stop]
            else:
                now = par[start - 1] if start > 0 else par.new_zeros(())
                par[start:stop] = now + init[start + 1:stop + 1] - init[start]

    def unit(self) -> torch.Tensor:
        return self.direction / self.direction.norm()

    def joints(self) -> tuple[torch.Tensor, torch.Tensor]:
        """Cumulative phi [N], alpha [N] from frame 0 (zeroed when the type drops them)."""
        z = self.dphi.new_zeros(1)
        acc = (lambda v: torch.cumsum(v, 0)) if self.param == "increments" else (lambda v: v)
        phi = torch.cat([z, acc(self.dphi)]) * float(self.rotates)  # [N]
        alpha = torch.cat([z, acc(self.dalpha)]) * float(self.slides)  # [N]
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


def facing(means: torch.Tensor, quats: torch.Tensor, viewmat: torch.Tensor) -> torch.Tensor:
    """[N] float, 1 where a surfel (means [N, 3], quats [N, 4] wxyz) faces the camera of the
    world-to-camera ``viewmat`` [4, 4], else 0. Surfels are made facing the camera they were
    seen from; one seen from behind is the back of a surface (a door's front face once the
    camera sees its inner face) and must not stand in for the surface in front of it, so
    renders multiply the opacities by this (back-face culling; no gradient through it)."""
    with torch.no_grad():
        cam = -viewmat[:3, :3].T @ viewmat[:3, 3]  # [3] camera centre
        return ((surfel_normals(quats) * (cam - means)).sum(-1) > 0).to(means.dtype)


def surfel_normals(quats: torch.Tensor) -> torch.Tensor:
    """Unit normals R e_z [N, 3] of surfels with wxyz quaternions quats [N, 4] (no gradient)."""
    with torch.no_grad():
        w, x, y, z = (quats / quats.norm(dim=-1, keepdim=True)).unbind(-1)
        return torch.stack([2 * (x * z + w * y), 2 * (y * z - w * x), 1 - 2 * (x * x + y * y)], -1)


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
