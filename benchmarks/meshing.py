"""Meshing benchmark: Chamfer distance of the ground-truth-path meshes to the true geometry.

For each category one capture is synthesised (sensor depth, 40 frames, 256x192 by default),
every link is meshed from the capture's depth and ground-truth label maps
(video2sim.meshing.mesh_links, the path of ``video2sim export --from-ground-truth``) and
compared with the true frame-0 geometry of ground_truth.json (``mesh`` per part,
``static_mesh`` for the base):

- accuracy: mean distance of points sampled on the mesh to the true surface;
- completeness: mean distance to the mesh of the true surface points that some frame
  observed: projected into that frame (the part moved by its true motion) they fall in the
  image, in front of the camera, on a pixel of their own label whose depth agrees with
  theirs within 1 cm (not occluded), facing the camera;
- Chamfer: the mean of the two. Figures in cm; "obs" is the share of the true surface
  observed (of 10k samples).

    python benchmarks/meshing.py                          # all categories, ~3-4 min on 2 cores
    python benchmarks/meshing.py --categories cabinet drawer --frames 20 --size 128x96
    python benchmarks/meshing.py --json out.json
    python benchmarks/meshing.py --compare before.json     # before -> after per link (from --json rows)
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path

from video2sim.articulation import load_ground_truth_parts
from video2sim.capture import load_transforms
from video2sim.meshing import MeshingConfig, ground_truth_link_errors, mesh_links
from video2sim.synth import CATEGORIES, SynthOptions, synthesize


def run(categories, frames, size, seed, depth, work: Path, limit_cm: float = 1.0) -> list[dict]:
    w, h = size
    rows = []
    print(f"{'category':11s} {'link':12s} {'chamfer':>8s} {'acc':>7s} {'compl':>7s} {'obs':>6s} {'faces':>6s} "
          f"| synth  mesh  eval (s)", flush=True)
    for cat in categories:
        t0 = time.time()
        root = synthesize(SynthOptions(cat, seed=seed, frames=frames, width=w, height=h, depth=depth),
                          work / cat, overwrite=True, progress=False)
        synth_s = time.time() - t0
        cap = load_transforms(root)
        parts, gt = load_ground_truth_parts(root)
        t0 = time.time()
        meshes = mesh_links(cap, parts, cap.gt_mask, MeshingConfig())
        mesh_s = time.time() - t0
        t0 = time.time()
        errs = ground_truth_link_errors(cap, parts, gt, meshes)
        eval_s = time.time() - t0
        names = {q["id"]: q.get("name", f"part_{q['id']}") for q in gt["parts"]}
        for i, k in enumerate(sorted(errs)):
            r = errs[k]
            name = "base" if k == 0 else names[k]
            row = {"category": cat, "link": name, "id": k, "frames": frames, "size": f"{w}x{h}", "depth": depth,
                   "chamfer_cm": 100 * r["chamfer"], "accuracy_cm": 100 * r["accuracy"],
                   "completeness_cm": 100 * r["completeness"], "observed_share": r["observed_share"],
                   "faces": len(meshes[k].faces), "synth_s": synth_s, "mesh_s": mesh_s, "eval_s": eval_s}
            rows.append(row)
            flag = "" if row["chamfer_cm"] <= limit_cm else "  > 1 cm"
            times = f"| {synth_s:5.1f} {mesh_s:5.1f} {eval_s:5.1f}" if i == 0 else "|"
            print(f"{cat:11s} {name:12s} {row['chamfer_cm']:8.3f} {row['accuracy_cm']:7.3f} "
                  f"{row['completeness_cm']:7.3f} {row['observed_share']:6.1%} {row['faces']:6d} {times}{flag}",
                  flush=True)
    n_pass = sum(r["chamfer_cm"] <= limit_cm for r in rows)
    print(f"{n_pass}/{len(rows)} links within {limit_cm} cm Chamfer")
    return rows


def compare(before: list[dict], after: list[dict], limit_cm: float = 1.0) -> None:
    """Per link present in both: chamfer / accuracy / completeness (cm), before -> after."""
    old = {(r["category"], r["id"]): r for r in before}
    print(f"\n{'category':11s} {'link':12s} {'chamfer (cm)':>16s} {'accuracy (cm)':>16s} {'completeness (cm)':>18s}")
    n_old = n_new = n = 0
    for r in after:
        b = old.get((r["category"], r["id"]))
        if b is None:
            continue
        n += 1
        n_old += b["chamfer_cm"] <= limit_cm
        n_new += r["chamfer_cm"] <= limit_cm
        cells = [f"{b[k]:7.3f} ->{r[k]:7.3f}" for k in ("chamfer_cm", "accuracy_cm", "completeness_cm")]
        flag = "  > 1 cm" if r["chamfer_cm"] > limit_cm else ""
        print(f"{r['category']:11s} {r['link']:12s} {cells[0]:>16s} {cells[1]:>16s} {cells[2]:>18s}{flag}")
    print(f"{n_old}/{n} -> {n_new}/{n} links within {limit_cm} cm Chamfer")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--categories", nargs="+", default=list(CATEGORIES), choices=list(CATEGORIES))
    ap.add_argument("--frames", type=int, default=40)
    ap.add_argument("--size", default="256x192", help="WxH")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--depth", default="sensor", choices=["exact", "sensor", "mono"])
    ap.add_argument("--json", type=Path, help="also write the rows here")
    ap.add_argument("--compare", type=Path, help="rows of an earlier run (--json) to print before -> after")
    args = ap.parse_args()
    size = tuple(int(x) for x in args.size.lower().split("x"))
    with tempfile.TemporaryDirectory(prefix="v2s_meshbench_") as tmp:
        rows = run(args.categories, args.frames, size, args.seed, args.depth, Path(tmp))
    if args.json:
        args.json.write_text(json.dumps(rows, indent=1))
    if args.compare:
        compare(json.loads(args.compare.read_text()), rows)


if __name__ == "__main__":
    main()
