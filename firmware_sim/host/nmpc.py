"""The generated NMPC in the loop: cffi wrappers with the runner's controller protocol, of the
flight controller quad_flight_step (the NMPC handing over to the linear MPCs on every step it does
not solve) or, for the NMPC alone (benchmarks, its own fallback), quad_nmpc_step.

Controllers (`make_nmpc_controller`), each handing over to the linear MPCs:
    nmpc        the rti C (one Gauss-Newton SQP iteration per step, ADMM/Riccati QP)
    nmpc-sqp    the sqp C (sqpmethod + qrqp to convergence), double
    nmpc-ipopt  quadmpc.firmware_sim.reference.ipopt.IpoptController (Python, IPOPT, shifted
                primal-dual warm start; its handover is the Python linear reference)

Every StepResult carries the one NMPC status on all four axis entries and the iteration count
(rti: ADMM iterations; sqp: SQP iterations; IPOPT: its iterations) likewise; d_hat is the linear
MPCs' while they are in control, else 0 (the NMPC's own EKF, [nmpc] estimator = "ekf", reports through
NmpcC.estimate). For the C controllers solve_time_c_us comes from CLOCK_MONOTONIC
read around quad_nmpc_step inside the extension (a host-only shim, not part of the generated C).

The generated C keeps its state in static memory, so all instances built from identical sources
share one state: fly one at a time (the runner's reset() at the start of each run is enough).
"""
from __future__ import annotations

import hashlib
import subprocess
from pathlib import Path

import numpy as np
from quadmpc.codegen.config import Config, override
from quadmpc.codegen.emit_linear import generate
from quadmpc.codegen.emit_nmpc import generate_nmpc, real_cflags
from quadmpc.codegen.nmpc_problem import nmpc_problem
from quadmpc.codegen.output import generator_hash, tree_digest
from quadmpc.firmware_sim.host.cbuild import HOST_CFLAGS, build_extension, header_cdef
from quadmpc.firmware_sim.paths import cache_dir, cache_lock
from quadmpc.firmware_sim.protocol import StepResult
from quadmpc.firmware_sim.reference.ipopt import IpoptController

NMPC_CONTROLLERS = ("nmpc", "nmpc-sqp", "nmpc-ipopt")
MODEL_SOURCE = {"rti": "quad_nmpc_model.c", "sqp": "quad_nmpc_nlp.c"}

_SHIM_CDEF = """
double host_step(const quad_real x[12], const quad_real ref[4], quad_real u[4], {info} *info);
"""

# Host-only timing shim (Python.h, included first by cffi, already selects POSIX clock_gettime).
_SHIM = r"""
#include <time.h>
#include "{header}"

/* {step}, timed: returns its wall time in microseconds (CLOCK_MONOTONIC). */
static double host_step(const quad_real x[12], const quad_real ref[4], quad_real u[4], {info} *info)
{{
    struct timespec t0, t1;
    clock_gettime(CLOCK_MONOTONIC, &t0);
    {step}(x, ref, u, info);
    clock_gettime(CLOCK_MONOTONIC, &t1);
    return (double)(t1.tv_sec - t0.tv_sec) * 1e6 + (double)(t1.tv_nsec - t0.tv_nsec) * 1e-3;
}}
"""


def build_nmpc(folder: str | Path, solver: str, real: str):
    """Build the generated NMPC in `folder` (solver 'rti' or 'sqp') into a cffi module (.ffi, .lib)."""
    folder = Path(folder)
    sources = [folder / "quad_nmpc.c", folder / MODEL_SOURCE[solver]]
    cdef = header_cdef(folder / "quad_nmpc.h") + _SHIM_CDEF.format(info="quad_nmpc_info")
    shim = _SHIM.format(header="quad_nmpc.h", step="quad_nmpc_step", info="quad_nmpc_info")
    return build_extension(f"quad_nmpc_{solver}_{real}", cdef, shim, [folder],
                           sources=sources, cflags=HOST_CFLAGS + tuple(real_cflags(real)))


def build_flight(tree: str | Path, real: str):
    """Build the flight controller of a generated tree (its Makefile's `make flight`: the linear
    MPCs, the NMPC in nmpc/ and the handover) into a cffi module (.ffi, .lib)."""
    tree = Path(tree)
    key = hashlib.sha256((tree_digest(tree) + " ".join(HOST_CFLAGS)).encode()).hexdigest()[:12]
    build = cache_dir("c", f"flight_{key}")
    folders = [tree, tree / "nmpc"]
    cdef = header_cdef(tree / "quad_flight.h", folders) + _SHIM_CDEF.format(info="quad_flight_info")
    shim = _SHIM.format(header="quad_flight.h", step="quad_flight_step", info="quad_flight_info")
    # the archive is read while the lock is held: another process's `make flight` rewrites it
    with cache_lock(f"c-flight_{key}"):
        subprocess.run(["make", "-s", "-C", str(tree), "flight", f"BUILD={build}", "CC=gcc",
                        f"CFLAGS={' '.join(HOST_CFLAGS)}"], check=True, capture_output=True, text=True)
        return build_extension(f"quad_flight_{real}", cdef, shim, folders, objects=[build / "libquad_flight.a"],
                               cflags=HOST_CFLAGS + tuple(real_cflags(real)))


def generated_dir(config: Config, solver: str = "rti", real: str = "double", N: int | None = None) -> Path:
    """The NMPC C of `config` generated from the current code, in the build cache
    (nmpc/<solver>_<real>_N<N>_<config hash>-<generator hash>; generated on first use)."""
    N = config.nmpc.N if N is None else N
    folder = cache_dir("nmpc") / f"{solver}_{real}_N{N}_{config.hash}-{generator_hash()}"
    with cache_lock(f"nmpc-{folder.name}"):
        if not (folder / "manifest.json").exists():
            generate_nmpc(config, folder, solver=solver, real=real, N=N)
    return folder


class NmpcC:
    """The generated NMPC C (rti or sqp) behind the runner's controller protocol.

    config: the design config ([nmpc] for N, h, Q, R, soft limits); N overrides the horizon.
    handover: fly the flight controller (quad_flight_step: the linear MPCs take over whenever the
    NMPC does not solve), generated as a whole tree into the build cache
    (flight/<solver>_<real>_N<N>_<config hash>-<generator hash>); False: the NMPC alone
    (quad_nmpc_step and its own fallback, the shifted plan then hover), in nmpc/... of the cache.
    self.folder is the NMPC's folder either way; self.tree the whole tree (handover only).
    """

    def __init__(self, config: Config, solver: str = "rti", real: str = "double", N: int | None = None,
                 handover: bool = True):
        self.prob = nmpc_problem(config, N)
        self.solver = solver
        self.real = real
        self.handover = handover
        self.name = "nmpc" if solver == "rti" else "nmpc-sqp"
        key = f"{solver}_{real}_N{self.prob.N}_{config.hash}-{generator_hash()}"
        if handover:
            self.tree = cache_dir("flight") / key
            self.folder = self.tree / "nmpc"
            with cache_lock(f"flight-{key}"):
                if not (self.tree / "manifest.json").exists():
                    generate(override(config, {"nmpc": {"N": self.prob.N, "solver": solver}}), self.tree, real,
                             with_nmpc=True)
            module = build_flight(self.tree, real)
        else:
            self.tree = None
            self.folder = generated_dir(config, solver, real, self.prob.N)
            module = build_nmpc(self.folder, solver, real)
        self.ffi, self.lib = module.ffi, module.lib
        self._x = self.ffi.new("quad_real[12]")
        self._ref = self.ffi.new("quad_real[4]")
        self._u = self.ffi.new("quad_real[4]")
        self._info = self.ffi.new("quad_flight_info *" if handover else "quad_nmpc_info *")
        self.reset()

    def reset(self) -> None:
        (self.lib.quad_flight_init if self.handover else self.lib.quad_nmpc_init)()

    def set_estimator(self, enabled: bool) -> None:
        """The linear MPCs' disturbance estimates (the NMPC has none)."""
        if self.handover:
            self.lib.quad_flight_set_estimator(1 if enabled else 0)

    def step_raw(self, x: np.ndarray, ref: np.ndarray) -> tuple[np.ndarray, dict, float]:
        """One C step: (u (4,), info {status, fallback, iterations, kkt, linear_in_control, d_hat},
        C wall time in microseconds)."""
        for i in range(12):
            self._x[i] = float(x[i])
        for i in range(4):
            self._ref[i] = float(ref[i])
        t_us = self.lib.host_step(self._x, self._ref, self._u, self._info)
        nmpc = self._info.nmpc if self.handover else self._info
        linear = bool(self._info.linear_in_control) if self.handover else False
        u = np.array([self._u[i] for i in range(4)])
        return u, dict(status=nmpc.status, fallback=nmpc.fallback, iterations=nmpc.iterations,
                       kkt=float(nmpc.kkt), linear_in_control=linear,
                       d_hat=float(self._info.linear.d_hat) if linear else 0.0), float(t_us)

    def estimate(self) -> tuple[np.ndarray, int]:
        """[nmpc] estimator = "ekf": the EKF's estimate s = [x (12), d (4)] after the last step and the
        number of that step's measurements it rejected (-1: no estimate), quad_nmpc_estimate."""
        s = self.ffi.new("quad_real[16]")
        rejected = self.lib.quad_nmpc_estimate(s)
        return np.array([s[i] for i in range(16)]), int(rejected)

    def step(self, x: np.ndarray, ref: np.ndarray) -> StepResult:
        u, info, t_us = self.step_raw(x, ref)
        self.info = info
        return StepResult(u, np.full(4, info["status"]), np.full(4, info["iterations"]), info["d_hat"], t_us)


def make_nmpc_controller(kind: str, config: Config, N: int | None = None, real: str = "double", linear=None):
    """The controller named `kind` (NMPC_CONTROLLERS), handing over to the linear MPCs; real applies
    to 'nmpc' (the sqp C is double); linear: the Python linear reference IPOPT hands over to."""
    if kind == "nmpc":
        return NmpcC(config, "rti", real, N)
    if kind == "nmpc-sqp":
        return NmpcC(config, "sqp", "double", N)
    if kind == "nmpc-ipopt":
        return IpoptController(nmpc_problem(config, N), linear=linear)
    raise ValueError(f"unknown NMPC controller {kind!r}; allowed: {', '.join(NMPC_CONTROLLERS)}")
