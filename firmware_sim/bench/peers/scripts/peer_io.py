"""The exchange format between `quadmpc bench --parts peers` (main venv) and the peer scripts (peer venvs).

One JSON object per file, {"format": FORMAT, "kind": ..., ...}. numpy arrays travel as nested
lists; Python's float repr round-trips every double exactly, so nothing is lost. Non-finite
numbers are written as the strings "inf", "-inf" and "nan" (JSON has none of them) and read back
as floats. Standard library only: both sides import this file.
"""
from __future__ import annotations

import json
import math
import os
from pathlib import Path

FORMAT = 1
_NONFINITE = {"inf": math.inf, "-inf": -math.inf, "nan": math.nan}


def plain(value):
    """value with numpy arrays/scalars turned into lists/floats/ints and non-finite floats into strings."""
    if hasattr(value, "tolist") and not isinstance(value, (str, bytes)):
        value = value.tolist()
    if isinstance(value, dict):
        return {str(k): plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [plain(v) for v in value]
    if isinstance(value, float) and not math.isfinite(value):
        return "nan" if math.isnan(value) else ("inf" if value > 0 else "-inf")
    return value


def _restore(value):
    if isinstance(value, dict):
        return {k: _restore(v) for k, v in value.items()}
    if isinstance(value, list):
        return [_restore(v) for v in value]
    if isinstance(value, str) and value in _NONFINITE:
        return _NONFINITE[value]
    return value


def write(path, kind: str, payload: dict) -> Path:
    """Write payload as a `kind` document (atomically: a reader never sees half a file)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    doc = {"format": FORMAT, "kind": kind}
    doc.update(plain(payload))
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(doc, allow_nan=False) + "\n")
    os.replace(tmp, path)
    return path


def read(path, kind: str) -> dict:
    """Read a `kind` document written by `write`; refuses another kind or format."""
    doc = json.loads(Path(path).read_text())
    if doc.get("format") != FORMAT or doc.get("kind") != kind:
        raise ValueError(f"{path}: expected a {kind!r} document of format {FORMAT}, "
                         f"got kind {doc.get('kind')!r} format {doc.get('format')!r}")
    return _restore(doc)
