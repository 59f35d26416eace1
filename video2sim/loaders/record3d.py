"""Record3D ``.r3d`` exports -> DESIGN.md capture.

An ``.r3d`` is a zip (verified against nerfstudio's process_data/record3d_utils.py and several
public readers, e.g. the R3DSemanticDataset loader and r3d_process.py):
- ``metadata``: JSON with ``K`` (9 numbers, **column-major**: ``reshape(3, 3).T`` is K) at the RGB
  resolution ``w x h``; depth resolution ``dw x dh``; ``poses``: one ``[qx, qy, qz, qw, tx, ty, tz]``
  per frame, **camera-to-world with ARKit/OpenGL camera axes** (x right, y up, z back; readers flip
  y and z of OpenCV-unprojected points before applying the pose) in ARKit's y-up world; optional
  ``perFrameIntrinsicCoeffs`` ``[fx, fy, cx, cy, ...]`` per frame (RGB resolution).
- ``rgbd/{i}.jpg`` RGB, ``rgbd/{i}.depth`` lzfse-compressed float32 metres ``[dh, dw]``,
  ``rgbd/{i}.conf`` lzfse-compressed uint8 ``[dh, dw]`` in {0, 1, 2}.

NaN/inf depth becomes 0 (invalid). As for Stray, RGB is resized to the depth resolution and the
intrinsics scaled; depth with confidence < ``min_confidence`` (default 1) is dropped.
"""

from __future__ import annotations

import io
import json
import zipfile
from pathlib import Path

import numpy as np
from PIL import Image

from video2sim.errors import UserError
from video2sim.loaders._common import CaptureWriter, check_aspect, gl_pose_to_gl_zup, quat_pose, resize_rgb, scaled_K


def is_r3d(path: Path) -> bool:
    return path.is_file() and path.suffix.lower() == ".r3d"


def _lzfse(data: bytes, what: str) -> bytes:
    import liblzfse

    try:
        return liblzfse.decompress(data)
    except (liblzfse.error, ValueError) as exc:
        raise UserError(f"{what} is not lzfse-compressed ({exc}): re-export the .r3d") from None


def convert(src: str | Path, out: Path, min_confidence: int = 1, max_frames: int | None = None) -> None:
    src = Path(src)
    try:
        zf = zipfile.ZipFile(src)
    except (zipfile.BadZipFile, OSError) as exc:
        raise UserError(f"{src} is not a Record3D .r3d archive ({exc}): export the recording as .r3d again") from None
    with zf:
        names = set(zf.namelist())
        if "metadata" not in names:
            raise UserError(f"{src} has no 'metadata' entry: not a Record3D .r3d export")
        try:
            meta = json.loads(zf.read("metadata"))
        except (json.JSONDecodeError, UnicodeDecodeError) as exc:
            raise UserError(f"{src}: metadata is not JSON ({exc}): re-export the .r3d") from None
        missing = [k for k in ("K", "w", "h", "dw", "dh", "poses") if k not in meta]
        if missing:
            raise UserError(f"{src}: metadata lacks {missing}: re-export with a LiDAR/TrueDepth 3D video")
        K_rgb = np.asarray(meta["K"], dtype=np.float64).reshape(3, 3).T
        W, H, dw, dh = int(meta["w"]), int(meta["h"]), int(meta["dw"]), int(meta["dh"])
        check_aspect((W, H), (dw, dh), str(src))
        poses = np.asarray(meta["poses"], dtype=np.float64)
        if poses.ndim != 2 or poses.shape[1] != 7:
            raise UserError(f"{src}: metadata poses are {poses.shape}, expected [N, 7] (qx qy qz qw tx ty tz)")
        per_frame_K = meta.get("perFrameIntrinsicCoeffs") or None
        n = len(poses) if max_frames is None else min(len(poses), max_frames)
        writer = CaptureWriter(out)
        for i in range(n):
            rgb_name = next((f"rgbd/{i}.{e}" for e in ("jpg", "jpeg", "png") if f"rgbd/{i}.{e}" in names), None)
            if rgb_name is None or f"rgbd/{i}.depth" not in names:
                raise UserError(f"{src}: frame {i} lacks rgbd/{i}.jpg or rgbd/{i}.depth: re-export the .r3d")
            try:
                rgb = np.asarray(Image.open(io.BytesIO(zf.read(rgb_name))).convert("RGB"))
            except OSError as exc:
                raise UserError(f"{src}: cannot read {rgb_name} ({exc}): re-export the .r3d") from None
            if rgb.shape[:2] != (H, W):
                raise UserError(f"{src}: {rgb_name} is {rgb.shape[1]}x{rgb.shape[0]}, metadata says {W}x{H}: "
                                "re-export the .r3d")
            raw = np.frombuffer(_lzfse(zf.read(f"rgbd/{i}.depth"), f"{src}:rgbd/{i}.depth"), dtype=np.float32)
            if raw.size != dw * dh:
                raise UserError(f"{src}: rgbd/{i}.depth holds {raw.size} values, metadata says {dw}x{dh}: "
                                "re-export the .r3d")
            depth = raw.reshape(dh, dw).astype(np.float64)
            depth[~np.isfinite(depth) | (depth < 0)] = 0.0
            conf = None
            if f"rgbd/{i}.conf" in names:
                c = np.frombuffer(_lzfse(zf.read(f"rgbd/{i}.conf"), f"{src}:rgbd/{i}.conf"), dtype=np.uint8)
                if c.size == dw * dh:
                    conf = c.reshape(dh, dw)
                    depth[conf < min_confidence] = 0.0
            K_i = K_rgb
            if per_frame_K is not None and i < len(per_frame_K):
                fx, fy, cx, cy = per_frame_K[i][:4]
                K_i = np.array([[fx, 0, cx], [0, fy, cy], [0, 0, 1.0]])
            q, t = poses[i, :4], poses[i, 4:]
            c2w_gl = gl_pose_to_gl_zup(quat_pose(q, t))
            writer.add(resize_rgb(rgb, dw, dh), depth, scaled_K(K_i, dw / W, dh / H), c2w_gl, confidence=conf)
    writer.finish(source={"kind": "record3d", "path": str(src), "rgb_size": [W, H],
                          "min_confidence": min_confidence, "world": "ARKit world rotated to z up"})
