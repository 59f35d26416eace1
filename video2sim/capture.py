"""The capture format of DESIGN.md (nerfstudio ``transforms.json``): reader and writer.

Other input kinds (Stray, Record3D, Polycam, plain video) are converted into this form
by their loaders; everything downstream reads a :class:`Capture`.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from PIL import Image

from video2sim.depth_align import scale_shift
from video2sim.errors import UserError, read_json
from video2sim.geometry import gl_to_cv, intrinsic_matrix


@dataclass
class Capture:
    root: Path
    width: int
    height: int
    K: np.ndarray  # [3, 3], continuous pixel coordinates (see geometry.py)
    image_paths: list[Path]
    depth_paths: list[Path | None]
    depth_unit_scale_factor: float
    c2w_gl: np.ndarray | None  # [N, 4, 4] camera-to-world, OpenGL axes, or None
    meta: dict = field(default_factory=dict)
    Ks: np.ndarray | None = None  # [N, 3, 3] per-frame intrinsics when frames override them, else None
    depth_fix: np.ndarray | None = None  # [N, 2] per-frame disparity (scale, shift) that depth() applies: the
    # analysis' re-alignment of drifting (monocular) depth, depth_align.py; None = the files as they are

    @property
    def num_frames(self) -> int:
        return len(self.image_paths)

    def K_of(self, i: int) -> np.ndarray:
        """[3, 3] intrinsics of frame ``i`` (per-frame fl_x/fl_y/cx/cy override the top level)."""
        return self.K if self.Ks is None else self.Ks[i]

    @property
    def c2w_cv(self) -> np.ndarray | None:
        """[N, 4, 4] camera-to-world in OpenCV axes."""
        return None if self.c2w_gl is None else gl_to_cv(self.c2w_gl)

    def image(self, i: int) -> np.ndarray:
        """uint8 [H, W, 3]."""
        img = np.asarray(Image.open(self.image_paths[i]).convert("RGB"))
        if img.shape[:2] != (self.height, self.width):
            raise UserError(
                f"{self.image_paths[i]} is {img.shape[1]}x{img.shape[0]}, transforms.json says "
                f"{self.width}x{self.height}: fix w/h in transforms.json or resize the frames"
            )
        return img

    def depth(self, i: int) -> np.ndarray:
        """float32 [H, W] z-depth in metres; 0 marks invalid pixels (NaN/inf are mapped to 0)."""
        p = self.depth_paths[i]
        if p is None:
            raise UserError(f"frame {i} has no depth_file_path: add depth or pass --depth-model")
        if p.suffix == ".npy":
            d = np.load(p).astype(np.float32)
        else:
            d = np.asarray(Image.open(p)).astype(np.float32) * self.depth_unit_scale_factor
        d[~np.isfinite(d)] = 0.0
        if d.shape != (self.height, self.width):
            raise UserError(
                f"depth {p.name} is {d.shape[1]}x{d.shape[0]} but images are "
                f"{self.width}x{self.height}: resample depth to the image size"
            )
        if self.depth_fix is not None:
            d = scale_shift(d, *self.depth_fix[i])
        return d

    @property
    def ground_truth(self) -> dict | None:
        p = self.root / "ground_truth.json"
        return json.loads(p.read_text()) if p.exists() else None

    def gt_mask(self, i: int) -> np.ndarray:
        """Ground-truth label map [H, W] (0 static, k = part k) of a synthetic capture."""
        return read_label_map(self.root / "masks" / f"{i:05d}.png")


def read_label_map(path: Path) -> np.ndarray:
    return np.asarray(Image.open(path)).astype(np.int32)


def write_label_map(path: Path, labels: np.ndarray) -> None:
    dtype = np.uint8 if labels.max(initial=0) < 256 else np.uint16
    Image.fromarray(labels.astype(dtype)).save(path)


def write_depth_png(path: Path, depth_m: np.ndarray, scale: float = 0.001) -> None:
    """float metres -> 16-bit PNG in units of ``scale`` metres (0 = invalid)."""
    q = np.round(np.nan_to_num(depth_m, nan=0.0, posinf=0.0) / scale)
    Image.fromarray(np.clip(q, 0, 65535).astype(np.uint16)).save(path)


def load_transforms(root: str | Path) -> Capture:
    """Read a ``transforms.json`` capture folder."""
    root = Path(root)
    tf = root / "transforms.json"
    if not root.is_dir():
        raise UserError(f"{root} is not a folder: pass a capture folder that holds transforms.json")
    if not tf.exists():
        raise UserError(f"{root} has no transforms.json: pass a capture folder (see DESIGN.md 'Capture')")
    meta = read_json(tf, "fix or regenerate it")
    frames = meta.get("frames") or []
    intr_keys = ("fl_x", "fl_y", "cx", "cy", "w", "h")
    # a key missing at the top level is fine when every frame gives it (nerfstudio per-frame intrinsics)
    missing = [k for k in intr_keys if k not in meta and not (frames and all(k in fr for fr in frames))]
    if missing:
        raise UserError(f"{tf} lacks intrinsics {missing}: add fl_x, fl_y, cx, cy, w, h (pinhole, pixels)")
    if not frames:
        raise UserError(f"{tf} lists no frames: add frames[] with file_path entries")
    images, depths, poses = [], [], []
    for k, fr in enumerate(frames):
        if "file_path" not in fr:
            raise UserError(f"{tf}: frame {k} has no file_path")
        ip = root / fr["file_path"]
        if not ip.exists():
            raise UserError(f"{tf}: frame {k} image {fr['file_path']} does not exist")
        images.append(ip)
        depths.append(root / fr["depth_file_path"] if fr.get("depth_file_path") else None)
        poses.append(fr.get("transform_matrix"))
    has_pose = [p is not None for p in poses]
    if any(has_pose) and not all(has_pose):
        raise UserError(f"{tf}: only some frames have transform_matrix: give all frames a pose or none")
    c2w = np.asarray(poses, dtype=np.float64) if all(has_pose) else None
    per_frame = [{k: float(fr.get(k, meta.get(k))) for k in intr_keys} for fr in frames]
    sizes = {(int(p["w"]), int(p["h"])) for p in per_frame}
    if len(sizes) > 1:
        raise UserError(f"{tf}: frames have different sizes {sorted(sizes)}: resize all frames to one w x h")
    Ks = np.stack([intrinsic_matrix(p["fl_x"], p["fl_y"], p["cx"], p["cy"]) for p in per_frame])
    overrides = any(k in fr for fr in frames for k in intr_keys[:4])
    K = Ks[0] if overrides and not all(k in meta for k in intr_keys[:4]) else (
        intrinsic_matrix(meta["fl_x"], meta["fl_y"], meta["cx"], meta["cy"]))
    (w, h), = sizes
    return Capture(
        root=root,
        width=w,
        height=h,
        K=K,
        image_paths=images,
        depth_paths=depths,
        depth_unit_scale_factor=float(meta.get("depth_unit_scale_factor", 0.001)),
        c2w_gl=c2w,
        meta=meta,
        Ks=Ks if overrides else None,
    )
