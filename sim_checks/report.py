"""Run every check, apply the thresholds, write ``sim_check.json`` and the replay video.

``sim_check.json``::

    {"version": 1, "passed": bool, "failures": ["one line per failure", ...],
     "thresholds": {...CheckConfig...}, "asset": ..., "capture": ..., "joint_source": ...,
     "replay": {"backend", "frames", "size", "links": {link: {iou_mean, iou_min, worst_frame,
                iou_per_frame, depth_median_err_m, ...}}, "joint_values": [...], "timing"},
     "physics": {"noise", "sweeps", "helical", ...}, "cross_sim": {"simulators": {...}},
     "video": "replay.mp4", "timing": {...}}
"""

from __future__ import annotations

import contextlib
import json
import os
import time
from pathlib import Path

import numpy as np

from sim_checks.config import CheckConfig
from sim_checks.observations import check_mapping, load_asset, load_observations
from video2sim.errors import UserError


@contextlib.contextmanager
def quiet_fds():
    """Silence C-level stdout/stderr (PyBullet prints its import warnings there)."""
    saved = [os.dup(1), os.dup(2)]
    null = os.open(os.devnull, os.O_WRONLY)
    try:
        os.dup2(null, 1)
        os.dup2(null, 2)
        yield
    finally:
        os.dup2(saved[0], 1)
        os.dup2(saved[1], 2)
        for fd in (*saved, null):
            os.close(fd)


def replay_failures(rep: dict, cfg) -> list[str]:
    fails = []
    for name, s in rep["links"].items():
        if s["role"] == "part":
            if s["iou_mean"] is None:
                fails.append(f"link {name}: part {s['part_id']} is visible in no frame (neither in the masks nor "
                             "the render): nothing to compare")
                continue
            if s["iou_mean"] < cfg.iou_mean_min:
                fails.append(f"link {name}: mean replay IoU {s['iou_mean']:.3f} < {cfg.iou_mean_min:.2f} "
                             f"(worst frame {s['worst_frame']}: {s['iou_min']:.3f})")
            elif s["iou_min"] < cfg.iou_frame_min:
                fails.append(f"link {name}: replay IoU {s['iou_min']:.3f} at frame {s['worst_frame']} "
                             f"< {cfg.iou_frame_min:.2f}")
        e, bar = s["depth_median_err_m"], s["depth_max_m"]
        if e is not None and e > bar:
            why = (f" ({cfg.depth_spread_factor:g} x the capture's depth spread {100 * rep['depth_spread']:.1f} % x its "
                   f"median depth {s['depth_median_m']:.2f} m)" if bar > cfg.depth_median_max_m else "")
            fails.append(f"link {name}: median depth error {100 * e:.1f} cm > {100 * bar:.1f} cm{why}")
    return fails


def write_video(frames: list[np.ndarray], path: Path, fps: int) -> Path:
    """MP4 (libx264, even-padded) or, where ffmpeg is unavailable, GIF."""
    import imageio.v2 as iio

    H, W = frames[0].shape[:2]
    pad = ((0, H % 2), (0, W % 2), (0, 0))
    try:
        with iio.get_writer(path, fps=fps, codec="libx264", macro_block_size=1, quality=7) as w:
            for fr in frames:
                w.append_data(np.pad(fr, pad, mode="edge"))
        return path
    except (ImportError, RuntimeError, OSError) as exc:  # no ffmpeg backend
        gif = path.with_suffix(".gif")
        iio.mimsave(gif, frames, duration=1.0 / fps, loop=0)
        if path.exists():
            path.unlink()
        print(f"video2sim check: MP4 unavailable ({type(exc).__name__}), wrote {gif.name}")
        return gif


def run_check(asset_dir, capture_dir, analysis_dir=None, cfg: CheckConfig | None = None,
              out_json: str | Path | None = None, video_path: str | Path | None = None) -> dict:
    """Run the checks; write ``sim_check.json`` (default ASSET_DIR/sim_check.json) and the
    replay video (default next to it, replay.mp4). Returns the report dict."""
    cfg = cfg or CheckConfig()
    t0 = time.perf_counter()
    asset = load_asset(asset_dir)
    obs = load_observations(capture_dir, analysis_dir)
    check_mapping(asset, obs)
    out_json = Path(out_json) if out_json else asset.root / "sim_check.json"
    if not out_json.parent.is_dir():
        raise UserError(f"{out_json.parent} does not exist: create it or pass another --out")
    from sim_checks.replay import replay

    rep = replay(asset, obs, cfg.replay, want_video=cfg.replay.video)
    frames = rep.pop("_video_frames")
    failures = replay_failures(rep, cfg.replay)
    report = {"version": 1, "asset": str(asset.root), "capture": str(capture_dir),
              "analysis": None if analysis_dir is None else str(analysis_dir), "joint_source": obs.source,
              "thresholds": cfg.to_dict(), "replay": rep}
    if cfg.run_physics:
        from sim_checks.physics import physics_checks

        pitches = {}
        for p in obs.parts.values():
            if p.pitch is not None:
                pitches[f"{p.name}_slide"] = p.pitch
        report["physics"] = physics_checks(asset, cfg.physics, pitches)
        failures += report["physics"]["failures"]
    if cfg.run_cross_sim:
        from sim_checks.cross_sim import cross_sim_checks

        with quiet_fds():
            report["cross_sim"] = cross_sim_checks(asset, cfg.cross_sim)
        failures += report["cross_sim"]["failures"]
    if frames:
        vp = Path(video_path) if video_path else out_json.parent / "replay.mp4"
        report["video"] = str(write_video(frames, vp, cfg.replay.video_fps))
    report["passed"] = not failures
    report["failures"] = failures
    report["timing"] = {"replay_s": rep["timing"]["replay_s"], "total_s": time.perf_counter() - t0}
    out_json.write_text(json.dumps(report, indent=1, default=_json_default))
    report["sim_check_json"] = str(out_json)
    return report


def _json_default(o):
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    raise TypeError(f"{type(o).__name__} is not JSON serialisable")
