"""Joint schedules over the video and the hand-held-like camera path."""

from __future__ import annotations

import numpy as np

from video2sim.geometry import look_at


def ease(t: np.ndarray, t0: float, t1: float) -> np.ndarray:
    """Smoothstep from 0 (t <= t0) to 1 (t >= t1)."""
    s = np.clip((t - t0) / max(t1 - t0, 1e-9), 0.0, 1.0)
    return s * s * (3 - 2 * s)


def schedule(n: int, sched: tuple) -> np.ndarray:
    """Joint values [n] for (q_start, q_end, t0, t1) over normalised time in [0, 1]."""
    q0, q1, t0, t1 = sched
    t = np.linspace(0.0, 1.0, n)
    return q0 + (q1 - q0) * ease(t, t0, t1)


def _smooth_noise(rng: np.random.Generator, n: int, dims: int, n_waves: int = 4) -> np.ndarray:
    """[n, dims] sum of low-frequency sinusoids with random phases, unit-ish amplitude."""
    t = np.linspace(0.0, 1.0, n)[:, None]
    out = np.zeros((n, dims))
    for k in range(n_waves):
        f = rng.uniform(0.5, 3.0)
        out += np.sin(2 * np.pi * f * t + rng.uniform(0, 2 * np.pi, dims)) / np.sqrt(n_waves)
    return out


def camera_path(rng: np.random.Generator, n: int, target: np.ndarray, radius: float) -> np.ndarray:
    """[n, 4, 4] camera-to-world (OpenCV axes): a slow sideways arc around ``target``
    with an elevated view and hand-held jitter (position +-1.5 cm, aim +-1 cm, roll +-1 deg)."""
    az0 = np.radians(rng.uniform(-28, -12)) * rng.choice([-1, 1])
    az1 = -az0 * rng.uniform(0.6, 1.0)
    el0, el1 = np.radians(rng.uniform(12, 28, 2))
    t = np.linspace(0.0, 1.0, n)
    s = ease(t, 0.0, 1.0) * 0.5 + t * 0.5
    az = az0 + (az1 - az0) * s
    el = el0 + (el1 - el0) * s
    r = radius * (1 + 0.06 * np.sin(2 * np.pi * t * rng.uniform(0.3, 0.8) + rng.uniform(0, 6.28)))
    jit = _smooth_noise(rng, n, 3) * 0.015
    aim = _smooth_noise(rng, n, 3) * 0.01
    roll = _smooth_noise(rng, n, 1)[:, 0] * np.radians(1.0)
    poses = np.zeros((n, 4, 4))
    for i in range(n):
        eye = target + r[i] * np.array([np.sin(az[i]) * np.cos(el[i]), -np.cos(az[i]) * np.cos(el[i]), np.sin(el[i])])
        poses[i] = look_at(eye + jit[i], target + aim[i], roll=roll[i])
    return poses
