"""Output folders that appear whole or not at all (DESIGN.md: a failed run never leaves an
output folder that looks complete)."""

from __future__ import annotations

import shutil
import tempfile
from pathlib import Path
from typing import Callable


def write_atomically(out_dir: str | Path, fill: Callable[[Path], None]) -> Path:
    """Run ``fill(tmp)`` into a temporary sibling of ``out_dir`` and rename it to ``out_dir``
    (replacing an older one) only when it succeeded; on any failure the temporary folder is
    removed and the exception propagates."""
    out_dir = Path(out_dir)
    out_dir.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{out_dir.name}.", dir=out_dir.parent))
    try:
        fill(tmp)
        if out_dir.exists():
            shutil.rmtree(out_dir)
        tmp.rename(out_dir)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return out_dir
