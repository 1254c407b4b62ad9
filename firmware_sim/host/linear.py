"""The generated linear controller as a Python object: libquad_mpc.a built by the generated
Makefile, wrapped with cffi (API mode) and stepped through the controller protocol
(quadmpc.firmware_sim.protocol).

The C of a config is generated into the build cache (generated/<real>/<config hash>-<generator
hash>), so an edited generator or config never flies a stale build, and the library is built out of
tree (c/<manifest hash>/) with the host flags. The cffi declarations are read from the generated
quad_mpc.h; a small host-only shim times each step with clock_gettime inside C (the generated code
itself has no clock).
"""
from __future__ import annotations

import hashlib
import re
import subprocess
from pathlib import Path

import numpy as np
from quadmpc.codegen.config import Config
from quadmpc.codegen.emit_linear import generate
from quadmpc.codegen.output import generator_hash, tree_digest
from quadmpc.firmware_sim.host.cbuild import HOST_CFLAGS, build_extension, header_cdef
from quadmpc.firmware_sim.paths import cache_dir, cache_lock
from quadmpc.firmware_sim.protocol import StepResult

SHIM_CDEF = """
double sil_step(const quad_real x[12], const quad_real ref[4], quad_real u[4], quad_mpc_info *info,
                int *result);
double sil_axis_us(int axis);
"""

SHIM = """
#include <time.h>
#include "quad_mpc.h"

/* host-only timing: a monotonic clock around the call, in microseconds */
static double elapsed_us(const struct timespec *a, const struct timespec *b)
{
    return (double)(b->tv_sec - a->tv_sec) * 1e6 + (double)(b->tv_nsec - a->tv_nsec) * 1e-3;
}

static double sil_step(const quad_real x[12], const quad_real ref[4], quad_real u[4],
                       quad_mpc_info *info, int *result)
{
    struct timespec a, b;
    clock_gettime(CLOCK_MONOTONIC, &a);
    *result = quad_mpc_step(x, ref, u, info);
    clock_gettime(CLOCK_MONOTONIC, &b);
    return elapsed_us(&a, &b);
}

#ifdef QUAD_MPC_PROFILING
/* the profiling hook of the generated step: per-axis time of the last step */
static struct timespec axis_begin[4];
static double axis_us[4];
void quad_mpc_profile(int event, int axis)
{
    struct timespec now;
    clock_gettime(CLOCK_MONOTONIC, &now);
    if (event == 0) {
        axis_begin[axis] = now;
    } else {
        axis_us[axis] = elapsed_us(&axis_begin[axis], &now);
    }
}
static double sil_axis_us(int axis) { return axis_us[axis]; }
#else
static double sil_axis_us(int axis) { (void)axis; return -1.0; }
#endif
"""


def real_type(gen_dir: Path) -> str:
    """'float' or 'double', as fixed in the generated header."""
    m = re.search(r"typedef (float|double) quad_real;", (gen_dir / "quad_mpc.h").read_text())
    if m is None:
        raise ValueError(f"{gen_dir}/quad_mpc.h does not define quad_real")
    return m.group(1)


def build_library(gen_dir: Path, cflags=HOST_CFLAGS) -> Path:
    """Run the generated Makefile out of tree; returns the path of libquad_mpc.a."""
    key = hashlib.sha256((tree_digest(gen_dir) + " ".join(cflags)).encode()).hexdigest()[:12]
    build = cache_dir("c", key)
    with cache_lock(f"c-{key}"):
        subprocess.run(["make", "-s", "-C", str(gen_dir), f"BUILD={build}", "CC=gcc",
                        f"CFLAGS={' '.join(cflags)}"], check=True, capture_output=True, text=True)
    return build / "libquad_mpc.a"


def load_library(gen_dir: Path, profiling: bool = False):
    """The cffi module of the controller generated in gen_dir (built on first use); with
    `profiling`, the step reports per-axis times through its profiling hook (sil_axis_us)."""
    gen_dir = Path(gen_dir).resolve()
    flags = HOST_CFLAGS + (("-DQUAD_MPC_PROFILING",) if profiling else ())
    lib = build_library(gen_dir, flags)
    real = real_type(gen_dir)
    cdef = header_cdef(gen_dir / "quad_mpc.h") + SHIM_CDEF
    return build_extension(f"quad_mpc_{real}", cdef, SHIM, include_dirs=[gen_dir], objects=[lib], cflags=flags)


def generated_dir(config: Config, real: str = "float") -> Path:
    """The linear C of `config` generated from the current code, in the build cache
    (generated/<real>/<config hash>-<generator hash>; generated on first use)."""
    out = cache_dir("generated", real) / f"{config.hash}-{generator_hash()}"
    with cache_lock(f"generated-{real}-{out.name}"):
        if not (out / "manifest.json").exists():
            generate(config, out, real)
    return out


class CController:
    """The generated C step behind the controller protocol (reset, set_estimator, step)."""

    def __init__(self, gen_dir: Path, profiling: bool = False):
        self.module = load_library(gen_dir, profiling)
        self.real = real_type(Path(gen_dir))
        self.name = f"c-{self.real}"
        ffi = self.module.ffi
        self.dtype = np.float32 if self.real == "float" else np.float64
        self._info = ffi.new("quad_mpc_info *")
        self._result = ffi.new("int *")
        self._u = np.zeros(4, dtype=self.dtype)
        self.reset()

    def reset(self, in_flight: bool = False) -> None:
        (self.module.lib.quad_mpc_init_in_flight if in_flight else self.module.lib.quad_mpc_init)()

    def set_estimator(self, enabled: bool) -> None:
        self.module.lib.quad_mpc_set_estimator(1 if enabled else 0)

    def step(self, x: np.ndarray, ref: np.ndarray) -> StepResult:
        ffi = self.module.ffi
        xc = np.ascontiguousarray(x, dtype=self.dtype)
        rc = np.ascontiguousarray(ref, dtype=self.dtype)
        t_us = self.module.lib.sil_step(ffi.cast("quad_real *", xc.ctypes.data),
                                        ffi.cast("quad_real *", rc.ctypes.data),
                                        ffi.cast("quad_real *", self._u.ctypes.data), self._info, self._result)
        info = self._info
        self.returned = int(self._result[0])      # what quad_mpc_step returned
        self.axis_us = [self.module.lib.sil_axis_us(a) for a in range(4)]
        return StepResult(self._u.astype(float), np.array(list(info.status), dtype=int),
                          np.array(list(info.iterations), dtype=int), float(info.d_hat), t_us,
                          glitches_rejected=int(info.glitches_rejected), v=np.array(list(info.v), dtype=float))
