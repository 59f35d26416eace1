"""Stray Scanner (iOS) folders -> DESIGN.md capture.

Format (strayrobots/scanner docs/format.md and its StrayScanner/Helpers/*.swift encoders):
``rgb.mp4`` (HEVC, typically 1920x1440), ``depth/NNNNNN.png`` uint16 millimetres at 256x192 (older
app versions wrote ``.npy``), ``confidence/NNNNNN.png`` uint8 in {0, 1, 2}, ``camera_matrix.csv``
3x3 K at the RGB resolution (ARKit ``camera.intrinsics``), ``odometry.csv`` with header
``timestamp, frame, x, y, z, qx, qy, qz, qw`` (newer versions append per-frame ``fx, fy, cx, cy``
at the RGB resolution, which then override camera_matrix.csv).

Pose convention, verified in the app's OdometryEncoder.swift: it writes ARKit's
``frame.camera.transform`` (camera-to-world, ARKit camera axes x right / y up / z back) rotated by
``q_AC = (1, 0, 0, 0)`` (180 deg about x) on the right, i.e. **camera-to-world with OpenCV camera
axes** (x right, y down, z forward) in ARKit's gravity-aligned y-up world. StrayVisualizer
(kekeblom/StrayVisualizer) uses the same rows directly as ``T_WC`` with Open3D's OpenCV pinhole.

Resolution: the RGB frames are resized (area averaging) to the depth resolution and the
intrinsics scaled by the same factors; depth is never upsampled (that would invent structure at
object edges, which is where the motion analysis looks). Depth with confidence below
``min_confidence`` (default 1) is written as 0 (invalid); the confidence maps are kept.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from video2sim.errors import UserError
from video2sim.loaders._common import (
    CaptureWriter, check_aspect, cv_pose_to_gl_zup, numeric_stem_sort, quat_pose, read_png16,
    read_video_frames, resize_rgb, scaled_K,
)


def is_stray_folder(path: Path) -> bool:
    return path.is_dir() and (path / "odometry.csv").is_file() and (path / "camera_matrix.csv").is_file()


def _read_odometry(path: Path) -> list[dict]:
    lines = [ln for ln in path.read_text().splitlines() if ln.strip()]
    if not lines:
        raise UserError(f"{path} is empty: re-export the Stray Scanner dataset")
    header = [h.strip().lower() for h in lines[0].split(",")]
    need = ["x", "y", "z", "qx", "qy", "qz", "qw"]
    if not all(k in header for k in need):  # headerless very old format: x, y, z, qx, qy, qz, qw
        header, body = need, lines
    else:
        body = lines[1:]
    rows = []
    for ln_no, ln in enumerate(body, start=2):
        cells = [c.strip() for c in ln.split(",")]
        row = {}
        for k, c in zip(header, cells):
            if c == "":
                continue
            try:
                row[k] = float(c)
            except ValueError:
                raise UserError(f"{path} line {ln_no}: {k}={c!r} is not a number: fix or re-export odometry.csv") from None
        missing = [k for k in need if k not in row]
        if missing:
            raise UserError(f"{path} line {ln_no} lacks {missing}: fix or re-export odometry.csv")
        rows.append(row)
    if not rows:
        raise UserError(f"{path} has a header but no poses: re-export the Stray Scanner dataset")
    return rows


def _depth_files(root: Path) -> list[Path]:
    d = root / "depth"
    files = [p for p in d.iterdir() if p.suffix in (".png", ".npy")] if d.is_dir() else []
    if not files:
        raise UserError(f"{root} has no depth/*.png: a Stray Scanner folder needs its depth/ frames (LiDAR device)")
    return numeric_stem_sort(files)


def convert(src: str | Path, out: Path, min_confidence: int = 1, max_frames: int | None = None) -> None:
    """Write the capture for Stray folder ``src`` into ``out`` (an empty folder)."""
    src = Path(src)
    if not (src / "rgb.mp4").is_file():
        raise UserError(f"{src} has no rgb.mp4: pass the Stray Scanner dataset folder itself")
    try:
        K_file = np.loadtxt(src / "camera_matrix.csv", delimiter=",", dtype=np.float64)
    except ValueError as exc:
        raise UserError(f"{src}/camera_matrix.csv is not a 3x3 CSV ({exc}): re-export it") from None
    if K_file.shape != (3, 3):
        raise UserError(f"{src}/camera_matrix.csv is {K_file.shape}, not 3x3: re-export it")
    odo = _read_odometry(src / "odometry.csv")
    depth_files = _depth_files(src)
    n = len(depth_files)
    if len(odo) != len(depth_files):
        raise UserError(f"{src}: odometry.csv has {len(odo)} poses but depth/ has {len(depth_files)} frames: "
                        "re-export the dataset (one pose per depth frame)")
    if max_frames is not None:
        n = min(n, max_frames)
    rgb_frames = read_video_frames(src / "rgb.mp4", max_frames=n)
    if len(rgb_frames) < n:
        raise UserError(f"{src}/rgb.mp4 decodes to {len(rgb_frames)} frames but there are {n} depth frames: "
                        "re-export the dataset")
    conf_dir = src / "confidence"
    writer = CaptureWriter(out)
    for i in range(n):
        dp = depth_files[i]
        if dp.suffix == ".npy":
            try:
                d_mm = np.load(dp)
            except (OSError, ValueError) as exc:
                raise UserError(f"cannot read {dp} ({exc}): replace or delete that frame") from None
        else:
            d_mm = read_png16(dp)
        if d_mm.ndim != 2:
            raise UserError(f"{dp} is not a single-channel depth map: re-export the dataset")
        depth = d_mm.astype(np.float64) / 1000.0
        h, w = depth.shape
        conf = None
        cp = conf_dir / f"{dp.stem}.png"
        if cp.exists():
            conf = read_png16(cp)
            if conf.ndim == 3:
                conf = conf[..., 0]
            if conf.shape != depth.shape:
                raise UserError(f"{cp} is {conf.shape[1]}x{conf.shape[0]} but depth is {w}x{h}: re-export the dataset")
            depth[conf < min_confidence] = 0.0
        rgb = rgb_frames[i]
        H, W = rgb.shape[:2]
        check_aspect((W, H), (w, h), f"{src}")
        row = odo[i]
        if all(k in row for k in ("fx", "fy", "cx", "cy")):
            K_rgb = np.array([[row["fx"], 0, row["cx"]], [0, row["fy"], row["cy"]], [0, 0, 1.0]])
        else:
            K_rgb = K_file
        K = scaled_K(K_rgb, w / W, h / H)
        c2w_cv = quat_pose([row["qx"], row["qy"], row["qz"], row["qw"]], [row["x"], row["y"], row["z"]])
        extra = {"time": row["timestamp"]} if "timestamp" in row else {}
        writer.add(resize_rgb(rgb, w, h), depth, K, cv_pose_to_gl_zup(c2w_cv),
                   confidence=None if conf is None else conf.astype(np.uint8), **extra)
    writer.finish(source={"kind": "stray", "path": str(src), "rgb_size": [int(W), int(H)],
                          "min_confidence": min_confidence, "world": "ARKit world rotated to z up"})
