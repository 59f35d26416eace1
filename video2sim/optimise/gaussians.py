"""Scene initialisation (paper Sec. 4.3 "Scene's 2D Gaussian Initialization"): one 2D
Gaussian per frame-0 depth pixel (at the render resolution) of the static region GS^0 and
of each segmented part GS^k; position = the point, uv-plane normal = the depth normal,
opacity / colour / scale as in 2DGS (scale = the pixel footprint). Static surface that
frame 0 does not see (outside its view or hidden behind a part) is added from later
frames. No densification or pruning of Gaussians happens afterwards."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from video2sim.geometry import backproject, project


@dataclass
class Frame:
    """One frame at the render resolution."""

    image: np.ndarray  # [h, w, 3] float in [0, 1]
    depth: np.ndarray  # [h, w] metres, 0 = invalid
    labels: np.ndarray  # [h, w] int, 0 static, k = part k
    K: np.ndarray  # [3, 3]
    c2w: np.ndarray  # [4, 4] OpenCV camera-to-world
    normal_cam: np.ndarray  # [h, w, 3] depth normals in camera axes, facing the camera (0 = invalid)


def resize_frame(image: np.ndarray, depth: np.ndarray, labels: np.ndarray, K: np.ndarray, c2w: np.ndarray,
                 factor: int) -> Frame:
    """uint8 image [H, W, 3], depth [H, W], labels [H, W] -> Frame at (W/factor, H/factor)."""
    import cv2

    img = image.astype(np.float32) / 255.0
    if factor > 1:
        h, w = depth.shape[0] // factor, depth.shape[1] // factor
        img = cv2.resize(img, (w, h), interpolation=cv2.INTER_AREA)
        depth = block_depth(depth, factor)[:h, :w]
        # labels: a pixel near the new pixel's centre (no blending across edges)
        labels = labels[factor // 2::factor, factor // 2::factor][:h, :w]
        K = K.copy()
        K[:2] /= factor
    return Frame(img, depth.astype(np.float32), labels.astype(np.int64), K, c2w, depth_normals(depth, K))


def block_depth(depth: np.ndarray, factor: int, max_range: float = 0.01) -> np.ndarray:
    """z-depth [H, W] -> [H / factor, W / factor]: the mean of each factor x factor block, which
    sits at the new pixel's centre (a single old pixel does not for even factors: it is off
    by a quarter of a new pixel, and so would be every Gaussian and normal built from it).
    Where a block holds invalid depth or spans a depth edge (range > max_range x depth), the
    old pixel nearest the new centre (no blending across edges)."""
    h, w = depth.shape[0] // factor, depth.shape[1] // factor
    b = depth[: h * factor, : w * factor].astype(np.float64).reshape(h, factor, w, factor).transpose(0, 2, 1, 3)
    b = b.reshape(h, w, factor * factor)  # [h, w, f*f]
    lo, hi = b.min(-1), b.max(-1)
    ok = (lo > 0) & (hi - lo <= max_range * hi)
    return np.where(ok, b.mean(-1), depth[factor // 2::factor, factor // 2::factor][:h, :w])


def depth_normals(depth: np.ndarray, K: np.ndarray) -> np.ndarray:
    """Camera-axes normals [H, W, 3] of a z-depth map [H, W] by central differences of the
    back-projected points, facing the camera; zero where a neighbour is invalid or across a
    depth jump (> 5 % of the depth)."""
    P = backproject(depth, K)
    dx = np.zeros_like(P)
    dy = np.zeros_like(P)
    dx[:, 1:-1] = P[:, 2:] - P[:, :-2]
    dy[1:-1] = P[2:] - P[:-2]
    n = np.cross(dx, dy)
    norm = np.linalg.norm(n, axis=-1, keepdims=True)
    n = np.where(norm > 1e-12, n / np.maximum(norm, 1e-12), 0.0)
    flip = (n * P).sum(-1) > 0
    n[flip] *= -1
    z = depth
    ok = z > 0
    jump = np.zeros_like(ok)
    for a, b in ((z[:, 2:], z[:, :-2]), (z[2:], z[:-2])):
        j = (np.abs(a - b) > 0.05 * np.maximum(a, b)) | (a <= 0) | (b <= 0)
        if a.shape[1] != z.shape[1]:
            jump[:, 1:-1] |= j
        else:
            jump[1:-1] |= j
    ok &= ~jump
    ok[0] = ok[-1] = False
    ok[:, 0] = ok[:, -1] = False
    return np.where(ok[..., None], n, 0.0).astype(np.float32)


def quat_from_normals(n: np.ndarray) -> np.ndarray:
    """Unit normals [M, 3] -> wxyz quaternions [M, 4] whose rotation maps z to n."""
    a = np.where(np.abs(n[:, :1]) < 0.9, np.array([[1.0, 0, 0]]), np.array([[0, 1.0, 0]]))
    x = np.cross(a, n)
    x /= np.linalg.norm(x, axis=1, keepdims=True)
    y = np.cross(n, x)
    R = np.stack([x, y, n], axis=2)  # columns
    return rotmat_to_quat(R)


def rotmat_to_quat(R: np.ndarray) -> np.ndarray:
    """[M, 3, 3] rotations -> wxyz unit quaternions [M, 4]."""
    from scipy.spatial.transform import Rotation

    xyzw = Rotation.from_matrix(R).as_quat()
    return np.concatenate([xyzw[:, 3:], xyzw[:, :3]], axis=1)


@dataclass
class GaussianScene:
    """Trainable 2DGS parameters (torch leaves) and each Gaussian's part (0 = GS^0)."""

    means: torch.Tensor  # [N, 3] world, frame-0 state
    quats: torch.Tensor  # [N, 4] wxyz, frame-0 state
    log_scales: torch.Tensor  # [N, 2]
    opacity_logits: torch.Tensor  # [N]
    colors: torch.Tensor  # [N, 3] rgb, or [N, (d+1)^2, 3] SH
    part: torch.Tensor  # [N] long
    sh_degree: int | None = None

    def params(self) -> dict:
        return {"means": self.means, "quats": self.quats, "scales": self.log_scales,
                "opacity": self.opacity_logits, "colors": self.colors}

    def save(self, path) -> None:
        """npz checkpoint: means [N,3], quats [N,4] wxyz, scales [N,2] (metres), opacities [N],
        colors, part [N] (frame-0 state; the part transforms are in analysis.json)."""
        np.savez_compressed(
            path, means=self.means.detach().cpu().numpy(), quats=self.quats.detach().cpu().numpy(),
            scales=self.log_scales.detach().exp().cpu().numpy(),
            opacities=torch.sigmoid(self.opacity_logits.detach()).cpu().numpy(),
            colors=self.colors.detach().cpu().numpy(), part=self.part.cpu().numpy(),
            sh_degree=-1 if self.sh_degree is None else self.sh_degree)


def _gaussians_of(frame: Frame, select: np.ndarray, scale_factor: float):
    """Pixels ``select`` [h, w] bool with valid depth and normal -> (xyz [M,3], normal [M,3],
    scale [M], rgb [M,3], labels [M]) in world coordinates."""
    ok = select & (frame.depth > 0) & (np.abs(frame.normal_cam).sum(-1) > 0)
    P = backproject(frame.depth, frame.K, frame.c2w)[ok]
    n = frame.normal_cam[ok] @ frame.c2w[:3, :3].T
    s = frame.depth[ok] / frame.K[0, 0] * scale_factor
    return P, n, s, frame.image[ok], frame.labels[ok]


def _part_from_best_frame(frames: list[Frame], k: int, T: np.ndarray, scale_factor: float):
    """Part k's Gaussians from the frame where its label is largest, moved back to frame 0
    by the inverse of its motion there (T [N, 4, 4]: frame 0 -> frame t)."""
    j = int(np.argmax([(f.labels == k).sum() for f in frames]))
    P, n, s, rgb, lab = _gaussians_of(frames[j], frames[j].labels == k, scale_factor)
    inv = np.linalg.inv(T[j])
    return P @ inv[:3, :3].T + inv[:3, 3], n @ inv[:3, :3].T, s, rgb, lab


def _unseen_at_frame0(f0: Frame, P: np.ndarray, margin: float) -> np.ndarray:
    """Points P [M, 3] that frame 0 does not show: outside its view or behind its depth by
    more than ``margin`` -> [M] bool."""
    h, w = f0.depth.shape
    uv, z = project(P, f0.K, f0.c2w)
    inside = (z > 0) & (uv[:, 0] >= 0) & (uv[:, 0] < w) & (uv[:, 1] >= 0) & (uv[:, 1] < h)
    unseen = ~inside
    px = np.floor(uv[inside]).astype(int)
    d0 = f0.depth[px[:, 1], px[:, 0]]
    unseen[np.flatnonzero(inside)] = (d0 <= 0) | (d0 < z[inside] - margin)
    return unseen


def _novel(P: np.ndarray, keys: set, voxel: float) -> np.ndarray:
    """[M] bool: points of P [M, 3] whose voxel held no Gaussian before this call; their voxels
    join ``keys``."""
    kk = list(map(tuple, np.floor(P / voxel).astype(np.int64)))
    new = np.array([k not in keys for k in kk], bool)
    keys.update(k for k, n in zip(kk, new) if n)
    return new


def init_scene(frames: list[Frame], num_parts: int, cfg, device="cpu",
               part_transforms: dict[int, np.ndarray] | None = None) -> tuple[GaussianScene, dict]:
    """GS^0..GS^K from frame 0 (+ later frames' unseen static surface; + for a part with
    fewer than ``cfg.part_min_frame0`` frame-0 Gaussians, those of the frame that shows it
    most, moved back by ``part_transforms[k]`` [N, 4, 4], the init's motion). Returns the
    scene and stats {"frame0": n, "later": n, "part_later": n}."""
    f0 = frames[0]
    P, n, s, rgb, lab = _gaussians_of(f0, np.ones_like(f0.depth, bool), cfg.scale_factor)
    lab = np.where(lab <= num_parts, lab, 0)
    n_part = 0
    for k, T in (part_transforms or {}).items():
        if (lab == k).sum() < cfg.part_min_frame0:
            got = _part_from_best_frame(frames, k, T, cfg.scale_factor)
            P, n, s, rgb, lab = (np.concatenate([a, b]) for a, b in zip((P, n, s, rgb, lab), got))
            n_part += len(got[0])
    extra = [np.zeros((0, 3)), np.zeros((0, 3)), np.zeros(0), np.zeros((0, 3))]  # xyz, normal, scale, rgb
    n_later = 0
    if cfg.add_later_frames:
        voxel = float(np.median(s)) * 1.5
        keys = set(map(tuple, np.floor(P / voxel).astype(np.int64)))
        adds = []
        for j in range(cfg.later_frame_step, len(frames), cfg.later_frame_step):
            Pj, nj, sj, cj, lj = _gaussians_of(frames[j], frames[j].labels == 0, cfg.scale_factor)
            new = _unseen_at_frame0(f0, Pj, cfg.later_occlusion_margin)
            new[new] = _novel(Pj[new], keys, voxel)
            adds.append((Pj[new], nj[new], sj[new], cj[new]))
        if adds:
            extra = [np.concatenate([a[i] for a in adds]) for i in range(4)]
            n_later = len(extra[0])
    P = np.concatenate([P, extra[0]])
    n = np.concatenate([n, extra[1]])
    s = np.concatenate([s, extra[2]])
    rgb = np.concatenate([rgb, extra[3]])
    lab = np.concatenate([lab, np.zeros(n_later, np.int64)])
    if len(P) > cfg.max_gaussians:
        keep = np.random.default_rng(cfg.seed).choice(len(P), cfg.max_gaussians, replace=False)
        P, n, s, rgb, lab = P[keep], n[keep], s[keep], rgb[keep], lab[keep]
    n = n / np.linalg.norm(n, axis=1, keepdims=True)
    q = quat_from_normals(n)
    t = lambda a: torch.tensor(np.asarray(a), dtype=torch.float32, device=device)  # noqa: E731
    op = float(np.log(cfg.init_opacity / (1 - cfg.init_opacity)))
    if cfg.sh_degree is None:
        colors = t(rgb)
    else:
        colors = torch.zeros(len(P), (cfg.sh_degree + 1) ** 2, 3, device=device)
        colors[:, 0] = (t(rgb) - 0.5) / 0.28209479177387814
    scene = GaussianScene(t(P), t(q), t(np.log(np.c_[s, s])), torch.full((len(P),), op, device=device), colors,
                          torch.tensor(lab, dtype=torch.long, device=device), cfg.sh_degree)
    for v in scene.params().values():
        v.requires_grad_(True)
    return scene, {"frame0": int(len(P) - n_later - n_part), "later": int(n_later), "part_later": int(n_part)}


def load_frames(cap, labels: list[np.ndarray], factor: int) -> list[Frame]:
    """Every frame of a Capture at 1/factor resolution with the label maps [H, W] as segmentation."""
    c2w = cap.c2w_cv
    return [resize_frame(cap.image(i), cap.depth(i), labels[i], cap.K_of(i), c2w[i], factor)
            for i in range(cap.num_frames)]
