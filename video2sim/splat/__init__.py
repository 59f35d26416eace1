"""2D Gaussian Splatting rasteriser (MonoMobility Sec. 4.1 uses 2DGS).

``render(means, quats, scales, opacities, colors, viewmat, K, width, height, ...)``
returns rgb / alpha / depth / normal / distortion / median_depth and is differentiable.
Backends: a C++ CPU kernel (default on CPU, compiled once and cached), the
pure-PyTorch reference (``reference.py``, the specification), and gsplat on CUDA.
``ssim`` is the rendering-loss SSIM (11x11 Gaussian window), fused in C++ on CPU.

Environment: ``VIDEO2SIM_SPLAT_THREADS`` (kernel threads, default all CPUs),
``VIDEO2SIM_CACHE`` (build cache root, default ~/.cache/video2sim),
``VIDEO2SIM_NO_CPP=1`` (force the reference), ``VIDEO2SIM_SPLAT_PROFILE=1`` (phase
timings of the kernel on stderr).
"""

from .reference import quat_to_rotmat, render_reference
from .render import render
from .sh import eval_sh, sh_to_rgb
from .ssim import ssim

__all__ = ["render", "render_reference", "quat_to_rotmat", "eval_sh", "sh_to_rgb", "ssim", "cpp_available"]


def cpp_available() -> bool:
    """True when the C++ kernel builds/loads on this machine (builds it on first call)."""
    from ._cpp import load_extension

    return load_extension() is not None
