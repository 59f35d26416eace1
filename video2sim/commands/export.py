"""`video2sim export`: an analysis (or a synthetic capture's ground truth) -> simulator asset.

    video2sim export ANALYSIS_DIR --out ASSET_DIR [--capture CAPTURE] [--formats urdf,mjcf,usd,sdf]
    video2sim export --from-ground-truth CAPTURE --out ASSET_DIR

ASSET_DIR gets model.urdf, model.xml, model.usda, model.sdf (those asked for), meshes/,
meshes/collision/ and asset.json (what was written, timings). Everything is written into
a temporary sibling folder that is renamed to ASSET_DIR only when all of it succeeded, so
a failed export never leaves a folder that looks complete.
"""

from __future__ import annotations

import json
import shutil
import tempfile
import time
from pathlib import Path

from video2sim.errors import UserError


def register(sub) -> None:
    from exporters import FORMATS
    from video2sim.collision import METHODS

    p = sub.add_parser("export", help="write URDF / MJCF / USD / SDFormat assets from an analysis or ground truth")
    p.add_argument("analysis", nargs="?", help="analysis folder (holds analysis.json and segmentation/)")
    p.add_argument("--from-ground-truth", metavar="CAPTURE", help="use a synthetic capture's ground_truth.json instead")
    p.add_argument("--true-meshes", action="store_true",
                   help="with --from-ground-truth: the capture's own meshes (gt_meshes/) instead of fusing depth")
    p.add_argument("--capture", help="the capture that was analysed (default: analysis.json's 'capture' entry)")
    p.add_argument("--out", required=True, help="asset folder to write")
    p.add_argument("--formats", default=",".join(FORMATS), help=f"comma-separated subset of {','.join(FORMATS)}")
    p.add_argument("--with-scene", action="store_true", help="also export the static scene as an environment mesh")
    p.add_argument("--collision", default="coacd", choices=METHODS,
                   help="convex decomposition: coacd (default, slow, best), vhacd (fast), hull (one hull per link)")
    p.add_argument("--max-hulls", type=int, default=None, help="convex pieces per link at most")
    p.add_argument("--coacd-threshold", type=float, default=None, help="coacd concavity threshold (lower = finer)")
    p.add_argument("--density", type=float, default=None, help="kg/m^3 for the inertia (default 400)")
    p.add_argument("--face-budget", type=int, default=None, help="faces per link visual mesh")
    p.add_argument("--voxel-size", type=float, default=None, help="TSDF voxel size in metres")
    p.add_argument("--crop-margin", type=float, default=None, help="metres of base kept around the moving parts")
    p.add_argument("--force", action="store_true", help="replace --out if it exists")
    p.add_argument("--quiet", action="store_true", help="no progress output")
    p.set_defaults(func=run)


def parse_formats(text: str) -> list[str]:
    from exporters import FORMATS

    names = [s.strip().lower() for s in text.split(",") if s.strip()]
    bad = [n for n in names if n not in FORMATS]
    if not names or bad:
        raise UserError(f"--formats {text!r}: unknown {bad or 'empty list'}; pass a subset of {','.join(FORMATS)}")
    return list(dict.fromkeys(names))


def configs(args):
    from video2sim.articulation import BuildConfig
    from video2sim.collision import CollisionConfig
    from video2sim.meshing import MeshingConfig

    mc, cc, bc = MeshingConfig(), CollisionConfig(method=args.collision), BuildConfig()
    for val, obj, attr, ok in ((args.voxel_size, mc, "voxel_size", lambda v: 0 < v < 0.2),
                               (args.face_budget, mc, "face_budget", lambda v: v >= 100),
                               (args.crop_margin, mc, "crop_margin", lambda v: v >= 0),
                               (args.max_hulls, cc, "max_pieces", lambda v: v >= 1),
                               (args.coacd_threshold, cc, "coacd_threshold", lambda v: 0 < v < 1),
                               (args.density, bc, "density", lambda v: v > 0)):
        if val is not None:
            if not ok(val):
                raise UserError(f"--{attr.replace('_', '-')} {val} is out of range: see `video2sim export --help`")
            setattr(obj, attr, val)
    return mc, cc, bc


def run(args) -> int:
    from exporters import FORMATS, export_all
    from video2sim import articulation

    formats = parse_formats(args.formats)
    if bool(args.analysis) == bool(args.from_ground_truth):
        raise UserError("pass either ANALYSIS_DIR or --from-ground-truth CAPTURE (exactly one)")
    if args.true_meshes and not args.from_ground_truth:
        raise UserError("--true-meshes needs --from-ground-truth CAPTURE (an analysis has no true meshes)")
    out = Path(args.out)
    if out.exists() and not args.force:
        raise UserError(f"{out} exists: pass --force to replace it or choose another --out")
    mc, cc, bc = configs(args)
    t0 = time.perf_counter()
    if args.from_ground_truth:
        src = Path(args.from_ground_truth)
        if not src.is_dir():
            raise UserError(f"{src} is not a folder: pass a capture written by `video2sim synth`")
        model = articulation.from_ground_truth(src, mc, cc, bc, with_scene=args.with_scene,
                                             progress=not args.quiet, true_meshes=args.true_meshes)
    else:
        adir = Path(args.analysis)
        capture = args.capture
        if capture is None:
            meta = adir / "analysis.json"
            capture = json.loads(meta.read_text()).get("capture") if meta.exists() else None
            if capture is None:
                raise UserError(f"{adir}/analysis.json names no capture: pass --capture CAPTURE")
        model = articulation.from_analysis(adir, capture, mc, cc, bc, with_scene=args.with_scene,
                                           progress=not args.quiet)
    t_model = time.perf_counter() - t0

    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.", suffix=".partial", dir=out.parent))
    try:
        timings = {}
        t1 = time.perf_counter()
        paths = export_all(model, tmp, formats)
        timings["write_s"] = time.perf_counter() - t1
        summary = {
            "version": 1,
            "model": model.name,
            "source": model.meta,
            "formats": {k: FORMATS[k].filename for k in formats},
            "links": [{"name": lk.name, "role": lk.role, "part_id": lk.part_id,
                       "visual_faces": 0 if lk.visual is None else len(lk.visual.faces),
                       "collision_pieces": len(lk.collision),
                       "mass": None if lk.inertial is None else lk.inertial.mass} for lk in model.links],
            "joints": [{"name": j.name, "type": j.type, "parent": j.parent, "child": j.child,
                        "lower": j.lower, "upper": j.upper,
                        "mimic": None if j.mimic is None else {"joint": j.mimic.joint, "multiplier": j.mimic.multiplier}}
                       for j in model.joints],
            "timing": {"mesh_and_collision_s": t_model, **timings, "total_s": time.perf_counter() - t0},
        }
        (tmp / "asset.json").write_text(json.dumps(summary, indent=2))
        missing = [p for p in paths.values() if not p.exists()]
        if missing:
            raise RuntimeError(f"exporter wrote no {missing}")
        if out.exists():
            shutil.rmtree(out)
        tmp.rename(out)
    finally:
        if tmp.exists():
            shutil.rmtree(tmp)
    print(f"wrote {out} ({', '.join(FORMATS[k].filename for k in formats)}) in {time.perf_counter() - t0:.1f} s")
    return 0
