"""Pure-PyTorch 2D Gaussian Splatting rasteriser: the readable specification.

Every backend (the C++ CPU kernel, gsplat on CUDA) is tested against this file. It is
differentiable by autograd with respect to everything that enters it (means, quats,
scales, opacities, colours, the world-to-camera matrix); speed is not its job.

Conventions (video2sim.geometry): ``viewmat`` [4, 4] is world-to-camera in OpenCV
axes (x right, y down, z forward), ``K`` [3, 3] uses continuous pixel coordinates (the
centre of pixel (row j, col i) is (i + 0.5, j + 0.5)). Depth is camera z in metres.
Normals are in camera axes and face the camera.

The math, per surfel (2DGS, Huang et al. 2024; same as gsplat and the surfel rasteriser):

- camera-space tangent axes u = R_cw t_u s_u, v = R_cw t_v s_v, centre p_c = R_cw p + t,
  normal n = ±R_cw t_w, flipped so that n . p_c < 0 (faces the camera);
- homography T = K [u | v | p_c] with rows r0, r1, r2; for pixel (x, y) the ray-splat
  intersection in splat coordinates is (u, v, 1) ~ h = x A + y B + C with
  A = r1 x r2, B = r2 x r0, C = r0 x r1;
- rho = min(u^2 + v^2, 2 |(x, y) - m|^2) (the 2DGS low-pass filter; m = projected centre
  m_i = r_i^T D r2 / r2^T D r2, D = diag(1, 1, -1)), alpha = min(0.99, o exp(-rho / 2)),
  skipped when alpha < 1/255;
- intersection depth z = r2 . (u, v, 1) (the camera z of the hit point);
- front to back in order of centre depth: w_i = alpha_i T_i, T_{i+1} = T_i (1 - alpha_i);
  a pixel stops before the splat that would bring T below 1e-4;
- outputs: rgb = sum w c + T_final * background, alpha = sum w, depth = sum w z
  (accumulated; divide by alpha for the expected depth), normal = sum w n,
  distortion = sum_i 2 w_i (z_i W_i - M_i) with prefix sums W_i = sum_{j<i} w_j,
  M_i = sum_{j<i} w_j z_j (= sum_{i,j} w_i w_j |z_i - z_j| when the hits are in depth
  order), median_depth = z of the last splat met while T > 0.5 (0 where none).

Culling is exact, not a heuristic: alpha >= 1/255 needs rho <= k^2 = 2 ln(255 o), so
a splat covers only the ellipse u^2 + v^2 <= k^2 (whose bounding box follows from the
dual conic T diag(k^2, k^2, -1) T^T) and the filter disc |(x, y) - m| <= k / sqrt(2).
A splat is dropped when o <= 1/255, when its centre is nearer than ``near``, or when
its k-disc reaches behind the camera plane (then its image is no ellipse).
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch.utils.checkpoint import checkpoint

TILE = 16  # tile edge in pixels
ALPHA_MAX = 0.99  # alpha clamp (2DGS)
ALPHA_MIN = 1.0 / 255.0  # splats weaker than this at a pixel are skipped
T_MIN = 1e-4  # transmittance at which a pixel stops
FILTER = 2.0  # low-pass filter: rho_2d = FILTER * |(x, y) - m|^2
SUPPORT_MARGIN = 1e-3  # relative widening of the culling radius (float round-off)

# Output channels, in the order the backends use internally.
CHANNELS = ("r", "g", "b", "alpha", "depth", "nx", "ny", "nz", "distortion", "median_depth")


def quat_to_rotmat(quats: torch.Tensor) -> torch.Tensor:
    """quats [N, 4] (w, x, y, z; need not be unit) -> rotation matrices [N, 3, 3]."""
    w, x, y, z = F.normalize(quats, dim=-1).unbind(-1)
    return torch.stack(
        [
            1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y),
            2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x),
            2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y),
        ],
        dim=-1,
    ).reshape(-1, 3, 3)


def project(means, quats, scales, opacities, viewmat, K, width: int, height: int, near: float = 0.01):
    """Per-surfel screen-space quantities.

    means [N, 3], quats [N, 4], scales [N, 2] (or [N, 3], third ignored), opacities [N],
    viewmat [4, 4], K [3, 3]. Returns a dict of differentiable tensors
    A, B, C, r2 [N, 3], m [N, 2], normal [N, 3], depth [N] (centre z) and of
    non-differentiable culling data valid [N] bool, pix_box [N, 4] int
    (first/last pixel column, first/last pixel row whose centre may see the splat).
    """
    R_cw, t = viewmat[:3, :3], viewmat[:3, 3]
    rot = quat_to_rotmat(quats)  # [N, 3, 3], columns t_u, t_v, t_w
    axes = R_cw @ rot  # [N, 3, 3] tangent axes in camera space
    p_c = means @ R_cw.T + t  # [N, 3]
    u_c = axes[:, :, 0] * scales[:, 0:1]  # [N, 3]
    v_c = axes[:, :, 1] * scales[:, 1:2]  # [N, 3]
    t_w = axes[:, :, 2]
    facing = torch.where((t_w * p_c).sum(-1, keepdim=True) > 0, -1.0, 1.0).to(t_w.dtype)
    normal = t_w * facing  # [N, 3], n . p_c < 0

    T = K @ torch.stack([u_c, v_c, p_c], dim=-1)  # [N, 3, 3], columns u, v, p_c
    r0, r1, r2 = T[:, 0], T[:, 1], T[:, 2]
    A = torch.linalg.cross(r1, r2)
    B = torch.linalg.cross(r2, r0)
    C = torch.linalg.cross(r0, r1)
    D = torch.tensor([1.0, 1.0, -1.0], dtype=T.dtype, device=T.device)
    d = (r2 * D * r2).sum(-1)  # [N]
    m = torch.stack([(r0 * D * r2).sum(-1) / d, (r1 * D * r2).sum(-1) / d], dim=-1)  # [N, 2]

    with torch.no_grad():
        valid, pix_box = support_box(T.detach(), m.detach(), p_c[:, 2].detach(), opacities.detach(), width, height, near)
    return dict(A=A, B=B, C=C, r2=r2, m=m, normal=normal, depth=p_c[:, 2], valid=valid, pix_box=pix_box)


def support_box(T, m, depth, opacities, width: int, height: int, near: float):
    """Exact support of each splat (see module doc) -> valid [N] bool, pix_box [N, 4] int64
    (x0, x1, y0, y1: first and last pixel index, inclusive)."""
    o = opacities.to(T.dtype)
    k2 = 2.0 * torch.log((255.0 * o).clamp_min(1e-30)) * (1.0 + SUPPORT_MARGIN) + SUPPORT_MARGIN
    r0, r1, r2 = T[:, 0], T[:, 1], T[:, 2]

    def dual(a, b):  # a^T diag(k^2, k^2, -1) b
        return k2 * (a[:, 0] * b[:, 0] + a[:, 1] * b[:, 1]) - a[:, 2] * b[:, 2]

    d = dual(r2, r2)  # < 0 iff the whole k-disc is in front of the camera plane
    valid = (o > ALPHA_MIN) & (depth > near) & (d < 0)
    d_safe = torch.where(valid, d, torch.full_like(d, -1.0))
    cx, cy = dual(r0, r2) / d_safe, dual(r1, r2) / d_safe
    ex = (cx * cx - dual(r0, r0) / d_safe).clamp_min(0).sqrt()
    ey = (cy * cy - dual(r1, r1) / d_safe).clamp_min(0).sqrt()
    rf = (k2.clamp_min(0) / FILTER).sqrt()  # filter disc radius
    xmin = torch.minimum(cx - ex, m[:, 0] - rf)
    xmax = torch.maximum(cx + ex, m[:, 0] + rf)
    ymin = torch.minimum(cy - ey, m[:, 1] - rf)
    ymax = torch.maximum(cy + ey, m[:, 1] + rf)
    # pixel i has its centre at i + 0.5
    big = float(4 * max(width, height) + 16)
    x0 = torch.ceil((xmin - 0.5).clamp(-big, big)).clamp_min(0)
    x1 = torch.floor((xmax - 0.5).clamp(-big, big)).clamp_max(width - 1)
    y0 = torch.ceil((ymin - 0.5).clamp(-big, big)).clamp_min(0)
    y1 = torch.floor((ymax - 0.5).clamp(-big, big)).clamp_max(height - 1)
    valid = valid & (x0 <= x1) & (y0 <= y1) & torch.isfinite(xmin + xmax + ymin + ymax)
    box = torch.stack([x0, x1, y0, y1], dim=-1).nan_to_num(0).long()
    return valid, box


def shade_tile(px, py, A, B, C, r2, m, opac, colors, normals, background):
    """Composite one tile. px, py [P] pixel-centre coordinates; per listed splat (in depth
    order, L of them): A, B, C, r2 [L, 3], m [L, 2], opac [L], colors [L, 3],
    normals [L, 3]; background [3]. Returns [P, 10] in CHANNELS order."""
    h = px[:, None, None] * A + py[:, None, None] * B + C  # [P, L, 3]
    hz = h[..., 2]
    hz = torch.where(hz.abs() < 1e-30, torch.full_like(hz, 1e-30), hz)  # rays parallel to the splat
    u, v = h[..., 0] / hz, h[..., 1] / hz  # [P, L] intersection in splat coordinates
    rho_3d = u * u + v * v
    rho_2d = FILTER * ((px[:, None] - m[:, 0]) ** 2 + (py[:, None] - m[:, 1]) ** 2)
    rho = torch.minimum(rho_3d, rho_2d)
    alpha = torch.clamp(opac * torch.exp(-0.5 * rho), max=ALPHA_MAX)  # [P, L]
    alpha = torch.where(alpha >= ALPHA_MIN, alpha, torch.zeros_like(alpha))
    # a pixel keeps a splat while its transmittance after the splat stays >= T_MIN
    keep = torch.cumprod(1.0 - alpha.detach(), dim=1) >= T_MIN
    alpha = torch.where(keep, alpha, torch.zeros_like(alpha))
    trans = torch.cumprod(1.0 - alpha, dim=1)  # T after each splat
    T = torch.cat([torch.ones_like(trans[:, :1]), trans[:, :-1]], dim=1)  # T before each splat
    w = alpha * T  # [P, L]
    z = r2[:, 0] * u + r2[:, 1] * v + r2[:, 2]  # [P, L] intersection depth
    wz = w * z
    rgb = w @ colors + trans[:, -1:] * background  # [P, 3]
    acc = w.sum(1, keepdim=True)
    depth = wz.sum(1, keepdim=True)
    normal = w @ normals  # [P, 3]
    W_before = torch.cumsum(w, dim=1) - w  # sum_{j<i} w_j
    M_before = torch.cumsum(wz, dim=1) - wz  # sum_{j<i} w_j z_j
    distortion = (2.0 * w * (z * W_before - M_before)).sum(1, keepdim=True)
    # median depth: the last splat met while T > 0.5
    is_med = (alpha > 0) & (T > 0.5)
    order = torch.arange(1, alpha.shape[1] + 1, device=alpha.device)
    idx = (is_med * order).argmax(dim=1, keepdim=True)
    median = torch.where(is_med.any(1, keepdim=True), z.gather(1, idx), torch.zeros_like(depth))
    return torch.cat([rgb, acc, depth, normal, distortion, median], dim=1)


def render_reference(
    means, quats, scales, opacities, colors, viewmat, K, width: int, height: int,
    background=None, near: float = 0.01, checkpoint_tiles: bool = True,
):
    """Render [10, H, W] (CHANNELS order) from post-activation inputs:
    means [N, 3], quats [N, 4], scales [N, 2|3], opacities [N] in (0, 1), colors [N, 3],
    viewmat [4, 4], K [3, 3], background [3] or None (black).

    ``checkpoint_tiles`` recomputes each tile in the backward pass instead of keeping
    its [pixels x splats] intermediates (memory O(one tile) instead of O(image))."""
    dtype = means.dtype
    if background is None:
        background = torch.zeros(3, dtype=dtype)
    proj = project(means, quats, scales, opacities, viewmat, K, width, height, near)
    box = proj["pix_box"] // TILE  # tile range of each splat
    valid = proj["valid"]
    order = torch.argsort(proj["depth"].detach(), stable=True)  # front to back
    tiles_x, tiles_y = math.ceil(width / TILE), math.ceil(height / TILE)
    rows = []
    for ty in range(tiles_y):
        row = []
        for tx in range(tiles_x):
            x0, y0 = tx * TILE, ty * TILE
            x1, y1 = min(x0 + TILE, width), min(y0 + TILE, height)
            hit = valid[order] & (box[order, 0] <= tx) & (box[order, 1] >= tx) & (box[order, 2] <= ty) & (box[order, 3] >= ty)
            ids = order[hit]
            if ids.numel() == 0:
                tile = torch.zeros(10, y1 - y0, x1 - x0, dtype=dtype)
                tile[0:3] = background[:, None, None]
                row.append(tile)
                continue
            jj, ii = torch.meshgrid(torch.arange(y0, y1), torch.arange(x0, x1), indexing="ij")
            px, py = ii.reshape(-1).to(dtype) + 0.5, jj.reshape(-1).to(dtype) + 0.5
            args = (px, py, proj["A"][ids], proj["B"][ids], proj["C"][ids], proj["r2"][ids], proj["m"][ids],
                    opacities[ids], colors[ids], proj["normal"][ids], background)
            if checkpoint_tiles and torch.is_grad_enabled():
                vals = checkpoint(shade_tile, *args, use_reentrant=False)
            else:
                vals = shade_tile(*args)
            row.append(vals.T.reshape(10, y1 - y0, x1 - x0))
        rows.append(torch.cat(row, dim=2))
    out = torch.cat(rows, dim=1)
    inputs = (means, quats, scales, opacities, colors, viewmat)
    if torch.is_grad_enabled() and not out.requires_grad and any(t.requires_grad for t in inputs):
        # nothing visible: keep the graph connected so that backward() gives zero
        # gradients (as the C++ backend does) instead of an error
        out = out + sum(0.0 * t.sum() for t in inputs if t.requires_grad)
    return out
