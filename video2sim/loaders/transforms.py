"""The native input: a DESIGN.md ``transforms.json`` folder (nerfstudio convention).

Read in place, not converted. ``video2sim.capture.load_transforms`` does the parsing (top-level
pinhole intrinsics, per-frame ``fl_x/fl_y/cx/cy`` overriding them, ``depth_file_path`` as 16-bit
PNG scaled by ``depth_unit_scale_factor`` or ``.npy`` float metres, ``transform_matrix``
camera-to-world in OpenGL axes; ``Capture.c2w_cv`` gives OpenCV axes). This module adds the eager
checks a user wants before a long run: every referenced file exists and frame 0's image and depth
have the declared size.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from video2sim.capture import Capture, load_transforms
from video2sim.errors import UserError


def is_transforms_folder(path: Path) -> bool:
    return path.is_dir() and (path / "transforms.json").is_file()


def load(path: str | Path, check_frames: int = 1) -> Capture:
    """Read and check a transforms.json folder; ``check_frames`` frames are decoded up front."""
    cap = load_transforms(path)
    for i, p in enumerate(cap.depth_paths):
        if p is not None and not p.exists():
            raise UserError(f"{cap.root}/transforms.json: frame {i} depth {p.name} does not exist: "
                            "fix depth_file_path or remove it")
    if cap.c2w_gl is not None and not np.all(np.isfinite(cap.c2w_gl)):
        raise UserError(f"{cap.root}/transforms.json: a transform_matrix is not finite: fix the poses")
    for i in range(min(check_frames, cap.num_frames)):
        try:
            cap.image(i)
        except OSError as exc:
            raise UserError(f"cannot read image {cap.image_paths[i]} ({exc}): replace that frame") from None
        if cap.depth_paths[i] is not None:
            try:
                cap.depth(i)
            except (OSError, ValueError) as exc:
                raise UserError(f"cannot read depth {cap.depth_paths[i]} ({exc}): replace that frame") from None
    return cap
