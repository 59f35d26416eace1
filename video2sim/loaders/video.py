"""A plain video file (.mp4/.mov/...) or an image folder -> DESIGN.md capture.

Intrinsics come from ``intrinsics="fx,fy,cx,cy"`` (pixels, continuous coordinates: a centred
principal point is cx = W/2) or ``fov=DEG`` (horizontal field of view; square pixels, centred
principal point); without either the conversion stops with a UserError naming both flags.

Depth comes from ``depth_model="model.onnx"``, a Depth-Anything-V2-style network: input float
``[B, 3, H, W]``, RGB / 255 normalised with the ImageNet mean/std, H and W multiples of 14 (the
short side ``input_size``, default 518, unless the model fixes its input size); output ``[B, H, W]``
(or ``[B, 1, H, W]``) relative disparity (``depth_kind="disparity"``) or metric depth in metres
(``"metric"``). Tensor names are read from the onnxruntime session. The prediction is resized
back to the frame size and aligned **per frame** to metric scale by a RANSAC scale-shift fit in
disparity space (1/z_anchor ~= s * d + b; for metric models d = 1/z_pred) against anchors:
- sensor depth (``sensor_depth=DIR`` of 16-bit millimetre PNGs, one per frame, any resolution), or
- without sensor depth, sparse SfM/PnP points: frame 0 is aligned to points triangulated from a
  two-view essential-matrix fit (USAC_MAGSAC) against a later frame; each later frame is
  registered by SIFT + PnP against the keyframes' aligned depth (video2sim.poses) and its
  disparity fitted to the PnP inliers' depths. Scale is then the two-view baseline's (arbitrary,
  ``metric_scale: false`` in transforms.json) unless the model is metric, in which case frame 0 keeps
  the model's metric scale and later frames are fitted to it.
Poses are estimated (frame-to-model ICP on the aligned depth with sensor anchors, else the PnP
chain above); without ``depth_model`` and without sensor depth the conversion is a UserError.
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from video2sim.errors import UserError
from video2sim.geometry import intrinsic_matrix
from video2sim.loaders._common import IMAGE_EXTS, VIDEO_EXTS, CaptureWriter, read_image, read_png16, read_video_frames

IMAGENET_MEAN = np.array([0.485, 0.456, 0.406], dtype=np.float32)
IMAGENET_STD = np.array([0.229, 0.224, 0.225], dtype=np.float32)


def is_video_file(path: Path) -> bool:
    return path.is_file() and path.suffix.lower() in VIDEO_EXTS


def is_image_folder(path: Path) -> bool:
    return path.is_dir() and any(p.suffix.lower() in IMAGE_EXTS for p in path.iterdir())


def parse_intrinsics(intrinsics: str | None, fov: float | None, w: int, h: int) -> np.ndarray:
    """[3, 3] K from ``"fx,fy,cx,cy"`` or a horizontal field of view in degrees."""
    if intrinsics is not None:
        try:
            fx, fy, cx, cy = (float(v) for v in str(intrinsics).split(","))
        except ValueError:
            raise UserError(f"--intrinsics {intrinsics!r} is not 'fx,fy,cx,cy' (four numbers, pixels)") from None
        if fx <= 0 or fy <= 0:
            raise UserError(f"--intrinsics {intrinsics!r}: focal lengths must be positive")
        return intrinsic_matrix(fx, fy, cx, cy)
    if fov is not None:
        if not 1.0 < float(fov) < 179.0:
            raise UserError(f"--fov {fov} is not a horizontal field of view in degrees (1..179)")
        f = w / (2 * np.tan(np.radians(float(fov)) / 2))
        return intrinsic_matrix(f, f, w / 2, h / 2)
    raise UserError("a plain video has no camera intrinsics: pass --intrinsics fx,fy,cx,cy or --fov DEG")


def read_frames(src: Path, max_frames: int | None = None, stride: int = 1) -> list[np.ndarray]:
    if src.is_dir():
        files = sorted(p for p in src.iterdir() if p.suffix.lower() in IMAGE_EXTS)
        if not files:
            raise UserError(f"{src} holds no images ({', '.join(IMAGE_EXTS)}): pass an image folder or a video file")
        files = files[::stride][:max_frames]
        frames = [read_image(p) for p in files]
    else:
        frames = read_video_frames(src, None if max_frames is None else max_frames * stride)[::stride][:max_frames]
    sizes = {f.shape[:2] for f in frames}
    if len(sizes) > 1:
        raise UserError(f"{src}: frames have different sizes {sorted(sizes)}: resize them to one size")
    return frames


# ------------------------------------------------------------------------------- depth network


class DepthNet:
    """An ONNX depth model (onnxruntime), see the module docstring."""

    def __init__(self, path: str | Path, kind: str = "disparity", input_size: int = 518):
        import onnxruntime as ort

        if kind not in ("disparity", "metric"):
            raise UserError(f"--depth-kind {kind!r}: choose disparity or metric")
        path = Path(path)
        if not path.is_file():
            raise UserError(f"--depth-model {path} does not exist: pass an .onnx depth model file")
        try:
            self.sess = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
        except Exception as exc:  # onnxruntime raises its own untyped errors for bad files
            raise UserError(f"--depth-model {path} is not a loadable ONNX model ({type(exc).__name__}): "
                            "export the model to ONNX again") from None
        inp = self.sess.get_inputs()[0]
        self.input_name = inp.name
        self.output_name = self.sess.get_outputs()[0].name
        shape = list(inp.shape)
        if len(shape) != 4:
            raise UserError(f"--depth-model input {inp.name} has shape {shape}: expected [B, 3, H, W]")
        self.fixed_hw = (shape[2], shape[3]) if all(isinstance(v, int) for v in shape[2:]) else None
        self.kind = kind
        self.input_size = int(input_size)

    def _net_size(self, h: int, w: int) -> tuple[int, int]:
        if self.fixed_hw is not None:
            return self.fixed_hw
        s = self.input_size / min(h, w)
        return (max(14, int(round(h * s / 14)) * 14), max(14, int(round(w * s / 14)) * 14))

    def __call__(self, rgb: np.ndarray) -> np.ndarray:
        """uint8 [H, W, 3] -> float [H, W] network output (disparity or metres) at the frame size."""
        h, w = rgb.shape[:2]
        nh, nw = self._net_size(h, w)
        x = cv2.resize(rgb, (nw, nh), interpolation=cv2.INTER_CUBIC if nw > w else cv2.INTER_AREA)
        x = (x.astype(np.float32) / 255.0 - IMAGENET_MEAN) / IMAGENET_STD
        x = np.ascontiguousarray(x.transpose(2, 0, 1)[None])  # [1, 3, nh, nw]
        y = np.asarray(self.sess.run([self.output_name], {self.input_name: x})[0], dtype=np.float32)
        y = y.reshape(y.shape[-2], y.shape[-1])
        return cv2.resize(y, (w, h), interpolation=cv2.INTER_LINEAR).astype(np.float64)

    def disparity(self, rgb: np.ndarray) -> np.ndarray:
        """[H, W] disparity-like prediction (metric models: 1 / depth); NaN where invalid. Relative
        disparity is any affine function of 1/z, so its values may be negative."""
        y = self(rgb)
        if self.kind == "metric":
            return np.where(y > 1e-6, 1.0 / np.maximum(y, 1e-6), np.nan)
        return np.where(np.isfinite(y), y, np.nan)


# ------------------------------------------------------------------------ scale-shift alignment


def fit_scale_shift(pred_disp: np.ndarray, target_depth: np.ndarray, rng: np.random.Generator | None = None,
                    iters: int = 200, rel_tol: float = 0.03) -> tuple[float, float, np.ndarray]:
    """RANSAC fit of ``1 / target_depth ~= s * pred_disp + b`` in disparity space.

    pred_disp [M], target_depth [M] metres (> 0). Residuals are relative (|s d + b - t| / t), the
    final fit is least squares on the inliers weighted by 1/t^2. Returns (s, b, inliers [M] bool)."""
    rng = np.random.default_rng(0) if rng is None else rng
    ok = np.isfinite(pred_disp) & np.isfinite(target_depth) & (target_depth > 0)
    d, t = pred_disp[ok].astype(np.float64), 1.0 / target_depth[ok].astype(np.float64)
    if len(d) < 4 or np.ptp(d) <= 0:
        raise UserError(f"only {len(d)} usable depth anchors (or a constant prediction): the depth model and the "
                        "anchors do not overlap; check --depth-model / --sensor-depth")
    best, best_n = (1.0, 0.0), -1
    for _ in range(iters):
        a, b_ = rng.choice(len(d), 2, replace=False)
        if abs(d[a] - d[b_]) < 1e-9 * max(abs(d[a]), 1e-12):
            continue
        s = (t[a] - t[b_]) / (d[a] - d[b_])
        b = t[a] - s * d[a]
        if s <= 0:
            continue
        n_in = int((np.abs(s * d + b - t) < rel_tol * t).sum())
        if n_in > best_n:
            best, best_n = (s, b), n_in
    s, b = best
    inl = np.abs(s * d + b - t) < rel_tol * t
    for _ in range(3):
        if inl.sum() < 3:
            break
        wgt = 1.0 / t[inl]
        A = np.stack([d[inl], np.ones(inl.sum())], 1) * wgt[:, None]
        s, b = np.linalg.lstsq(A, t[inl] * wgt, rcond=None)[0]
        inl = np.abs(s * d + b - t) < rel_tol * t
    full = np.zeros(ok.shape, bool)
    full[np.flatnonzero(ok)] = inl
    return float(s), float(b), full


def disparity_to_depth(disp: np.ndarray, s: float, b: float, max_depth: float = 50.0) -> np.ndarray:
    """Aligned depth [H, W] = 1 / (s d + b); 0 where that is not a positive depth below max_depth."""
    a = s * np.nan_to_num(disp, nan=-np.inf) + b
    return np.where(a > 1.0 / max_depth, 1.0 / np.maximum(a, 1e-12), 0.0)


def _two_view_anchor(frames: list[np.ndarray], K: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Sparse points of frame 0 from an essential-matrix fit with the most distant usable frame:
    pixels uv [M, 2] (continuous) and their frame-0 depths z [M] (arbitrary common scale)."""
    from video2sim.poses import _sift

    uv0, d0 = _sift(frames[0], None, 3000)
    matcher = cv2.BFMatcher(cv2.NORM_L2)
    for j in range(len(frames) - 1, 0, -1):
        uvj, dj = _sift(frames[j], None, 3000)
        if d0 is None or dj is None:
            continue
        pairs = [m[0] for m in matcher.knnMatch(d0, dj, k=2) if len(m) == 2 and m[0].distance < 0.75 * m[1].distance]
        if len(pairs) < 30:
            continue
        p0 = np.array([uv0[m.queryIdx] for m in pairs])
        pj = np.array([uvj[m.trainIdx] for m in pairs])
        E, inl = cv2.findEssentialMat(p0, pj, K, method=cv2.USAC_MAGSAC, prob=0.999, threshold=1.0)
        if E is None or E.shape != (3, 3):
            continue
        n_ok, R, t, inl2 = cv2.recoverPose(E, p0, pj, K, mask=inl.copy())
        if n_ok < 30:
            continue
        good = inl2.ravel() > 0
        P0 = K @ np.hstack([np.eye(3), np.zeros((3, 1))])
        Pj = K @ np.hstack([R, t])
        X = cv2.triangulatePoints(P0, Pj, p0[good].T, pj[good].T)
        X = (X[:3] / X[3]).T  # [M, 3] in camera 0
        # parallax check: the triangulation angle must be informative
        ray0 = X / np.linalg.norm(X, axis=1, keepdims=True)
        cj = -R.T @ t[:, 0]
        rayj = (X - cj) / np.linalg.norm(X - cj, axis=1, keepdims=True)
        ang = np.degrees(np.arccos(np.clip((ray0 * rayj).sum(1), -1, 1)))
        keep = (X[:, 2] > 0) & (ang > 1.0)
        if keep.sum() >= 20:
            return p0[good][keep], X[keep, 2]
    raise UserError("no frame pair has enough parallax to fix the depth scale: pass --sensor-depth, a metric "
                    "--depth-model with --depth-kind metric, or a video with more camera motion")


def convert(src: str | Path, out: Path, intrinsics: str | None = None, fov: float | None = None,
            depth_model: str | Path | None = None, depth_kind: str = "disparity", input_size: int = 518,
            sensor_depth: str | Path | None = None, max_frames: int | None = None, stride: int = 1,
            progress: bool = False) -> None:
    src = Path(src)
    frames = read_frames(src, max_frames, stride)
    h, w = frames[0].shape[:2]
    K = parse_intrinsics(intrinsics, fov, w, h)
    sensor = None
    if sensor_depth is not None:
        sd = Path(sensor_depth)
        files = sorted(p for p in sd.iterdir() if p.suffix.lower() == ".png") if sd.is_dir() else []
        files = files[::stride][:len(frames)] if files else files
        if len(files) < len(frames):
            raise UserError(f"--sensor-depth {sd} holds {len(files)} depth PNGs for {len(frames)} frames: "
                            "pass one 16-bit millimetre PNG per frame")
        sensor = []
        sensor_native = True
        for p in files:
            d = read_png16(p).astype(np.float64) / 1000.0
            if d.ndim != 2:
                raise UserError(f"{p} is not a single-channel 16-bit depth PNG: pass millimetre depth maps")
            if d.shape != (h, w):
                if abs(d.shape[1] / d.shape[0] - w / h) > 0.01 * w / h:
                    raise UserError(f"{p} is {d.shape[1]}x{d.shape[0]}, frames are {w}x{h} (different aspect "
                                    "ratio): pass depth of the same field of view")
                d = cv2.resize(d, (w, h), interpolation=cv2.INTER_NEAREST)
                sensor_native = False
            sensor.append(d)
    else:
        sensor_native = False
    if depth_model is None and sensor is None:
        raise UserError("a plain video has no depth: pass --depth-model model.onnx (Depth-Anything-V2 style) "
                        "or --sensor-depth DIR")
    from video2sim import poses as P

    meta: dict = {"metric_scale": True}
    if depth_model is None:
        depths = sensor
        fits = None
    else:
        net = DepthNet(depth_model, depth_kind, input_size)
        disp = [net.disparity(f) for f in frames]
        if sensor is not None:
            depths, fits = [], []
            for i in range(len(frames)):
                m = (sensor[i] > 0) & np.isfinite(disp[i])
                s, b, inl = fit_scale_shift(disp[i][m], sensor[i][m], np.random.default_rng(i))
                fits.append({"scale": s, "shift": b, "inlier_fraction": float(inl.mean())})
                depths.append(disparity_to_depth(disp[i], s, b))
        else:
            depths, fits = None, [None] * len(frames)
    if depths is not None:
        # register on the sensor depth where it has the frames' resolution; an upsampled (blocky) sensor
        # map biased ICP by ~2.5 cm in tests, so then the aligned dense depth is used instead
        res = P.estimate_poses_rgbd(frames, sensor if sensor_native else depths, K)
    else:
        if depth_kind == "metric":
            anchor = None  # frame 0 keeps the model's metric scale
        else:
            anchor = _two_view_anchor(frames, K)
            meta["metric_scale"] = False

        def align(i, uv, z):
            if i == 0 and anchor is None:
                fits[0] = {"scale": 1.0, "shift": 0.0, "inlier_fraction": 1.0}
                return disparity_to_depth(disp[0], 1.0, 0.0)
            if i == 0:
                uv, z = anchor
            px = np.clip(np.floor(uv).astype(int), 0, [w - 1, h - 1])
            dpred = disp[i][px[:, 1], px[:, 0]]
            s, b, inl = fit_scale_shift(dpred, z, np.random.default_rng(i))
            fits[i] = {"scale": s, "shift": b, "inlier_fraction": float(inl.mean())}
            return disparity_to_depth(disp[i], s, b)

        res = P.estimate_poses_rgb(frames, K, [None] * len(frames), align=align, keyframe_every=2)
        depths = res.depths
    writer = CaptureWriter(out)
    for i, f in enumerate(frames):
        extra = {} if fits is None or fits[i] is None else {"depth_alignment": fits[i]}
        writer.add(f, depths[i], K, res.c2w_gl[i], **extra)
    meta["source"] = {"kind": "image_folder" if src.is_dir() else "video", "path": str(src),
                      "depth_model": None if depth_model is None else str(depth_model),
                      "depth_kind": depth_kind if depth_model is not None else "sensor",
                      "sensor_depth": None if sensor_depth is None else str(sensor_depth),
                      "poses": "estimated: " + ("frame-to-model ICP" if sensor is not None else "SIFT + PnP")}
    writer.finish(**meta)
