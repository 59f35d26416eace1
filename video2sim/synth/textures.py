"""Procedural surface textures for the synthetic scenes (PNG bytes for MuJoCo assets).

Optical flow needs texture, so most surfaces carry multi-scale value noise; some are
left deliberately low-texture (flat paint, dark glossy fronts) because real scenes have
them and the analysis must cope (DESIGN.md "Known hard parts").
"""

from __future__ import annotations

import io

import numpy as np
from PIL import Image

TEX_SIZE = 256  # pixels per texture tile


def _value_noise(rng: np.random.Generator, size: int, cells: int) -> np.ndarray:
    """Tileable smooth noise in [0, 1], [size, size], ``cells`` lattice cells per side."""
    lattice = rng.random((cells, cells))
    t = np.arange(size) * cells / size
    i0 = np.floor(t).astype(int)
    f = t - i0
    f = f * f * (3 - 2 * f)  # smoothstep
    i1 = (i0 + 1) % cells
    a = lattice[np.ix_(i0, i0)]
    b = lattice[np.ix_(i0, i1)]
    c = lattice[np.ix_(i1, i0)]
    d = lattice[np.ix_(i1, i1)]
    fy, fx = f[:, None], f[None, :]
    return (a * (1 - fx) + b * fx) * (1 - fy) + (c * (1 - fx) + d * fx) * fy


def fractal_noise(rng: np.random.Generator, size: int = TEX_SIZE, octaves: int = 5, base_cells: int = 4) -> np.ndarray:
    """Sum of value-noise octaves, normalised to [0, 1]."""
    out = np.zeros((size, size))
    amp, total = 1.0, 0.0
    for o in range(octaves):
        cells = min(base_cells * 2**o, size)
        out += amp * _value_noise(rng, size, cells)
        total += amp
        amp *= 0.6
    out /= total
    return (out - out.min()) / max(out.max() - out.min(), 1e-9)


def _colourise(n: np.ndarray, c0, c1, speckle: np.ndarray | None = None) -> np.ndarray:
    c0, c1 = np.asarray(c0, float), np.asarray(c1, float)
    img = c0 + n[..., None] * (c1 - c0)
    if speckle is not None:
        img = img * (0.85 + 0.3 * speckle[..., None])
    return np.clip(img * 255, 0, 255).astype(np.uint8)


def make_texture(kind: str, rng: np.random.Generator, colour) -> np.ndarray:
    """uint8 [S, S, 3] tileable texture. kinds: noise, wood, tiles, fabric, plaster, brushed."""
    colour = np.asarray(colour, float)
    s = TEX_SIZE
    if kind == "noise":
        n = fractal_noise(rng, s, 6, 4)
        return _colourise(n, colour * 0.45, np.minimum(colour * 1.5, 1), fractal_noise(rng, s, 3, 32))
    if kind == "wood":
        warp = fractal_noise(rng, s, 4, 4)
        y = np.arange(s)[:, None] / s
        rings = 0.5 + 0.5 * np.sin(2 * np.pi * (8 * y + 3.0 * warp))
        grain = fractal_noise(rng, s, 3, 64)
        n = 0.4 * rings + 0.35 * grain + 0.25 * fractal_noise(rng, s, 5, 8)
        return _colourise(n, colour * 0.55, np.minimum(colour * 1.3, 1))
    if kind == "tiles":
        n = fractal_noise(rng, s, 5, 8)
        img = _colourise(n, colour * 0.7, np.minimum(colour * 1.25, 1))
        g = s // 4
        img[::g, :, :] = (colour * 0.3 * 255).astype(np.uint8)
        img[:, ::g, :] = (colour * 0.3 * 255).astype(np.uint8)
        return img
    if kind == "fabric":
        n = fractal_noise(rng, s, 5, 16)
        u = np.arange(s)
        weave = 0.5 + 0.25 * (np.sin(u[:, None] * 1.6) + np.sin(u[None, :] * 1.6))
        return _colourise(0.6 * n + 0.4 * weave, colour * 0.5, np.minimum(colour * 1.4, 1))
    if kind == "plaster":  # low contrast: large blotches, faint speckle
        n = fractal_noise(rng, s, 4, 2)
        return _colourise(n, colour * 0.85, np.minimum(colour * 1.12, 1), fractal_noise(rng, s, 2, 64))
    if kind == "brushed":  # metal: horizontal streaks
        streak = rng.random(s)[:, None] * np.ones((1, s))
        n = 0.5 * streak + 0.5 * fractal_noise(rng, s, 4, 8)
        return _colourise(n, colour * 0.7, np.minimum(colour * 1.2, 1))
    raise ValueError(f"unknown texture kind {kind!r}")


def png_bytes(img: np.ndarray) -> bytes:
    buf = io.BytesIO()
    Image.fromarray(img).save(buf, format="PNG")
    return buf.getvalue()
