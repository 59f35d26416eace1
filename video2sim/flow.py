"""Optical flow between consecutive frames: OpenCV DIS (MEDIUM) by default, or a
user-supplied ONNX model (RAFT-style: two images in, flow [B, 2, H, W] out)."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from video2sim.errors import UserError


def _gray(img: np.ndarray) -> np.ndarray:
    return cv2.cvtColor(img, cv2.COLOR_RGB2GRAY) if img.ndim == 3 else img


class DISFlow:
    """Dense inverse search, preset MEDIUM. ``__call__(a, b)`` -> flow [H, W, 2] (pixels, a -> b)."""

    def __init__(self, preset: int = cv2.DISOPTICAL_FLOW_PRESET_MEDIUM):
        self.dis = cv2.DISOpticalFlow_create(preset)

    def __call__(self, a: np.ndarray, b: np.ndarray) -> np.ndarray:
        return self.dis.calc(_gray(a), _gray(b), None)


class ONNXFlow:
    """A RAFT-style ONNX model with two image inputs [1, 3, H, W] (RGB, 0-255 float) and a
    flow output [1, 2, H, W]; tensor names are read from the session."""

    def __init__(self, path: str | Path):
        import onnxruntime as ort

        if not Path(path).exists():
            raise UserError(f"flow model {path} not found: pass --flow-model with an existing .onnx file")
        self.sess = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
        ins = self.sess.get_inputs()
        if len(ins) != 2:
            raise UserError(f"flow model {path} has {len(ins)} inputs, expected 2 (image1, image2)")
        self.names = [i.name for i in ins]

    def __call__(self, a: np.ndarray, b: np.ndarray) -> np.ndarray:
        def prep(x):
            return np.ascontiguousarray(x.astype(np.float32).transpose(2, 0, 1)[None])

        out = self.sess.run(None, {self.names[0]: prep(a), self.names[1]: prep(b)})[0]
        return np.ascontiguousarray(out[0].transpose(1, 2, 0)).astype(np.float32)


def make_flow(model: str | Path | None = None):
    return ONNXFlow(model) if model else DISFlow()


def sample(field: np.ndarray, pts: np.ndarray) -> np.ndarray:
    """Bilinear sample of field [H, W, C] at continuous pixel coordinates pts [N, 2]
    (pixel centres at +0.5) -> [N, C]; outside the image: border value."""
    x = pts[:, 0].astype(np.float32) - 0.5
    y = pts[:, 1].astype(np.float32) - 0.5
    out = cv2.remap(field.astype(np.float32), x.reshape(-1, 1), y.reshape(-1, 1), cv2.INTER_LINEAR,
                    borderMode=cv2.BORDER_REPLICATE)
    return out.reshape(len(pts), -1)
