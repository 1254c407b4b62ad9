"""The generated QP solvers called directly, one axis QP at a time and timed in C, for the QP
tests and benchmark (the controller itself is firmware_sim/host/linear.py):

- ActiveSetC: quad_qp_solve of a tree generated with [qp] solver = "active_set", over a batch of
  parameters (cold, or each from its own warm working set);
- OsqpC: the generated OSQP workspace of an axis (osqp_update_data_vec, warm start or cold start,
  osqp_solve) of a tree generated with [qp] solver = "osqp".

Both wrap the tree's libquad_mpc.a (the same build the controller flies) in a cffi module with a
small host-only shim around the calls (clock_gettime, microseconds).
"""
from __future__ import annotations

import re
from pathlib import Path

import numpy as np
from quadmpc.codegen.config import AXES
from quadmpc.firmware_sim.host.cbuild import HOST_CFLAGS, build_extension, header_cdef
from quadmpc.firmware_sim.host.linear import build_library, real_type

CLOCK = """
#include <time.h>
static double elapsed_us(const struct timespec *a, const struct timespec *b)
{
    return (double)(b->tv_sec - a->tv_sec) * 1e6 + (double)(b->tv_nsec - a->tv_nsec) * 1e-3;
}
"""

ACTIVE_SET_CDEF = """
void qp_batch(int index, int count, const quad_real *theta, const quad_real *warm, quad_real *set,
              quad_real *lam, quad_real *z, quad_real *z0, int *status, int *iterations, double *us);
"""

ACTIVE_SET_SHIM = CLOCK + """
#include "quad_qp.h"
static const quad_qp_data *const QPS[] = { %s };

/* count solves of QPS[index]: theta (count x nt), warm (count x nc, or NULL: cold) */
static void qp_batch(int index, int count, const quad_real *theta, const quad_real *warm, quad_real *set,
                     quad_real *lam, quad_real *z, quad_real *z0, int *status, int *iterations, double *us)
{
    const quad_qp_data *qp = QPS[index];
    struct timespec a, b;
    int i;
    for (i = 0; i < count; i++) {
        clock_gettime(CLOCK_MONOTONIC, &a);
        status[i] = quad_qp_solve(qp, theta + i * qp->nt, warm != NULL ? warm + i * qp->nc : NULL,
                                  set + i * qp->nc, lam + i * qp->nc, z + i * qp->nz, z0 + i, iterations + i);
        clock_gettime(CLOCK_MONOTONIC, &b);
        us[i] = elapsed_us(&a, &b);
    }
}
"""

OSQP_CDEF = """
double osqp_timed(int axis, const OSQP_REAL *l, const OSQP_REAL *u, const OSQP_REAL *x, const OSQP_REAL *y,
                  OSQP_REAL *x_out, OSQP_REAL *y_out, int *status, int *iterations);
"""

OSQP_SHIM = """
#include "osqp.h"
{includes}
static OSQPSolver *const AXIS[4] = {{ {solvers} }};

/* one solve of an axis: new bounds, warm start (x and y, or NULL: cold), solve */
static double osqp_timed(int axis, const OSQPFloat *l, const OSQPFloat *u, const OSQPFloat *x, const OSQPFloat *y,
                         OSQPFloat *x_out, OSQPFloat *y_out, int *status, int *iterations)
{{
    OSQPSolver *s = AXIS[axis];
    struct timespec a, b;
    OSQPInt i, m, n;
    clock_gettime(CLOCK_MONOTONIC, &a);
    osqp_update_data_vec(s, NULL, l, u);
    if (x != NULL) {{
        osqp_warm_start(s, x, y);
    }} else {{
        osqp_cold_start(s);
    }}
    osqp_solve(s);
    clock_gettime(CLOCK_MONOTONIC, &b);
    osqp_get_dimensions(s, &m, &n);
    for (i = 0; i < n; i++) {{
        x_out[i] = s->solution->x[i];
    }}
    for (i = 0; i < m; i++) {{
        y_out[i] = s->solution->y[i];
    }}
    *status = (int)s->info->status_val;
    *iterations = (int)s->info->iter;
    return elapsed_us(&a, &b);
}}
"""


def _ptr(ffi, a: np.ndarray, ctype: str):
    return ffi.cast(f"{ctype} *", a.ctypes.data)


class ActiveSetC:
    """quad_qp_solve of the tree in gen_dir ([qp] solver = "active_set")."""

    def __init__(self, gen_dir: Path):
        gen_dir = Path(gen_dir).resolve()
        lib = build_library(gen_dir)
        header = (gen_dir / "quad_qp.h").read_text()
        self.qps = re.findall(r"^extern const quad_qp_data (\w+);", header, re.MULTILINE)   # the axes' QPs
        cdef = header_cdef(gen_dir / "quad_qp.h") + ACTIVE_SET_CDEF
        shim = ACTIVE_SET_SHIM % ", ".join(f"&{name}" for name in self.qps)
        self.module = build_extension(f"quad_qp_{real_type(gen_dir)}", cdef, shim,
                                      include_dirs=[gen_dir], objects=[lib])
        self.real = real_type(gen_dir)
        self.dtype = np.float32 if self.real == "float" else np.float64

    def solve(self, axis: str, theta: np.ndarray, warm: np.ndarray | None = None, degraded: bool = False) -> dict:
        """Solve the QPs of `axis` (degraded: its [degraded] QP, quad_qp_x_degraded) at parameters
        theta (K, nt), each from its warm working set (K, nc: signs per row) or cold (None). Arrays
        per solve: status, iterations, z0, set (K, nc), lam (K, nc), the plan z (K, nz) (as float64)
        and the solve's time us (microseconds, C clock)."""
        ffi, lib = self.module.ffi, self.module.lib
        theta = np.ascontiguousarray(np.atleast_2d(theta), dtype=self.dtype)
        K = theta.shape[0]
        name = f"quad_qp_{axis}_degraded" if degraded else f"quad_qp_{axis}"
        data = getattr(lib, name)
        nc = data.nc
        out = {"set": np.zeros((K, nc), self.dtype), "lam": np.zeros((K, nc), self.dtype), "z": np.zeros((K, data.nz), self.dtype),
               "z0": np.zeros(K, self.dtype), "status": np.zeros(K, np.intc), "iterations": np.zeros(K, np.intc),
               "us": np.zeros(K)}
        if warm is not None:
            warm = np.ascontiguousarray(warm, dtype=self.dtype)       # kept alive through the call
        w = ffi.NULL if warm is None else _ptr(ffi, warm, "quad_real")
        lib.qp_batch(self.qps.index(name), K, _ptr(ffi, theta, "quad_real"), w, _ptr(ffi, out["set"], "quad_real"),
                     _ptr(ffi, out["lam"], "quad_real"), _ptr(ffi, out["z"], "quad_real"), _ptr(ffi, out["z0"], "quad_real"),
                     _ptr(ffi, out["status"], "int"), _ptr(ffi, out["iterations"], "int"), _ptr(ffi, out["us"], "double"))
        return {k: (v.astype(float) if v.dtype != np.intc else v.astype(int)) for k, v in out.items()}


class OsqpC:
    """The generated OSQP workspaces of the tree in gen_dir ([qp] solver = "osqp")."""

    def __init__(self, gen_dir: Path):
        gen_dir = Path(gen_dir).resolve()
        lib = build_library(gen_dir)
        self.real = real_type(gen_dir)
        self.dtype = np.float32 if self.real == "float" else np.float64
        shim = CLOCK + OSQP_SHIM.format(includes="\n".join(f'#include "{a}_workspace.h"' for a in AXES),
                                solvers=", ".join(f"&{a}_solver" for a in AXES))
        cdef = OSQP_CDEF.replace("OSQP_REAL", self.real)
        self.module = build_extension(f"osqp_axes_{self.real}", cdef, shim,
                                      include_dirs=[gen_dir, gen_dir / "osqp", gen_dir / "osqp" / "inc" / "public"],
                                      objects=[lib], cflags=HOST_CFLAGS)

    def solve(self, axis: str, l: np.ndarray, u: np.ndarray, nz: int, warm: tuple | None = None) -> dict:
        """One solve of `axis` (nz variables) with bounds l, u (nc,) (infinities as OSQP's 1e30),
        warm-started from (x, y) or cold: x (nz,), y (nc,), the raw OSQP status value, iterations,
        time us."""
        ffi, lib = self.module.ffi, self.module.lib
        dt = self.dtype
        l = np.ascontiguousarray(np.clip(l, -1e30, 1e30), dtype=dt)
        u = np.ascontiguousarray(np.clip(u, -1e30, 1e30), dtype=dt)
        nc = len(l)
        x_out, y_out = np.zeros(nz, dt), np.zeros(nc, dt)
        status, iters = ffi.new("int *"), ffi.new("int *")
        if warm is None:
            x = y = ffi.NULL
        else:
            xw, yw = (np.ascontiguousarray(v, dtype=dt) for v in warm)
            x, y = _ptr(ffi, xw, self.real), _ptr(ffi, yw, self.real)
        us = lib.osqp_timed(AXES.index(axis), _ptr(ffi, l, self.real), _ptr(ffi, u, self.real), x, y,
                            _ptr(ffi, x_out, self.real), _ptr(ffi, y_out, self.real), status, iters)
        return {"x": x_out.astype(float), "y": y_out.astype(float), "status_val": status[0],
                "iterations": iters[0], "us": us}
