"""Emit the dual active-set QP solver (templates/qp/) into a generated tree: quad_qp.h (internal
header), quad_qp.c (the algorithm, its tolerances in the build's real type) and quad_qp_data.c (every
axis QP in least-distance form, codegen.active_set). Used by emit_linear when [qp] solver is
"active_set"; the tree then needs none of OSQP's sources."""
from __future__ import annotations

from pathlib import Path

import numpy as np

from .active_set import REFINE_STEPS, split
from .config import AXES
from .design import Design
from .output import c_number

FILES = ("quad_qp.h", "quad_qp.c", "quad_qp_data.c")


def _numbers(a, real: str) -> list:
    return [c_number(v, real) for v in np.asarray(a, dtype=float).ravel()]


# the C type of the sparse rows' column indices: one byte while every matrix has at most 256 columns
# (the seed's QPs: 113), two for the long terminal sets of fast sample times (100 Hz: 345)
COLUMN_TYPES = ((256, "unsigned char"), (65536, "unsigned short"))


def column_type(columns: int) -> str:
    """The smallest C type of COLUMN_TYPES that indexes `columns` columns."""
    for most, ctype in COLUMN_TYPES:
        if columns <= most:
            return ctype
    raise ValueError(f"{columns} columns: more than the sparse rows can index")


def _sparse(A: np.ndarray, name: str, real: str) -> dict:
    """A matrix by rows, sparse: {name}row (offsets), {name}col, {name}val (one line a row), {name}nnz."""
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


def _axis_context(d: Design, a: str, real: str) -> dict:
    """One axis' data; what the final check reads in two parts (split: hi as the real type
    rounds it, lo the rest), the lo arrays named with _lo (mlo: M's values)."""
    q = d.axes[a].active_set
    ecol = np.flatnonzero(np.any(q.E != 0, axis=0))      # the other parameters move no bound
    E_hi, E_lo = split(q.E[:, ecol].T, real)
    M_hi, M_lo = split(q.M, real)
    parts = _two_parts({"el": q.el, "eu": q.eu, "rinv": q.rinv, "zc": q.zc}, real)
    mlo = [", ".join(_numbers(lo[row != 0], real)) for row, lo in zip(M_hi, M_lo) if np.any(row != 0)]
    g = d.axes[a].degraded                        # only its bounds and cold set differ (codegen.design)
    degraded = None if g is None else dict(**_two_parts({"el": g.el, "eu": g.eu}, real),
                                            cold=[str(int(s)) for s in g.cold])
    return dict(**_sparse(M_hi, "m", real), **_sparse(q.G, "g", real), **parts, mlo=mlo, name=a, ne=len(ecol),
                degraded=degraded,
                ecol=[str(c) for c in ecol], n=q.n, nz=q.nz, nc=q.nc, nt=q.nt, max_iter=q.max_iter,
                G=[", ".join(_numbers(row, real)) for row in q.G],
                E=[", ".join(_numbers(col, real)) for col in E_hi], E_lo=[", ".join(_numbers(col, real)) for col in E_lo],
                cold=[str(int(s)) for s in q.cold])


def qp_context(d: Design, real: str) -> dict:
    axes = [_axis_context(d, a, real) for a in AXES]
    tol = d.config.active_set.tolerances[real]
    return dict(config_hash=d.config.hash, real=real, axes=axes, max_nz=max(a["nz"] for a in axes),
                col_type=column_type(max(max(a["nz"], a["nc"]) for a in axes)),
                max_nc=max(a["nc"] for a in axes), max_nt=max(a["nt"] for a in axes), primal_tol=c_number(tol.primal, real),
                final_tol=c_number(tol.final, real),
                dual_tol=c_number(tol.dual, real), pivot_tol=c_number(tol.pivot, real),
                inf=c_number(np.inf, real), refine_steps=REFINE_STEPS)


def write_qp(d: Design, out: Path, real: str, env) -> None:
    """Render the solver's files into the folder `out` with the jinja2 environment `env`."""
    ctx = qp_context(d, real)
    for name in FILES:
        (out / name).write_text(env.get_template(f"qp/{name}.j2").render(**ctx))
