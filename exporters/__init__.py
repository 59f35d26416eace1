"""Exporters: one module per format, each a pure function ``export(model, out_dir,
meshes=None) -> Path`` from the articulation model (video2sim.articulation) to files.

:data:`FORMATS` maps a format name (``--formats``) to its module's export function and
the file it writes at the asset folder's top level. :func:`export_all` writes the shared
mesh files once and then each requested format.
"""

from __future__ import annotations

import importlib
from dataclasses import dataclass
from pathlib import Path
from typing import Callable


@dataclass(frozen=True)
class Format:
    name: str
    module: str
    filename: str

    @property
    def export(self) -> Callable:
        return importlib.import_module(self.module).export


FORMATS: dict[str, Format] = {
    "urdf": Format("urdf", "exporters.urdf", "model.urdf"),
    "mjcf": Format("mjcf", "exporters.mjcf", "model.xml"),
    "usd": Format("usd", "exporters.usd", "model.usda"),
    "sdf": Format("sdf", "exporters.sdf", "model.sdf"),
}


def export_all(model, out_dir: str | Path, formats=tuple(FORMATS)) -> dict[str, Path]:
    """Write the meshes and every format in ``formats`` into ``out_dir``; returns paths."""
    from exporters._common import write_meshes

    unknown = [f for f in formats if f not in FORMATS]
    if unknown:
        raise KeyError(f"unknown formats {unknown}; known: {sorted(FORMATS)}")
    out_dir = Path(out_dir)
    meshes = write_meshes(model, out_dir)
    return {name: FORMATS[name].export(model, out_dir, meshes=meshes) for name in formats}
