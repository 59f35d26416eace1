"""Part label maps rendered from the optimised scene (paper Sec. 4.5: the part masks come
from the Gaussians): every frame, each part's Gaussians are posed with its optimised
screw motion (the static GS^0 stay), the scene is rendered at the capture resolution with
a one-hot "colour" per label, and a pixel takes label k where part k's surfels carry most
of the pixel's blending weight (the front-most visible surface; 2D surfels are
two-sided, so a door's front surfels seen from behind still mark the door) and their
depth agrees with the observed depth. Pixels whose front surface disagrees with the
observed depth take the label whose surfels (in front or behind) do agree. Where the
render decides nothing, the fallback label (the initialisation's map) is kept if that
part's surfels are rendered at the observed depth, the depth is invalid, or the render
does not cover the pixel and the observed point lies near the posed part; else 0."""

from __future__ import annotations

import numpy as np
import torch

from video2sim.optimise.gaussians import rotmat_to_quat
from video2sim.optimise.motion import quat_mul
from video2sim.splat import render


def pose_scene(means: torch.Tensor, quats: torch.Tensor, part: torch.Tensor, transforms: dict):
    """means [N, 3], quats [N, 4] wxyz (frame-0 state), part [N] (0 static),
    transforms {part id: [4, 4] frame-0 -> frame} -> posed (means [N, 3], quats [N, 4])."""
    mu, qu = means.clone(), quats.clone()
    for k, T in transforms.items():
        sel = part == k
        if not bool(sel.any()):
            continue
        R = torch.as_tensor(T[:3, :3], dtype=means.dtype, device=means.device)
        t = torch.as_tensor(T[:3, 3], dtype=means.dtype, device=means.device)
        qr = torch.as_tensor(rotmat_to_quat(np.asarray(T[None, :3, :3], np.float64))[0], dtype=quats.dtype,
                             device=quats.device)
        mu[sel] = means[sel] @ R.T + t
        qu[sel] = quat_mul(qr, quats[sel])
    return mu, qu


def label_weights(means: torch.Tensor, quats: torch.Tensor, scales: torch.Tensor, opacities: torch.Tensor,
                  part: torch.Tensor, num_labels: int, viewmat: torch.Tensor, K: torch.Tensor, width: int,
                  height: int, backend: str = "auto") -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Posed Gaussians means [N, 3], quats [N, 4], scales [N, 2], opacities [N] (post-sigmoid),
    part [N] in 0..num_labels-1, world-to-camera viewmat [4, 4], K [3, 3] ->
    (weights [L, H, W]: each label's share of the blending weight sum_i w_i,
     depth [L, H, W]: each label's weighted mean camera z of its surfels, 0 where weight 0,
     normal [H, W, 3]: the blended unit surfel normal in camera axes, facing the camera)."""
    L = num_labels
    onehot = torch.nn.functional.one_hot(part.long(), L).to(means.dtype)  # [N, L]
    zc = means @ viewmat[:3, :3].T.to(means.dtype) + viewmat[:3, 3].to(means.dtype)
    z = zc[:, 2:3]
    W = np.zeros((L, height, width), np.float32)
    Z = np.zeros((L, height, width), np.float32)
    N = None
    with torch.no_grad():
        for c0 in range(0, L, 3):
            ch = slice(c0, min(L, c0 + 3))
            n = ch.stop - ch.start
            for src, dst in ((onehot, W), (onehot * z, Z)):
                col = torch.zeros(len(means), 3, dtype=means.dtype, device=means.device)
                col[:, :n] = src[:, ch]
                out = render(means, quats, scales, opacities, col, viewmat, K, width, height, backend=backend)
                dst[ch] = out["rgb"].permute(2, 0, 1)[:n].detach().cpu().numpy()
                if N is None:
                    N = out["normal"].detach().cpu().numpy()
    D = np.where(W > 1e-6, Z / np.maximum(W, 1e-6), 0.0).astype(np.float32)
    N = N / np.maximum(np.linalg.norm(N, axis=-1, keepdims=True), 1e-9)
    return W, D, N.astype(np.float32)


def depth_tolerance(depth: np.ndarray, abs_tol: float, rel_tol: float) -> np.ndarray:
    """[H, W] metres -> [H, W] allowed distance between the rendered and observed surface."""
    return abs_tol + rel_tol * depth


def labels_from_render(W: np.ndarray, D: np.ndarray, N: np.ndarray, K: np.ndarray, depth: np.ndarray,
                       fallback: np.ndarray | None, min_alpha: float = 0.5, min_share: float = 0.1,
                       abs_tol: float = 0.03, rel_tol: float = 0.03, min_cos: float = 0.6,
                       min_weight_no_depth: float = 0.5, no_coverage: float = 0.1,
                       near=None) -> tuple[np.ndarray, dict]:
    """Label weights W [L, H, W], label depths D [L, H, W], blended normals N [H, W, 3]
    (label_weights), intrinsics K [3, 3], observed depth [H, W] (0 = invalid), fallback labels
    [H, W] or None, near: None or a function (ys [M], xs [M], labels [M]) -> bool [M], whether
    the observed point of pixel (y, x) lies near that part's posed surfels -> (labels [H, W]
    int64, pixel counts of each rule).

    front: the label with the largest weight where alpha > min_alpha and its surfels lie within
    the tolerance of the observed point, measured along the rendered normal (the gap along the
    ray times |cos| of the incidence, |cos| >= min_cos): a part seen from behind or at a grazing
    angle is a surface offset by the part's thickness. Invalid observed depth (sensors drop
    grazing surfaces and depth edges): the front label where it holds > min_weight_no_depth.
    behind: otherwise the label holding > min_share of the weight whose depth, along the ray,
    is nearest the observation within the tolerance. fallback: otherwise the fallback label
    where that label's surfels are rendered at the observed depth at all (weight > 1e-3), where
    the observed depth is invalid, or where the render does not cover the pixel (alpha <
    no_coverage: e.g. a part's side first seen after frame 0) and the observed point is
    ``near`` the part (not a floor patch the fallback got wrong). Else 0 (static)."""
    L, h, w = W.shape
    alpha = W.sum(0)
    front = W.argmax(0)
    Df = np.take_along_axis(D, front[None], 0)[0]
    obs = depth > 0
    tol = depth_tolerance(depth, abs_tol, rel_tol)
    v, u = np.mgrid[0:h, 0:w]
    ray = np.stack([(u + 0.5 - K[0, 2]) / K[0, 0], (v + 0.5 - K[1, 2]) / K[1, 1], np.ones((h, w))], -1)
    rlen = np.linalg.norm(ray, axis=-1)
    cos = np.abs((ray * N).sum(-1))
    cos = np.where(np.linalg.norm(N, axis=-1) > 0.5, np.maximum(cos, min_cos * rlen), rlen)
    covered = alpha > min_alpha
    wf = np.take_along_axis(W, front[None], 0)[0]
    front_ok = covered & np.where(obs, np.abs(Df - depth) * cos < tol, wf > min_weight_no_depth)
    lab = np.where(front_ok, front, 0).astype(np.int64)
    gap = np.abs(D - depth[None]) * rlen[None]  # [L, H, W] along the ray
    agree = (gap < tol[None]) & obs[None]
    present = W > min_share * np.maximum(alpha, 1e-6)[None]
    err = np.where(present & agree, gap, np.inf)
    best = err.argmin(0)
    behind = ~front_ok & np.isfinite(err.min(0))
    lab[behind] = best[behind]
    undecided = ~front_ok & ~behind
    n_fb = 0
    if fallback is not None:
        fb = np.clip(fallback.astype(np.int64), 0, L - 1)
        fb_agree = np.take_along_axis(agree & (W > 1e-3), fb[None], 0)[0] | ~obs
        take = undecided & (fb > 0) & fb_agree
        gap_fill = undecided & (fb > 0) & ~fb_agree & (alpha < no_coverage)
        if near is not None and gap_fill.any():
            ys, xs = np.nonzero(gap_fill)
            gap_fill[ys, xs] = near(ys, xs, fb[ys, xs])
        elif near is None:
            gap_fill[:] = False
        take |= gap_fill
        lab[take] = fb[take]
        n_fb = int(take.sum())
    stats = {"front": int(front_ok.sum()), "behind": int(behind.sum()), "fallback": n_fb,
             "static": int(undecided.sum()) - n_fb, "uncovered": int((alpha < no_coverage).sum())}
    return lab, stats


def near_part(trees: dict, transforms: dict, K: np.ndarray, c2w: np.ndarray, depth: np.ndarray, radius: float):
    """cKDTrees of the frame-0 surfel centres {part id: tree}, this frame's part transforms
    {part id: [4, 4]}, K [3, 3], c2w [4, 4], observed depth [H, W] -> near(ys [P], xs [P],
    labels [P]) -> bool [P]: the pixel's observed point, moved back to frame 0 by the part's
    motion, lies within ``radius`` of one of the part's surfels."""

    def near(ys, xs, ks):
        z = depth[ys, xs].astype(np.float64)
        cam = np.stack([(xs + 0.5 - K[0, 2]) / K[0, 0] * z, (ys + 0.5 - K[1, 2]) / K[1, 1] * z, z], 1)
        X = cam @ c2w[:3, :3].T + c2w[:3, 3]
        ok = np.zeros(len(ys), bool)
        for k in np.unique(ks):
            if int(k) not in trees:
                continue
            sel = ks == k
            T = np.linalg.inv(transforms[int(k)])
            d, _ = trees[int(k)].query(X[sel] @ T[:3, :3].T + T[:3, 3], distance_upper_bound=radius)
            ok[sel] = d < radius
        return ok

    return near


def render_labels(scene, parts: list, Ks: np.ndarray, c2w: np.ndarray, depths: list, width: int, height: int,
                  fallback: list | None = None, backend: str = "auto", near_radius: float = 0.05,
                  **rule) -> tuple[list[np.ndarray], dict]:
    """Trained GaussianScene (part ids 1..K = parts[k-1], 0 static), parts [PartMotion] with
    per-frame joint values, intrinsics Ks [N, 3, 3] and OpenCV camera-to-world c2w [N, 4, 4]
    at the (width, height) resolution, observed depths N x [H, W] (0 invalid), fallback
    labels N x [H, W] or None -> (label maps N x [H, W] int64 (0 static, k part k), summed
    rule counts). ``rule``: labels_from_render's thresholds; near_radius (m): how close an
    uncovered pixel's observed point must be to a part's surfels to keep its fallback label."""
    with torch.no_grad():
        means = scene.means.detach().float()
        quats = scene.quats.detach().float()
        quats = quats / quats.norm(dim=1, keepdim=True).clamp_min(1e-12)
        scales = scene.log_scales.detach().float().exp()
        opac = torch.sigmoid(scene.opacity_logits.detach().float())
        part = scene.part.detach()
    L = len(parts) + 1
    part = part.clamp(0, L - 1)
    Ts = {k: pm.transforms() for k, pm in enumerate(parts, start=1)}
    from scipy.spatial import cKDTree

    trees = {k: cKDTree(means[part == k].cpu().numpy().astype(np.float64)) for k in Ts if bool((part == k).any())}
    out, total = [], {}
    for i in range(len(depths)):
        mu, qu = pose_scene(means, quats, part, {k: T[i] for k, T in Ts.items()})
        view = torch.as_tensor(np.linalg.inv(c2w[i]), dtype=torch.float32, device=means.device)
        K = torch.as_tensor(Ks[i], dtype=torch.float32, device=means.device)
        W, D, N = label_weights(mu, qu, scales, opac, part, L, view, K, width, height, backend)
        depth = np.asarray(depths[i], np.float32)
        near = near_part(trees, {k: T[i] for k, T in Ts.items()}, np.asarray(Ks[i], np.float64), c2w[i], depth,
                         near_radius)
        lab, st = labels_from_render(W, D, N, np.asarray(Ks[i], np.float64), depth,
                                     None if fallback is None else fallback[i], near=near, **rule)
        out.append(lab)
        for k, v in st.items():
            total[k] = total.get(k, 0) + v
    return out, total


def capture_labels(cap, scene, parts: list, fallback: list | None = None, **kw) -> tuple[list[np.ndarray], dict]:
    """render_labels at a Capture's full resolution with its cameras and depth."""
    n = cap.num_frames
    Ks = np.stack([cap.K_of(i) for i in range(n)])
    return render_labels(scene, parts, Ks, cap.c2w_cv, [cap.depth(i) for i in range(n)], cap.width, cap.height,
                         fallback, **kw)
