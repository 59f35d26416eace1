"""Polycam raw-data exports -> DESIGN.md capture.

Layout (as read by nerfstudio's process_data/polycam_utils.py and ns-process-data polycam):
``keyframes/corrected_images/*.jpg`` + ``keyframes/corrected_cameras/*.json`` (preferred; the
undistorted set) or ``keyframes/images`` + ``keyframes/cameras``; ``keyframes/depth/*.png`` uint16
millimetres (lower resolution, e.g. 256x192); optional ``keyframes/confidence/*.png``. Files share
a numeric stem (a timestamp). Each camera JSON has ``fx, fy, cx, cy, width, height`` (image
resolution) and ``t_00 .. t_23``, the 3x4 camera-to-world matrix.

Axis convention (verified in nerfstudio polycam_utils.polycam_to_json): the matrix is used as a
nerfstudio (OpenGL camera axes: x right, y up, z back) camera-to-world after reordering the world
rows to (2, 0, 1), i.e. the camera axes are ARKit/OpenGL and the world is ARKit's y-up frame;
the reordering is exactly our ``ARKIT_WORLD_TO_ZUP``. nerfstudio does not say whether the
corrected cameras' principal point uses pixel centres at 0 or 0.5; we take the values as given.

Confidence maps: ARKit levels {0, 1, 2} are used as they are; maps in 0..255 are mapped to levels
by ``round(2 c / 255)`` (an assumption: Polycam does not document it). As for the other phone
formats, RGB is resized to the depth resolution with the intrinsics scaled.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from video2sim.errors import UserError
from video2sim.loaders._common import (
    IMAGE_EXTS, CaptureWriter, check_aspect, gl_pose_to_gl_zup, numeric_stem_sort, read_image, read_png16,
    resize_rgb, scaled_K,
)


def is_polycam_folder(path: Path) -> bool:
    kf = path / "keyframes"
    return path.is_dir() and kf.is_dir() and ((kf / "corrected_cameras").is_dir() or (kf / "cameras").is_dir())


def _camera(path: Path) -> tuple[np.ndarray, np.ndarray, tuple[int, int]]:
    try:
        cam = json.loads(path.read_text())
    except (json.JSONDecodeError, OSError) as exc:
        raise UserError(f"cannot read camera {path} ({exc}): re-export the Polycam raw data") from None
    keys = ["fx", "fy", "cx", "cy", "width", "height"] + [f"t_{r}{c}" for r in range(3) for c in range(4)]
    missing = [k for k in keys if k not in cam]
    if missing:
        raise UserError(f"camera {path} lacks {missing}: re-export the Polycam raw data")
    K = np.array([[cam["fx"], 0, cam["cx"]], [0, cam["fy"], cam["cy"]], [0, 0, 1.0]], dtype=np.float64)
    T = np.eye(4)
    T[:3] = [[cam[f"t_{r}{c}"] for c in range(4)] for r in range(3)]
    return K, T, (int(cam["width"]), int(cam["height"]))


def convert(src: str | Path, out: Path, min_confidence: int = 1, max_frames: int | None = None) -> None:
    src = Path(src)
    kf = src / "keyframes"
    if (kf / "corrected_images").is_dir() and (kf / "corrected_cameras").is_dir():
        img_dir, cam_dir = kf / "corrected_images", kf / "corrected_cameras"
    else:
        img_dir, cam_dir = kf / "images", kf / "cameras"
    if not img_dir.is_dir():
        raise UserError(f"{src} has no keyframes/corrected_images or keyframes/images: export Polycam 'raw data'")
    images = numeric_stem_sort([p for p in img_dir.iterdir() if p.suffix.lower() in IMAGE_EXTS and p.stem.isdigit()])
    if not images:
        raise UserError(f"{img_dir} holds no images: export Polycam 'raw data' with its keyframes")
    if max_frames is not None:
        images = images[:max_frames]
    depth_dir, conf_dir = kf / "depth", kf / "confidence"
    if not depth_dir.is_dir():
        raise UserError(f"{src} has no keyframes/depth: export from a LiDAR device, or use the video loader "
                        "with --depth-model")
    writer = CaptureWriter(out)
    for ip in images:
        cp = cam_dir / f"{ip.stem}.json"
        if not cp.exists():
            raise UserError(f"image {ip.name} has no camera {cp}: re-export the Polycam raw data")
        K_img, c2w, (W, H) = _camera(cp)
        rgb = read_image(ip)
        if rgb.shape[:2] != (H, W):
            raise UserError(f"{ip} is {rgb.shape[1]}x{rgb.shape[0]} but its camera says {W}x{H}: re-export")
        dp = depth_dir / f"{ip.stem}.png"
        if not dp.exists():
            raise UserError(f"image {ip.name} has no depth {dp}: re-export the Polycam raw data")
        d = read_png16(dp)
        if d.ndim != 2:
            raise UserError(f"{dp} is not a single-channel depth map: re-export the Polycam raw data")
        depth = d.astype(np.float64) / 1000.0
        h, w = depth.shape
        check_aspect((W, H), (w, h), str(ip))
        conf = None
        cfp = conf_dir / f"{ip.stem}.png"
        if cfp.exists():
            c = read_png16(cfp)
            c = c[..., 0] if c.ndim == 3 else c
            if c.shape != depth.shape:
                raise UserError(f"{cfp} is {c.shape[1]}x{c.shape[0]} but depth is {w}x{h}: re-export")
            conf = c.astype(np.uint8) if c.max(initial=0) <= 2 else np.round(c.astype(np.float64) * 2 / 255).astype(np.uint8)
            depth[conf < min_confidence] = 0.0
        writer.add(resize_rgb(rgb, w, h), depth, scaled_K(K_img, w / W, h / H), gl_pose_to_gl_zup(c2w),
                   confidence=conf)
    writer.finish(source={"kind": "polycam", "path": str(src), "images": img_dir.name,
                          "min_confidence": min_confidence, "world": "ARKit world rotated to z up"})
