"""What the check compares against: the asset's link/part mapping, the observed joint
values per part and the part masks per frame.

Joint values come from ``analysis.json`` with ``--analysis`` (masks from its
``segmentation/``), otherwise from the capture's ``ground_truth.json`` (masks from
``masks/``). Joint zero is frame 0, so a revolute joint's value at frame t is the part's
``rotation[t]`` and a prismatic joint's ``translation[t]``.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np

from video2sim.articulation import PartMotion, load_analysis_parts, load_ground_truth_parts
from video2sim.capture import Capture, load_transforms, read_label_map
from video2sim.errors import UserError, read_json


@dataclass
class AssetInfo:
    root: Path
    mjcf: Path
    urdf: Path | None
    usd: Path | None
    links: dict  # link name -> {"role": ..., "part_id": ...}
    source: dict

    def part_links(self) -> dict[str, int]:
        """Moving links that carry a part's geometry -> the part id."""
        return {n: int(v["part_id"]) for n, v in self.links.items()
                if v.get("role") == "part" and v.get("part_id") is not None}

    @property
    def base_links(self) -> list[str]:
        return [n for n, v in self.links.items() if v.get("role") == "base"]


def load_asset(asset_dir: str | Path) -> AssetInfo:
    root = Path(asset_dir)
    if not root.is_dir():
        raise UserError(f"{root} is not a folder: pass the ASSET_DIR written by `video2sim export`")
    mjcf = root / "model.xml"
    if not mjcf.exists():
        raise UserError(f"{root} has no model.xml: re-export with `video2sim export ... --formats` including mjcf")
    meta_p = root / "asset.json"
    if not meta_p.exists():
        raise UserError(f"{root} has no asset.json (link -> part mapping): re-export it with `video2sim export`")
    meta = read_json(meta_p, "re-export the asset with `video2sim export`")
    links = {lk["name"]: {"role": lk.get("role"), "part_id": lk.get("part_id")} for lk in meta.get("links", [])
             if "name" in lk}
    if not links:
        raise UserError(f"{meta_p} lists no links: re-export the asset with `video2sim export`")
    urdf, usd = root / "model.urdf", root / "model.usda"
    return AssetInfo(root, mjcf, urdf if urdf.exists() else None, usd if usd.exists() else None, links,
                     meta.get("source") or {})


@dataclass
class Observations:
    capture: Capture
    parts: dict[int, PartMotion]
    labels: Callable[[int], np.ndarray]  # label map of frame i (0 static, k = part k)
    source: str  # "ground_truth" | "analysis"
    source_path: Path

    @property
    def num_frames(self) -> int:
        return self.capture.num_frames

    def has_depth(self) -> bool:
        return all(p is not None for p in self.capture.depth_paths)

    def joint_value(self, part_id: int, jtype: str, t: int) -> float:
        """Observed value of a revolute / prismatic joint of part ``part_id`` at frame t."""
        p = self.parts[part_id]
        return float(p.rotation[t] if jtype == "revolute" else p.translation[t])


def load_observations(capture_dir: str | Path, analysis_dir: str | Path | None = None) -> Observations:
    capture = load_transforms(capture_dir)
    if analysis_dir is not None:  # the poses and depth the analysis used (estimated poses, re-aligned depth)
        from video2sim.poses import analysed_capture

        capture = analysed_capture(capture, analysis_dir)
    if capture.c2w_gl is None:
        raise UserError(f"{capture_dir}: transforms.json has no camera poses (transform_matrix): "
                        "the replay renders from each frame's camera, so the capture needs poses")
    n = capture.num_frames
    if analysis_dir is not None:
        adir = Path(analysis_dir)
        parts, _ = load_analysis_parts(adir)
        if parts[0].num_frames != n:
            raise UserError(f"{adir}/analysis.json has {parts[0].num_frames} frames but {capture_dir} has {n}: "
                            "pass the capture that was analysed")
        seg = adir / "segmentation"
        missing = [i for i in range(n) if not (seg / f"{i:05d}.png").exists()]
        if missing:
            raise UserError(f"{seg} lacks label maps for frames {missing[:5]}: rerun `video2sim analyze`")
        labels = lambda i: read_label_map(seg / f"{i:05d}.png")  # noqa: E731
        return Observations(capture, {p.id: p for p in parts}, labels, "analysis", adir / "analysis.json")
    gt_p = Path(capture_dir) / "ground_truth.json"
    if not gt_p.exists():
        raise UserError(f"{capture_dir} has no ground_truth.json: pass --analysis ANALYSIS_DIR (the analysis the "
                        "asset was exported from) to give the joint values and part masks")
    parts, gt = load_ground_truth_parts(capture_dir)
    if gt.get("num_frames") not in (None, n):
        raise UserError(f"{gt_p} has {gt.get('num_frames')} frames, transforms.json {n}: regenerate the capture")
    mdir = Path(capture_dir) / "masks"
    missing = [i for i in range(n) if not (mdir / f"{i:05d}.png").exists()]
    if missing:
        raise UserError(f"{mdir} lacks masks for frames {missing[:5]}: regenerate the capture with `video2sim synth`")
    return Observations(capture, {p.id: p for p in parts}, capture.gt_mask, "ground_truth", gt_p)


def check_mapping(asset: AssetInfo, obs: Observations) -> None:
    """Every part id the asset names must be observed (else the ids come from another analysis)."""
    ids = sorted({v["part_id"] for v in asset.links.values() if v.get("part_id") is not None})
    unknown = [i for i in ids if i not in obs.parts]
    if unknown:
        hint = ""
        if asset.source.get("source") == "analysis" and obs.source == "ground_truth":
            hint = f" (the asset was exported from the analysis {asset.source.get('analysis')}: pass --analysis)"
        raise UserError(f"asset parts {unknown} are not in {obs.source_path}{hint}: pass the --analysis / capture "
                        "the asset was exported from")
