"""Shared pieces of the loaders: writing a DESIGN.md capture folder atomically, ARKit frames.

Conventions every loader follows (checked by tests/test_loaders.py):
- Output is a ``transforms.json`` folder: ``images/NNNNN.png`` (lossless), ``depth/NNNNN.png``
  uint16 millimetres (``depth_unit_scale_factor`` 0.001, 0 = invalid), optional
  ``confidence/NNNNN.png`` (uint8, ARKit levels 0/1/2), poses camera-to-world in OpenGL axes.
- Phone captures (Stray, Record3D, Polycam) come in ARKit's world frame (gravity-aligned, y up).
  They are rotated into a z-up world (the synthetic scenes' convention, what a simulator's gravity
  expects) by ``ARKIT_WORLD_TO_ZUP``: new (x, y, z) = old (z, x, y). This is the same world
  permutation nerfstudio's polycam_utils applies to Polycam poses (rows 2, 0, 1).
"""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path

import cv2
import numpy as np
from PIL import Image

from video2sim.atomic import write_atomically
from video2sim.capture import write_depth_png
from video2sim.errors import UserError
from video2sim.geometry import GL_TO_CV

ARKIT_WORLD_TO_ZUP = np.array([[0.0, 0.0, 1.0, 0.0], [1.0, 0.0, 0.0, 0.0], [0.0, 1.0, 0.0, 0.0], [0.0, 0.0, 0.0, 1.0]])
IMAGE_EXTS = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff", ".webp")
VIDEO_EXTS = (".mp4", ".mov", ".m4v", ".avi", ".mkv", ".webm")


def quat_pose(q_xyzw: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Quaternion (x, y, z, w) [4] + translation [3] -> 4x4 (the quaternion need not be unit)."""
    from scipy.spatial.transform import Rotation

    q = np.asarray(q_xyzw, dtype=np.float64)
    n = np.linalg.norm(q)
    if not np.isfinite(n) or n < 1e-8:
        raise UserError(f"pose quaternion {q.tolist()} is zero or not finite: fix or drop that frame")
    T = np.eye(4)
    T[:3, :3] = Rotation.from_quat(q / n).as_matrix()
    T[:3, 3] = t
    return T


def scaled_K(K: np.ndarray, sx: float, sy: float) -> np.ndarray:
    """Intrinsics [3, 3] after resizing the image by (sx, sy). Continuous pixel coordinates
    (pixel centres at +0.5) scale exactly: u' = sx * u."""
    K2 = np.array(K, dtype=np.float64)
    K2[0] *= sx
    K2[1] *= sy
    K2[2] = [0.0, 0.0, 1.0]
    return K2


def resize_rgb(img: np.ndarray, w: int, h: int) -> np.ndarray:
    """uint8 [H, W, 3] -> [h, w, 3], area-averaged when shrinking."""
    if img.shape[:2] == (h, w):
        return img
    interp = cv2.INTER_AREA if w < img.shape[1] else cv2.INTER_LINEAR
    return cv2.resize(img, (w, h), interpolation=interp)


def check_aspect(rgb_wh: tuple[int, int], depth_wh: tuple[int, int], what: str) -> None:
    (W, H), (w, h) = rgb_wh, depth_wh
    if abs(W / H - w / h) > 0.01 * (w / h):
        raise UserError(
            f"{what}: RGB is {W}x{H} but depth is {w}x{h} (different aspect ratio): "
            "export RGB and depth of the same field of view"
        )


class CaptureWriter:
    """Accumulates frames and writes a DESIGN.md capture into ``root``."""

    def __init__(self, root: Path):
        self.root = Path(root)
        for sub in ("images", "depth", "confidence"):
            (self.root / sub).mkdir(parents=True, exist_ok=True)
        self.frames: list[dict] = []
        self.size: tuple[int, int] | None = None

    def add(self, rgb: np.ndarray, depth_m: np.ndarray | None, K: np.ndarray,
            c2w_gl: np.ndarray | None, confidence: np.ndarray | None = None, **extra) -> None:
        """rgb uint8 [H, W, 3]; depth_m float [H, W] metres (0/NaN = invalid); K [3, 3]; c2w_gl [4, 4]."""
        h, w = rgb.shape[:2]
        if self.size is None:
            self.size = (w, h)
        elif self.size != (w, h):
            raise UserError(f"frame {len(self.frames)} is {w}x{h}, earlier frames {self.size[0]}x{self.size[1]}: "
                            "all frames must have one size")
        i = len(self.frames)
        name = f"{i:05d}.png"
        Image.fromarray(np.ascontiguousarray(rgb[..., :3].astype(np.uint8))).save(self.root / "images" / name)
        fr: dict = {"file_path": f"images/{name}",
                    "fl_x": float(K[0, 0]), "fl_y": float(K[1, 1]), "cx": float(K[0, 2]), "cy": float(K[1, 2])}
        if depth_m is not None:
            if depth_m.shape != (h, w):
                raise UserError(f"frame {i}: depth is {depth_m.shape[1]}x{depth_m.shape[0]} but RGB is {w}x{h}: "
                                "resample depth to the RGB size")
            write_depth_png(self.root / "depth" / name, depth_m, 0.001)
            fr["depth_file_path"] = f"depth/{name}"
        if confidence is not None:
            Image.fromarray(confidence.astype(np.uint8)).save(self.root / "confidence" / name)
            fr["confidence_file_path"] = f"confidence/{name}"
        if c2w_gl is not None:
            fr["transform_matrix"] = np.asarray(c2w_gl, dtype=np.float64).tolist()
        fr.update(extra)
        self.frames.append(fr)

    def finish(self, **meta) -> Path:
        if not self.frames:
            raise UserError(f"no frames were converted into {self.root}: the input holds no usable frame")
        has_pose = [("transform_matrix" in f) for f in self.frames]
        if any(has_pose) and not all(has_pose):
            raise UserError("only some frames have a pose: fix the input's pose file (one pose per frame)")
        w, h = self.size
        f0 = self.frames[0]
        same = all(all(f[k] == f0[k] for k in ("fl_x", "fl_y", "cx", "cy")) for f in self.frames)
        top = {"camera_model": "PINHOLE", "fl_x": f0["fl_x"], "fl_y": f0["fl_y"], "cx": f0["cx"], "cy": f0["cy"],
               "w": w, "h": h, "depth_unit_scale_factor": 0.001}
        if same:  # one camera: keep the intrinsics at the top level only
            for f in self.frames:
                for k in ("fl_x", "fl_y", "cx", "cy"):
                    f.pop(k)
        for sub in ("depth", "confidence"):
            d = self.root / sub
            if d.exists() and not any(d.iterdir()):
                d.rmdir()
        top.update(meta)
        top["frames"] = self.frames
        (self.root / "transforms.json").write_text(json.dumps(top, indent=1))
        return self.root


def convert_atomically(out_dir: Path, convert: Callable[[Path], None]) -> Path:
    """Run ``convert(tmp)`` and rename the result to ``out_dir`` only when it succeeded, so a
    failed conversion never leaves a complete-looking capture (video2sim.atomic)."""
    return write_atomically(out_dir, convert)


def cv_pose_to_gl_zup(c2w_cv_arkit: np.ndarray) -> np.ndarray:
    """Camera-to-world [4, 4], OpenCV camera axes, ARKit world -> OpenGL axes, z-up world."""
    return ARKIT_WORLD_TO_ZUP @ c2w_cv_arkit @ GL_TO_CV


def gl_pose_to_gl_zup(c2w_gl_arkit: np.ndarray) -> np.ndarray:
    """Camera-to-world [4, 4], OpenGL camera axes, ARKit world -> OpenGL axes, z-up world."""
    return ARKIT_WORLD_TO_ZUP @ c2w_gl_arkit


def read_image(path: Path) -> np.ndarray:
    """uint8 [H, W, 3]; an unreadable file is a UserError naming it."""
    try:
        with Image.open(path) as im:
            return np.asarray(im.convert("RGB"))
    except (OSError, ValueError) as exc:
        raise UserError(f"cannot read image {path} ({exc}): replace or delete that frame") from None


def read_png16(path: Path) -> np.ndarray:
    """A depth/confidence PNG -> its integer array; unreadable -> UserError."""
    try:
        with Image.open(path) as im:
            return np.asarray(im)
    except (OSError, ValueError) as exc:
        raise UserError(f"cannot read {path} ({exc}): replace or delete that frame") from None


def numeric_stem_sort(paths: list[Path]) -> list[Path]:
    def key(p: Path):
        try:
            return (0, float(p.stem), p.name)
        except ValueError:
            return (1, 0.0, p.name)
    return sorted(paths, key=key)


def read_video_frames(path: Path, max_frames: int | None = None) -> list[np.ndarray]:
    """All frames of a video file as uint8 [H, W, 3] (imageio-ffmpeg)."""
    import imageio.v2 as iio

    frames = []
    try:
        reader = iio.get_reader(str(path), format="FFMPEG")
    except (OSError, RuntimeError, ValueError) as exc:
        raise UserError(f"cannot open video {path} ({exc}): pass an .mp4/.mov readable by ffmpeg") from None
    try:
        for fr in reader:
            frames.append(np.asarray(fr)[..., :3])
            if max_frames is not None and len(frames) >= max_frames:
                break
    except (OSError, RuntimeError, ValueError) as exc:
        if not frames:
            raise UserError(f"cannot decode video {path} ({exc}): re-encode it as H.264 .mp4") from None
    finally:
        reader.close()
    if not frames:
        raise UserError(f"video {path} has no frames: pass a non-empty video")
    return frames
