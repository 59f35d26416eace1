"""Depth and pose degradations of the synthetic captures. The exact models:

``exact``: the renderer's z-depth, only quantised to the 16-bit millimetre PNG.

``sensor`` (an RGB-D sensor / phone LiDAR): z' = z + N(0, sigma(z)), sigma(z) = 1 mm + 0.2 % * z,
  then pixels on depth discontinuities (a 3x3 neighbour differs by > 4 % of z) are
  dropped (0 = invalid), as ToF and stereo sensors do at edges.

``mono`` (what a monocular depth network gives after a global metric alignment), applied
  in disparity d = 1/z, in this order:
  1. blurred depth edges: d is Gaussian-blurred with sigma = 1.5 px (mixes foreground and
     background across discontinuities, like a network's smooth edges);
  2. smooth low-frequency distortion: d *= 1 + sum_k a_k cos(2 pi (f_k . x) + psi_k(t)),
     three planar waves of |f| <= 1.2 cycles per image width, amplitudes a_k ~ U(0.005, 0.015)
     (|sum| <= 4.5 %), phases drifting slowly over the video;
  3. per-frame scale/shift drift: d' = s_t d + b_t median(d), log s_t and b_t smooth random
     walks (steps N(0, 0.006) and N(0, 0.004)), clipped to |log s_t| <= 0.05, |b_t| <= 0.03;
  4. noise: z' = 1/d' * (1 + N(0, 0.005)).
  Frame 0 gets the same model (no frame is exact).
  Any of the four steps can be left out (``MonoDepthModel(..., off=...)``; ``synth --mono-off``,
  a bench scene's ``"mono_off"``) to measure what each costs the analysis. The random draws are
  made either way, so the steps left in are the very ones of the full model's capture.

``pose_noise`` (estimated camera poses): a smooth random walk per frame on the
  camera-to-world pose, rotation steps N(0, 0.05 deg) per axis clipped to 0.5 deg in total,
  translation steps N(0, 1 mm) per axis clipped to 1 cm; frame 0 is left exact (it fixes the gauge).
"""

from __future__ import annotations

import cv2
import numpy as np

from video2sim.geometry import rotation_about

DEPTH_MODES = ("exact", "sensor", "mono")
MONO_STEPS = ("blur", "waves", "drift", "noise")  # the steps of the ``mono`` model, in order


def sensor_depth(z: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    valid = z > 0
    out = z + rng.normal(0.0, 1.0, z.shape) * (0.001 + 0.002 * z)
    zmax = cv2.dilate(z, np.ones((3, 3), np.uint8))
    zmin = cv2.erode(np.where(valid, z, 1e3).astype(np.float32), np.ones((3, 3), np.uint8))
    edge = (zmax - zmin) > 0.04 * np.maximum(z, 1e-3)
    out[edge | ~valid] = 0.0
    return out.astype(np.float32)


class MonoDepthModel:
    """Stateful over a video: drift and distortion phases evolve frame to frame."""

    def __init__(self, rng: np.random.Generator, n_frames: int, shape: tuple[int, int], off=()):
        unknown = set(off) - set(MONO_STEPS)
        if unknown:
            raise ValueError(f"unknown mono depth steps {sorted(unknown)}: choose from {', '.join(MONO_STEPS)}")
        self.off = frozenset(off)
        self.rng = rng
        h, w = shape
        steps_s = rng.normal(0, 0.006, n_frames)
        steps_b = rng.normal(0, 0.004, n_frames)
        self.log_s = np.clip(np.cumsum(steps_s), -0.05, 0.05)
        self.b = np.clip(np.cumsum(steps_b), -0.03, 0.03)
        yy, xx = np.mgrid[0:h, 0:w].astype(np.float64) / w
        self.waves = []
        for _ in range(3):
            f = rng.uniform(-1.2, 1.2, 2)
            self.waves.append((rng.uniform(0.005, 0.015), f[0] * xx + f[1] * yy, rng.uniform(0, 2 * np.pi),
                               rng.uniform(-1.5, 1.5) / max(n_frames, 1)))

    def __call__(self, z: np.ndarray, i: int) -> np.ndarray:
        valid = z > 0
        d = np.where(valid, 1.0 / np.maximum(z, 1e-6), 0.0)
        if "blur" not in self.off:
            d = cv2.GaussianBlur(d, (0, 0), 1.5)
            wsum = cv2.GaussianBlur(valid.astype(np.float64), (0, 0), 1.5)
            d = np.where(wsum > 1e-3, d / np.maximum(wsum, 1e-3), 0.0)
        if "waves" not in self.off:
            distort = sum(a * np.cos(2 * np.pi * g + psi + dpsi * 2 * np.pi * i) for a, g, psi, dpsi in self.waves)
            d = d * (1.0 + distort)
        if "drift" not in self.off:
            med = np.median(d[valid]) if valid.any() else 1.0
            d = np.exp(self.log_s[i]) * d + self.b[i] * med
        out = np.where(valid & (d > 1e-6), 1.0 / np.maximum(d, 1e-6), 0.0)
        noise = self.rng.normal(0, 0.005, z.shape)  # drawn either way: the same stream with the step off
        if "noise" not in self.off:
            out *= 1.0 + noise
        return out.astype(np.float32)


def noisy_poses(c2w: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """[N, 4, 4] -> perturbed copy (frame 0 unchanged); model in the module docstring."""
    n = len(c2w)
    rot = np.cumsum(rng.normal(0, np.radians(0.05), (n, 3)), axis=0)
    rot[0] = 0
    norms = np.linalg.norm(rot, axis=1, keepdims=True)
    rot = rot * np.minimum(1.0, np.radians(0.5) / np.maximum(norms, 1e-12))
    tr = np.cumsum(rng.normal(0, 0.001, (n, 3)), axis=0)
    tr[0] = 0
    tn = np.linalg.norm(tr, axis=1, keepdims=True)
    tr = tr * np.minimum(1.0, 0.01 / np.maximum(tn, 1e-12))
    out = c2w.copy()
    for i in range(1, n):
        ang = np.linalg.norm(rot[i])
        R = rotation_about(rot[i] / ang, ang) if ang > 0 else np.eye(3)
        out[i, :3, :3] = R @ c2w[i, :3, :3]
        out[i, :3, 3] = c2w[i, :3, 3] + tr[i]
    return out
