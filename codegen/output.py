"""Deterministic, atomic output shared by the generators: C number literals, file hashes, and
replacing an output folder in one step."""
from __future__ import annotations

import hashlib
import math
import os
import shutil
import tempfile
from pathlib import Path

OSQP_INFTY = 1e30


def c_number(v: float, real: str) -> str:
    """A C literal of the real type; +-inf becomes OSQP's infinity (+-1e30)."""
    v = float(v)
    if math.isinf(v):
        v = math.copysign(OSQP_INFTY, v)
    text = repr(v)
    if "e" not in text and "." not in text:
        text += ".0"
    return text + ("f" if real == "float" else "")


def file_hashes(folder: Path) -> dict:
    """Every file below `folder` (relative POSIX path) -> {"sha256", "bytes"}, sorted by path."""
    files = {}
    for path in sorted(p for p in folder.rglob("*") if p.is_file()):
        data = path.read_bytes()
        files[path.relative_to(folder).as_posix()] = {"sha256": hashlib.sha256(data).hexdigest(),
                                                      "bytes": len(data)}
    return files


def replace_atomically(out: str | Path, write) -> dict:
    """Call write(folder) on a new temporary sibling of `out`, then swap it in for `out`.

    Returns what write returns. If write (or the swap) fails, a previous `out` is left exactly as
    it was and no temporary folder remains.
    """
    out = Path(out).resolve()
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.", dir=out.parent))
    try:
        result = write(tmp / "tree")
        old = tmp / "old"
        if out.exists():
            os.replace(out, old)
        try:
            os.replace(tmp / "tree", out)
        except OSError:
            os.replace(old, out)
            raise
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return result
