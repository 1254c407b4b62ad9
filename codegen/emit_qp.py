"""Emit the dual active-set QP solver (templates/qp/) into a generated tree: quad_qp.h (internal
header), quad_qp.c (the algorithm, its tolerances in the build's real type) and quad_qp_data.c (every
axis QP in least-distance form, codegen.active_set). Used by emit_linear when [qp] solver is
"active_set"; the tree then needs none of OSQP's sources."""
from __future__ import annotations

from pathlib import Path

import numpy as np

from .active_set import LONG_QP, REFINE_STEPS, split
from .config import AXES
from .design import Design
from .output import c_number

FILES = ("quad_qp.h", "quad_qp.c", "quad_qp_data.c")


def _numbers(a, real: str) -> list:
    return [c_number(v, real) for v in np.asarray(a, dtype=float).ravel()]


ONE_BYTE_COLUMNS = 256     # the sparse rows index their columns with one byte
# Past this many rows (a long QP, codegen.active_set) the Gram matrix is kept once, its lower
# triangle packed by rows, instead of dense and again as sparse rows (whose columns then no longer
# fit a byte): a 100 Hz terminal set gives the x/y QPs 345 rows, whose dense and sparse Gram
# matrices (0.48 + 0.64 MB in float) would not fit a flight controller's 1 MB of flash; packed they
# take 0.24 MB. Below it the sparse rows skip G's zeros. The packed solver has the factored
# terminal rows' path, which the design takes past the same count.
PACKED_ABOVE = LONG_QP
assert PACKED_ABOVE <= ONE_BYTE_COLUMNS


def _sparse(A: np.ndarray, name: str, real: str) -> dict:
    """A matrix by rows, sparse: {name}row (offsets), {name}col, {name}val (one line a row), {name}nnz."""
    if A.shape[1] > ONE_BYTE_COLUMNS:
        raise ValueError(f"{A.shape[1]} columns: the sparse rows index columns with one byte")
    cols = [np.flatnonzero(row) for row in A]
    rows = np.concatenate(([0], np.cumsum([len(c) for c in cols])))
    return {f"{name}row": [str(v) for v in rows], f"{name}nnz": int(rows[-1]),
            f"{name}col": [", ".join(str(j) for j in c) for c in cols if len(c)],
            f"{name}val": [", ".join(_numbers(row[c], real)) for row, c in zip(A, cols) if len(c)]}


def _two_parts(vectors: dict, real: str) -> dict:
    """Each named vector as its hi part (name) and lo part (name_lo), as split gives them."""
    parts = {}
    for name, v in vectors.items():
        hi, lo = split(v, real)
        parts[name], parts[f"{name}_lo"] = _numbers(hi, real), _numbers(lo, real)
    return parts


def _axis_context(d: Design, a: str, real: str, packed: bool) -> dict:
    """One axis' data; what the final check reads in two parts (split: hi as the real type
    rounds it, lo the rest), the lo arrays named with _lo (mlo: M's values). packed: G as its lower
    triangle by rows (G) and its rows before the terminal ones, G[:t0, :t0], as sparse rows (g), else
    dense (G) and as sparse rows (g)."""
    q = d.axes[a].active_set
    ecol = np.flatnonzero(np.any(q.E != 0, axis=0))      # the other parameters move no bound
    E_hi, E_lo = split(q.E[:, ecol].T, real)
    M_hi, M_lo = split(q.M, real)
    parts = _two_parts({"el": q.el, "eu": q.eu, "rinv": q.rinv, "zc": q.zc}, real)
    mlo = [", ".join(_numbers(lo[row != 0], real)) for row, lo in zip(M_hi, M_lo) if np.any(row != 0)]
    g = d.axes[a].degraded                        # only its bounds and cold set differ (codegen.design)
    degraded = None if g is None else dict(**_two_parts({"el": g.el, "eu": g.eu}, real),
                                            cold=[str(int(s)) for s in g.cold])
    gram = _sparse(q.G[:q.t0, :q.t0] if packed else q.G, "g", real)
    factored = dict(t0=q.t0, tg=[", ".join(_numbers(row, real)) for row in q.TG],
                    tc=[", ".join(_numbers(row, real)) for row in q.TC] if packed else [])
    rows = [q.G[i, :i + 1] for i in range(q.nc)] if packed else q.G
    return dict(**_sparse(M_hi, "m", real), **gram, **parts, **factored, mlo=mlo, name=a, ne=len(ecol),
                degraded=degraded,
                ecol=[str(c) for c in ecol], n=q.n, nz=q.nz, nc=q.nc, nt=q.nt, max_iter=q.max_iter,
                G=[", ".join(_numbers(row, real)) for row in rows], G_size=sum(len(r) for r in rows),
                E=[", ".join(_numbers(col, real)) for col in E_hi], E_lo=[", ".join(_numbers(col, real)) for col in E_lo],
                cold=[str(int(s)) for s in q.cold])


def qp_context(d: Design, real: str) -> dict:
    packed = max(d.axes[a].active_set.nc for a in AXES) > PACKED_ABOVE
    if any((d.axes[a].active_set.t0 < d.axes[a].active_set.nc) != packed for a in AXES):
        raise ValueError("the packed solver takes every axis' terminal rows factored, the other none")
    axes = [_axis_context(d, a, real, packed) for a in AXES]
    tol = d.config.active_set.tolerances[real]
    return dict(config_hash=d.config.hash, real=real, axes=axes, max_nz=max(a["nz"] for a in axes),
                packed=packed,
                max_nc=max(a["nc"] for a in axes), max_nt=max(a["nt"] for a in axes), primal_tol=c_number(tol.primal, real),
                final_tol=c_number(tol.final, real),
                dual_tol=c_number(tol.dual, real), pivot_tol=c_number(tol.pivot, real),
                inf=c_number(np.inf, real), refine_steps=REFINE_STEPS)


def write_qp(d: Design, out: Path, real: str, env) -> None:
    """Render the solver's files into the folder `out` with the jinja2 environment `env`."""
    ctx = qp_context(d, real)
    for name in FILES:
        (out / name).write_text(env.get_template(f"qp/{name}.j2").render(**ctx))
