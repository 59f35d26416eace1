"""Benchmark of the 2DGS rasteriser: C++ CPU kernel vs the pure-PyTorch reference.

    python benchmarks/raster.py            # full table (reference runs take minutes)
    python benchmarks/raster.py --quick    # reference only at 256x192 / 20k

Prints, in one run: the machine limit (one-thread float32 matmul GFLOP/s), forward +
backward wall time (median) and peak extra memory (RSS high-water mark above the
start, after malloc_trim) per size x splat count for both backends with the speed-up,
the CPU time of a one-thread C++ run (robust to other load on the box), and the time
of one full 2-view optimisation iteration (render both views + L1 / D-SSIM + normal
loss + backward + Adam step).
The scene is video2sim.splat.testing.surface_scene (a room corner with a cabinet,
surfels sampled on the surfaces like a depth-map initialisation).
"""

from __future__ import annotations

import argparse
import gc
import os
import statistics
import sys
import threading
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import torch  # noqa: E402

from video2sim.splat import render  # noqa: E402
from video2sim.splat._cpp import default_threads, load_extension  # noqa: E402
from video2sim.splat.ssim import ssim  # noqa: E402
from video2sim.splat.testing import surface_scene  # noqa: E402

SIZES = [(128, 96), (256, 192), (320, 240)]
COUNTS = [5000, 20000, 50000]


def matmul_gflops(n: int = 1024, reps: int = 5) -> float:
    prev = torch.get_num_threads()
    torch.set_num_threads(1)
    a, b = torch.randn(n, n), torch.randn(n, n)
    a @ b
    best = float("inf")
    for _ in range(reps):
        t0 = time.perf_counter()
        a @ b
        best = min(best, time.perf_counter() - t0)
    torch.set_num_threads(prev)
    return 2 * n**3 / best / 1e9


def _malloc_trim():
    """Hand freed heap memory back to the OS so that RSS measures the next run."""
    try:
        import ctypes

        ctypes.CDLL("libc.so.6").malloc_trim(0)
    except (OSError, AttributeError):
        pass


class PeakRSS:
    """Peak resident memory above the starting level, sampled every 2 ms."""

    def __init__(self):
        self.peak = 0

    @staticmethod
    def rss() -> int:
        with open("/proc/self/statm") as f:
            return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE")

    def __enter__(self):
        gc.collect()
        _malloc_trim()
        self.base = self.rss()
        self.peak = self.base
        self.stop = False

        def watch():
            while not self.stop:
                self.peak = max(self.peak, self.rss())
                time.sleep(0.002)

        self.thread = threading.Thread(target=watch, daemon=True)
        self.thread.start()
        return self

    def __exit__(self, *exc):
        self.stop = True
        self.thread.join()
        self.peak = max(self.peak, self.rss())

    @property
    def extra_mib(self) -> float:
        return (self.peak - self.base) / 2**20


def make_params(n, w, h, seed=0):
    means, quats, scales, opac, colors, viewmat, K = surface_scene(n, w, h, seed=seed)
    return [t.clone().requires_grad_(True) for t in (means, quats, scales, opac, colors)], viewmat, K


def fwd_bwd(backend, params, viewmat, K, w, h, threads):
    out = render(*params, viewmat, K, w, h, backend=backend, num_threads=threads)
    loss = out["rgb"].sum() + out["depth"].sum() + out["normal"].sum() + out["distortion"].sum() + out["alpha"].sum()
    loss.backward()
    for p in params:
        p.grad = None


def time_backend(backend, n, w, h, threads, reps):
    """-> (median wall s, peak extra MiB, min CPU s of a one-thread run)."""
    params, viewmat, K = make_params(n, w, h)
    fwd_bwd(backend, params, viewmat, K, w, h, threads)  # warm-up
    times = []
    with PeakRSS() as mem:
        for _ in range(reps):
            t0 = time.perf_counter()
            fwd_bwd(backend, params, viewmat, K, w, h, threads)
            times.append(time.perf_counter() - t0)
    cpu = []
    for _ in range(reps if backend == "cpp" else 0):
        t0 = time.process_time()
        fwd_bwd(backend, params, viewmat, K, w, h, 1)
        cpu.append(time.process_time() - t0)
    return statistics.median(times), mem.extra_mib, min(cpu) if cpu else float("nan")


# ------------------------------------------------------------ one optimisation iteration
def iteration_setup(n, w, h):
    means, quats, scales, opac, colors, viewmat, K = surface_scene(n, w, h, seed=3)
    # trainable parameters in their usual unconstrained form, SH degree 1
    sh = torch.zeros(n, 4, 3)
    sh[:, 0] = (colors - 0.5) / 0.28209479177387814
    params = {
        "means": means.clone().requires_grad_(True),
        "quats": quats.clone().requires_grad_(True),
        "log_scales": scales.log().clone().requires_grad_(True),
        "logit_opac": torch.logit(opac).clone().requires_grad_(True),
        "sh": sh.requires_grad_(True),
    }
    # two views: the scene's camera and one moved 10 cm sideways; targets from a
    # perturbed copy of the scene
    V2 = viewmat.clone()
    V2[0, 3] -= 0.1
    views = []
    with torch.no_grad():
        for V in (viewmat, V2):
            tgt = render(means + 0.005, quats, scales, opac, colors, V, K, w, h)
            nrm = tgt["normal"] / tgt["normal"].norm(dim=-1, keepdim=True).clamp_min(1e-6)
            views.append((V, tgt["rgb"].permute(2, 0, 1).contiguous(), nrm))
    opt = torch.optim.Adam(params.values(), lr=1e-3)
    return params, views, K, opt


def iteration(params, views, K, opt, w, h, threads):
    opt.zero_grad(set_to_none=True)
    loss = 0.0
    for V, rgb_gt, n_gt in views:
        out = render(
            params["means"], params["quats"], params["log_scales"].exp(), torch.sigmoid(params["logit_opac"]),
            params["sh"], V, K, w, h, sh_degree=1, num_threads=threads,
        )
        rgb = out["rgb"].permute(2, 0, 1)
        l1 = (rgb - rgb_gt).abs().mean()
        lrend = 0.8 * l1 + 0.2 * (1 - ssim(rgb, rgb_gt, num_threads=threads))
        lnormal = (1 - (out["normal"] * n_gt).sum(-1).abs()).mean()
        loss = loss + lrend + 0.05 * lnormal
    loss.backward()
    opt.step()
    return float(loss.detach())


def time_iteration(n, w, h, threads, reps=10):
    """-> (median wall s, best wall s, min CPU s, peak extra MiB)."""
    params, views, K, opt = iteration_setup(n, w, h)
    for _ in range(2):
        iteration(params, views, K, opt, w, h, threads)
    times, cpu = [], []
    with PeakRSS() as mem:
        for _ in range(reps):
            t0, c0 = time.perf_counter(), time.process_time()
            iteration(params, views, K, opt, w, h, threads)
            times.append(time.perf_counter() - t0)
            cpu.append(time.process_time() - c0)
    return statistics.median(times), min(times), min(cpu), mem.extra_mib


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--quick", action="store_true", help="reference only at 256x192 / 20k")
    ap.add_argument("--threads", type=int, default=default_threads(), help="C++ kernel threads")
    ap.add_argument("--reps", type=int, default=5)
    args = ap.parse_args()
    if load_extension() is None:
        sys.exit("the C++ kernel is not available (no compiler?)")
    torch.set_num_threads(1)  # the reference and the losses on one thread, as measured
    print(f"machine limit: {matmul_gflops():.1f} GFLOP/s (one-thread float32 matmul 1024^3)")
    print(f"C++ kernel threads: {args.threads}   scene: surface_scene   torch {torch.__version__}   "
          f"load average before: {os.getloadavg()[0]:.2f} on {os.cpu_count()} CPUs")
    hdr = (f"{'size':>9} {'splats':>7} | {'C++ s':>8} {'C++ MiB':>8} {'1thr CPU':>8} | {'ref s':>8} {'ref MiB':>8} "
           f"| {'speed-up':>8}")
    print(hdr)
    print("-" * len(hdr))
    for w, h in SIZES:
        for n in COUNTS:
            t_c, m_c, cpu_c = time_backend("cpp", n, w, h, args.threads, args.reps)
            row = f"{w}x{h:<5} {n:>7} | {t_c:8.4f} {m_c:8.1f} {cpu_c:8.4f} | "
            if args.quick and (w, h, n) != (256, 192, 20000):
                print(row + f"{'-':>8} {'-':>8} | {'-':>8}", flush=True)
                continue
            t_r, m_r, _ = time_backend("torch", n, w, h, None, 1)
            print(row + f"{t_r:8.3f} {m_r:8.1f} | {t_r / t_c:7.1f}x", flush=True)
    t_med, t_min, _, mem = time_iteration(20000, 256, 192, args.threads)
    t1_med, t1_min, c1, _ = time_iteration(20000, 256, 192, 1)
    print(
        f"2-view iteration 256x192 / 20k splats (render x2 + L1/D-SSIM + normal loss + backward + Adam): "
        f"median {t_med:.4f} s, best {t_min:.4f} s with {args.threads} kernel threads "
        f"(one thread: median {t1_med:.4f} s, best {t1_min:.4f} s, CPU {c1:.4f} s), peak extra memory {mem:.1f} MiB"
    )
    print(f"load average after: {os.getloadavg()[0]:.2f}")


if __name__ == "__main__":
    main()
