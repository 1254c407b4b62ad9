"""The pin of a generated tree: what must be the same wherever it is generated, and what may move.

The generated C carries numbers that LAPACK and BLAS computed (Kalman gains, condensed QP data).
With the same tools, a CPU's BLAS kernel (OpenBLAS picks one per CPU: Haswell, Zen, Sandybridge,
Nehalem, ...) still sums in its own order, and such a number moves in its 12th significant digit.
So a file is pinned by its text, not its bytes:

- tokens: the SHA-256 of the file with every number literal replaced by one placeholder. Every
  name, operator, comment and the count and places of the numbers must be identical.
- numbers: every number literal within RTOL of its pinned value (ATOL near zero, where a value is
  the rounding residue of a cancellation).

The pin cannot keep 40 000 numbers, so it keeps a hash of them on a grid of the tolerance. A number
v sits at t(v) = asinh(v / (ATOL / RTOL)) / RTOL, so that one unit of t is RTOL relative (ATOL
absolute near zero). Rounding t to the grid would make a value close to a grid line change cell
with any move; so each number is rounded on whichever of two grids, offset by half a cell, leaves it
farther from a cell's edge (at least a quarter cell), and the pin keeps that choice, one bit per
number. A tree then matches its pin when every number is within a quarter of the tolerance of the
pinned value, and never when one moved by a whole tolerance or more.

A file's bytes and SHA-256 stay in the manifest as information: on the machine that made the pin
they are the bytes, elsewhere they may differ in the numbers' last digits.
"""
from __future__ import annotations

import hashlib
import math
import re
from pathlib import Path

from .output import file_hashes

RTOL = 1e-9      # relative; 60x below float's resolution (6e-8): at most a float's last bit moves
ATOL = 1e-12     # absolute, for values near zero; the smallest design value in the C is 1e-6
# A C, JSON or Makefile number literal (integer, decimal or exponent form; its float suffix, which is
# text), not part of a name or of a hex literal.
NUMBER = re.compile(r"(?<![\w.])([-+]?(?:\d+\.\d*|\.\d+|\d+)(?:[eE][-+]?\d+)?)([fF]?)(?![\w.])")
PLACEHOLDER = "\0"
# Files derived from the others (their hashes), pinned through the files they list.
DERIVED = "manifest.json"


def _position(v: float) -> float:
    """v on the tolerance grid: one unit is RTOL relative, ATOL absolute near zero (for the
    largest doubles, whose scaling overflows, asinh's logarithm)."""
    x = v * (RTOL / ATOL)
    if not math.isfinite(x):
        return math.copysign(math.log(2) + math.log(abs(v)) + math.log(RTOL / ATOL), v) / RTOL
    return math.asinh(x) / RTOL


def _split(text: str) -> tuple[str, list[float]]:
    """(the SHA-256 of the text with every number replaced by the placeholder, the numbers' grid
    positions). A literal beyond the double range stays text: a hex hash may read as one
    (001e074278401817)."""
    positions = []

    def placeholder(m):
        v = float(m.group(1))
        if math.isinf(v):
            return m.group(0)
        positions.append(_position(v))
        return PLACEHOLDER + m.group(2)

    return hashlib.sha256(NUMBER.sub(placeholder, text).encode()).hexdigest(), positions


def _cells_sha(positions: list[float], grid: list[int]) -> str:
    """SHA-256 of the cell of each number on its grid (0: cells at whole units, 1: offset by half)."""
    cells = ",".join(str(math.floor(t + 0.5 * g)) for t, g in zip(positions, grid))
    return hashlib.sha256(cells.encode()).hexdigest()


def _grid_hex(grid: list[int]) -> str:
    """The grid choices, four numbers a hex digit (padded with zeros)."""
    bits = grid + [0] * (-len(grid) % 4)
    return "".join(f"{int(''.join(map(str, bits[i:i + 4])), 2):x}" for i in range(0, len(bits), 4))


def _grid_bits(text: str, count: int) -> list[int]:
    return [int(b) for c in text for b in f"{int(c, 16):04b}"][:count]


def pin_text(text: str) -> dict:
    """The pin of one file's text: {"tokens", "numbers", "grid", "cells"}."""
    tokens, positions = _split(text)
    # on grid 0 a number is a quarter cell or more from an edge when its fraction is in [0.25, 0.75)
    grid = [0 if 0.25 <= t - math.floor(t) < 0.75 else 1 for t in positions]
    return {"tokens": tokens, "numbers": len(positions), "grid": _grid_hex(grid),
            "cells": _cells_sha(positions, grid)}


def manifest_files(folder: Path) -> dict:
    """The manifest's "files" of the tree `folder`: every file (relative POSIX path) with its
    "bytes" and "sha256", and but for the derived manifests its pin (pin_text)."""
    files = file_hashes(folder)
    for rel, entry in files.items():
        if Path(rel).name != DERIVED:
            entry.update(pin_text((folder / rel).read_text()))
    return files


def mismatches(files: dict, folder: Path) -> list[str]:
    """What in the tree `folder` breaks the pin of a manifest's `files` (manifest_files), one
    line each; empty when the tree matches."""
    pinned = {rel for rel in files if Path(rel).name != DERIVED}
    found = {p.relative_to(folder).as_posix() for p in folder.rglob("*") if p.is_file() and p.name != DERIVED}
    problems = [f"{rel}: not in the pin" for rel in sorted(found - pinned)]
    problems += [f"{rel}: missing" for rel in sorted(pinned - found)]
    for rel in sorted(found & pinned):
        pin, text = files[rel], (folder / rel).read_text()
        tokens, positions = _split(text)
        if "tokens" not in pin:
            problems.append(f"{rel}: the manifest holds no pin of it (made before codegen.pin)")
        elif tokens != pin["tokens"] or len(positions) != pin["numbers"]:
            problems.append(f"{rel}: its text (everything but the numbers' values) differs")
        elif _cells_sha(positions, _grid_bits(pin["grid"], len(positions))) != pin["cells"]:
            problems.append(f"{rel}: a number is off its pinned value by more than the tolerance "
                            f"({RTOL:g} relative, {ATOL:g} near zero)")
    return problems


def settings(manifest: dict) -> dict:
    """Every entry of a manifest but its files: the config, tools and sizes, pinned exactly."""
    return {k: v for k, v in manifest.items() if k != "files"}


def still_pins(previous: dict, manifest: dict, folder: Path) -> bool:
    """Whether the manifest `previous` pins the tree `folder` whose own manifest is `manifest`."""
    return settings(previous) == settings(manifest) and not mismatches(previous.get("files", {}), folder)
