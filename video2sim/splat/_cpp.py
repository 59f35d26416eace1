"""Build/load the C++ CPU kernel (csrc/raster.cpp) and wrap it in an autograd Function.

The extension is compiled once with ``torch.utils.cpp_extension.load`` into
``~/.cache/video2sim/torch_extensions/<key>`` (override the root with
``VIDEO2SIM_CACHE``); the key hashes the source, the torch version and the CPU's
instruction-set flags (the build uses ``-march=native``). Later imports only load the
cached library. Without a working compiler ``load_extension()`` returns None after one
warning and callers fall back to the reference. ``VIDEO2SIM_SPLAT_CFLAGS`` adds compiler
flags (part of the cache key).
"""

from __future__ import annotations

import hashlib
import os
import platform
import shutil
import subprocess
import sys
import threading
import warnings
from pathlib import Path

import torch

_SRC = Path(__file__).with_name("csrc") / "raster.cpp"
_lock = threading.Lock()
_ext = None
_tried = False


def _cpu_flags() -> str:
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("flags"):
                    return line
    except OSError:
        pass
    return platform.processor() + platform.machine()


def cache_dir() -> Path:
    root = Path(os.environ.get("VIDEO2SIM_CACHE", Path.home() / ".cache" / "video2sim"))
    return root / "torch_extensions"


def _build_key() -> str:
    h = hashlib.sha1()
    h.update(_SRC.read_bytes())
    h.update(torch.__version__.encode())
    h.update(sys.version.encode())
    h.update(_cpu_flags().encode())
    h.update(os.environ.get("VIDEO2SIM_SPLAT_CFLAGS", "").encode())
    return h.hexdigest()[:12]


def _compiler_available() -> bool:
    cxx = os.environ.get("CXX", "c++")
    if shutil.which(cxx) is None:
        return False
    # ninja is required by cpp_extension.load (it comes from PyPI)
    try:
        from torch.utils.cpp_extension import verify_ninja_availability

        verify_ninja_availability()
    except RuntimeError:
        return False
    return True


STALE_LOCK_S = 600.0  # a build takes 20-60 s; a lock this old was left by a killed build


def _clear_stale_lock(build: Path) -> None:
    """torch's build lock (``build/lock``) outlives a build killed mid-way, and every later
    load waits on it forever: one older than STALE_LOCK_S is removed, with a warning."""
    import time

    lock = build / "lock"
    try:
        age = time.time() - lock.stat().st_mtime
    except FileNotFoundError:
        return
    if age > STALE_LOCK_S:
        warnings.warn(f"video2sim.splat: removing a stale build lock {lock} ({age:.0f} s old, left by a killed build)",
                      RuntimeWarning, stacklevel=3)
        lock.unlink(missing_ok=True)


def load_extension(verbose: bool = False):
    """The compiled module (functions ``forward``, ``backward``) or None (one warning)."""
    global _ext, _tried
    if _ext is not None or _tried:
        return _ext
    with _lock:
        if _ext is not None or _tried:
            return _ext
        _tried = True
        if os.environ.get("VIDEO2SIM_NO_CPP"):
            return None
        if not _compiler_available():
            warnings.warn(
                "video2sim.splat: no C++ compiler/ninja found; using the slow pure-PyTorch rasteriser",
                RuntimeWarning,
                stacklevel=3,
            )
            return None
        from torch.utils.cpp_extension import load

        key = _build_key()
        build = cache_dir() / key
        build.mkdir(parents=True, exist_ok=True)
        src = build / _SRC.name  # a fixed source path: torch rebuilds whenever the path changes (two checkouts)
        if not src.exists() or src.read_bytes() != _SRC.read_bytes():
            tmp = src.with_name(f"{src.name}.{os.getpid()}.tmp")  # replaced atomically: a build may be reading it
            shutil.copyfile(_SRC, tmp)
            os.replace(tmp, src)
        _clear_stale_lock(build)
        try:
            _ext = load(
                name=f"video2sim_splat_{key}",
                sources=[str(src)],
                extra_cflags=["-O3", "-march=native", "-std=c++17", "-fno-math-errno", "-Wno-psabi"] + os.environ.get("VIDEO2SIM_SPLAT_CFLAGS", "").split(),
                build_directory=str(build),
                verbose=verbose,
            )
        except (RuntimeError, OSError, ImportError, subprocess.CalledProcessError) as exc:
            warnings.warn(
                f"video2sim.splat: building the C++ rasteriser failed ({exc.__class__.__name__}: "
                f"{str(exc).strip()[-300:]}); using the slow pure-PyTorch rasteriser",
                RuntimeWarning,
                stacklevel=3,
            )
            _ext = None
        return _ext


def default_threads() -> int:
    env = os.environ.get("VIDEO2SIM_SPLAT_THREADS")
    if env:
        return max(1, int(env))
    return max(1, os.cpu_count() or 1)


class _RasterizeCPU(torch.autograd.Function):
    @staticmethod
    def forward(ctx, means, quats, scales, opacities, colors, viewmat, K, background, width, height, near, nthreads):
        ext = load_extension()
        args = [t.detach().contiguous() for t in (means, quats, scales, opacities, colors, viewmat, K, background)]
        img, aux, proj, offsets, ids = ext.forward(*args, width, height, near, nthreads)
        ctx.save_for_backward(*args, img, aux, proj, offsets, ids)
        ctx.dims = (width, height, nthreads)
        ctx.mark_non_differentiable(aux)
        return img, aux

    @staticmethod
    def backward(ctx, grad_img, grad_aux):
        ext = load_extension()
        width, height, nthreads = ctx.dims
        means, quats, scales, opacities, colors, viewmat, K, bg, img, aux, proj, offsets, ids = ctx.saved_tensors
        if grad_img is None:
            grad_img = torch.zeros_like(img)
        g = ext.backward(
            grad_img.contiguous(), means, quats, scales, opacities, colors, viewmat, K, bg, width, height,
            img, aux, proj, offsets, ids, nthreads,
        )
        gmeans, gquats, gscales, gopac, gcolors, gview = g
        return gmeans, gquats, gscales, gopac, gcolors, gview, None, None, None, None, None, None


def rasterize_cpu(means, quats, scales, opacities, colors, viewmat, K, width, height, background, near, nthreads):
    """[10, H, W] image (reference.CHANNELS order) from the C++ kernel; differentiable
    w.r.t. means, quats, scales, opacities, colors and viewmat (not K, background)."""
    prev = torch.get_num_threads()
    # the kernel runs its own threads; torch's pool only gets in the way on a small box
    torch.set_num_threads(1)
    try:
        img, _ = _RasterizeCPU.apply(
            means, quats, scales, opacities, colors, viewmat, K, background, int(width), int(height), float(near),
            int(nthreads),
        )
    finally:
        torch.set_num_threads(prev)
    return img
