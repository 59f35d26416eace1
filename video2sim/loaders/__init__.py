"""Input loaders: every supported input becomes a DESIGN.md capture folder read by ``load_transforms``.

``open_capture(path, work_dir, **options)`` detects the kind of ``path``:

=====================  ===============================================  =========================
kind                   detected by                                      module
=====================  ===============================================  =========================
``transforms``         folder with ``transforms.json``                  loaders/transforms.py (read in place)
``stray``              folder with ``odometry.csv`` + ``camera_matrix.csv``  loaders/stray.py
``record3d``           ``*.r3d`` file                                   loaders/record3d.py
``polycam``            folder with ``keyframes/(corrected_)cameras``   loaders/polycam.py
``video``              ``.mp4 .mov .m4v .avi .mkv .webm`` file          loaders/video.py
``image_folder``       folder of ``.png/.jpg/...`` images               loaders/video.py
=====================  ===============================================  =========================

Converted captures are cached in ``work_dir/<kind>-<name>-<hash>`` where the hash covers the
source path, its size and modification time and the options; a cache hit is reused. Conversion
writes to a temporary folder renamed only on success, so a failed run leaves nothing that looks
complete.
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

from video2sim.capture import Capture
from video2sim.errors import UserError
from video2sim.loaders import polycam, record3d, stray, transforms, video
from video2sim.loaders._common import convert_atomically

KINDS = ("transforms", "stray", "record3d", "polycam", "video", "image_folder")
_CONVERTERS = {"stray": stray.convert, "record3d": record3d.convert, "polycam": polycam.convert,
               "video": video.convert, "image_folder": video.convert}
_OPTIONS = {
    "stray": {"min_confidence", "max_frames"},
    "record3d": {"min_confidence", "max_frames"},
    "polycam": {"min_confidence", "max_frames"},
    "video": {"intrinsics", "fov", "depth_model", "depth_kind", "input_size", "sensor_depth", "max_frames",
              "stride", "progress"},
}
_OPTIONS["image_folder"] = _OPTIONS["video"]


def detect_kind(path: str | Path) -> str:
    p = Path(path)
    if not p.exists():
        raise UserError(f"{p} does not exist: pass a capture folder, .r3d file, Polycam/Stray folder or video")
    if transforms.is_transforms_folder(p):
        return "transforms"
    if record3d.is_r3d(p):
        return "record3d"
    if video.is_video_file(p):
        return "video"
    if stray.is_stray_folder(p):
        return "stray"
    if polycam.is_polycam_folder(p):
        return "polycam"
    if p.is_dir() and video.is_image_folder(p):
        return "image_folder"
    if p.is_dir():
        raise UserError(f"{p} is not a recognised capture (no transforms.json, odometry.csv, keyframes/ or "
                        "images): pass a capture folder, a Stray/Polycam export, a .r3d or a video")
    raise UserError(f"{p} is not a supported input file ({p.suffix or 'no extension'}): pass a .r3d, "
                    ".mp4/.mov video or a capture folder")


def input_fingerprint(src: Path, kind: str, options: dict) -> str:
    h = hashlib.sha1()
    h.update(json.dumps({"src": str(src.resolve()), "kind": kind, "opts": {k: str(v) for k, v in sorted(options.items())}},
                        sort_keys=True).encode())
    files = [src] if src.is_file() else sorted(q for q in src.rglob("*") if q.is_file())
    for q in files[:5000]:
        st = q.stat()
        h.update(f"{q.relative_to(src) if q != src else q.name}:{st.st_size}:{st.st_mtime_ns}".encode())
    return h.hexdigest()[:12]


def convert(path: str | Path, out_dir: str | Path, kind: str | None = None, **options) -> Path:
    """Convert ``path`` into the capture folder ``out_dir`` (atomically); returns ``out_dir``."""
    src = Path(path)
    kind = kind or detect_kind(src)
    if kind == "transforms":
        raise UserError(f"{src} is already a transforms.json capture: use it directly")
    if kind not in _CONVERTERS:
        raise UserError(f"unknown input kind {kind!r}: choose one of {', '.join(KINDS)}")
    bad = sorted(set(options) - _OPTIONS[kind])
    if bad:
        raise UserError(f"option(s) {bad} do not apply to a {kind} input: drop them "
                        f"(valid: {', '.join(sorted(_OPTIONS[kind]))})")
    return convert_atomically(Path(out_dir), lambda tmp: _CONVERTERS[kind](src, tmp, **options))


def open_capture(path: str | Path, work_dir: str | Path | None = None, kind: str | None = None, **options) -> Capture:
    """Any supported input -> :class:`Capture` (converted into ``work_dir`` when needed, cached)."""
    src = Path(path)
    kind = kind or detect_kind(src)
    if kind == "transforms":
        if options:
            raise UserError(f"option(s) {sorted(options)} do not apply to a transforms.json capture: drop them")
        return transforms.load(src)
    if work_dir is None:
        raise UserError(f"{src} is a {kind} input and must be converted: pass a work folder (--out) for the result")
    out = Path(work_dir) / f"{kind}-{src.stem}-{input_fingerprint(src, kind, options)}"
    if not (out / "transforms.json").is_file():
        convert(src, out, kind, **options)
    return transforms.load(out)


__all__ = ["KINDS", "Capture", "convert", "detect_kind", "input_fingerprint", "open_capture"]
