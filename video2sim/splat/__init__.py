"""2D Gaussian Splatting rasteriser (MonoMobility Sec. 4.1 uses 2DGS).

``render(means, quats, scales, opacities, colors, viewmat, K, width, height, ...)``
returns rgb / alpha / depth / normal / distortion / median_depth and is differentiable.
Backends: a C++ CPU kernel (default on CPU, compiled once and cached), the
pure-PyTorch reference (``reference.py``, the specification), and gsplat on CUDA.
"""

from .reference import quat_to_rotmat, render_reference
from .render import render
from .sh import eval_sh, sh_to_rgb

__all__ = ["render", "render_reference", "quat_to_rotmat", "eval_sh", "sh_to_rgb", "cpp_available"]


def cpp_available() -> bool:
    """True when the C++ kernel builds/loads on this machine (builds it on first call)."""
    from ._cpp import load_extension

    return load_extension() is not None
