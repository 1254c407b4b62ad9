"""TinyMPC peer: runs inside build/peers/tinympc-venv (python tinympc_peer.py PROBLEM RESULT).

PROBLEM (a "tinympc-problem" document, see peer_io) holds per subsystem the discrete model, the
matrices to hand to TinyMPC's setup, the horizon N (number of inputs; TinyMPC counts N + 1 knot
points), per-state input and state bounds and the initial states. Every state is solved in the
given order by one solver object, so each solve starts from the previous one's iterates (TinyMPC's
own warm start, unshifted). Each solve is timed with perf_counter_ns twice: the whole public call
(set_x0 + TinyMPC.solve, which also copies the solution into numpy) and the C++ solve alone
(the pybind method TinyMPC.solve calls). Bounds are re-sent only when they change, untimed.

RESULT (a "tinympc-result" document): per subsystem the first input, the whole input plan,
iterations, TinyMPC's solved flag and both times in microseconds.
"""
from __future__ import annotations

import os
import sys
import time

import numpy as np

try:
    from . import peer_io
except ImportError:          # run as a script inside the peer venv
    import peer_io

BIG = 1e17                   # TinyMPC's own stand-in for infinity (TinyMPC._infty)


def knot_bounds(lo, hi, n: int, N: int) -> tuple[np.ndarray, np.ndarray]:
    """(x_min, x_max) of shape (n, N + 1) for TinyMPC's knot points x_0..x_N: knot 0 (the
    measured state, fixed by the dynamics) unbounded, knots 1..N the given bounds (n,), with
    infinities replaced by BIG."""
    lo = np.where(np.isfinite(lo), lo, -BIG)
    hi = np.where(np.isfinite(hi), hi, BIG)
    x_min = np.full((n, N + 1), -BIG)
    x_max = np.full((n, N + 1), BIG)
    x_min[:, 1:] = np.asarray(lo, dtype=float)[:, None]
    x_max[:, 1:] = np.asarray(hi, dtype=float)[:, None]
    return x_min, x_max


class Sequence:
    """One TinyMPC solver for one subsystem problem of the document, and its bound updates."""

    def __init__(self, prob: dict, settings: dict):
        import tinympc

        A, B = np.array(prob["A"], dtype=float), np.array(prob["B"], dtype=float)
        self.n, self.m = B.shape
        self.N = int(prob["N"])
        self.solver = tinympc.TinyMPC()
        self.solver.setup(A, B, np.array(prob["Q_setup"], dtype=float), np.array(prob["R_setup"], dtype=float),
                          self.N + 1, rho=float(settings["rho"]), verbose=False,
                          abs_pri_tol=float(settings["abs_pri_tol"]), abs_dua_tol=float(settings["abs_dua_tol"]),
                          max_iter=int(settings["max_iter"]), check_termination=int(settings["check_termination"]))
        self.x0 = np.array(prob["x0"], dtype=float)
        self.u_lo, self.u_hi = np.array(prob["u_lo"], dtype=float), np.array(prob["u_hi"], dtype=float)
        self.x_lo, self.x_hi = np.array(prob["x_lo"], dtype=float), np.array(prob["x_hi"], dtype=float)
        self._last = None
        self.bound_updates = 0

    def bounds_for(self, k: int) -> None:
        """Send state k's bounds to TinyMPC if they differ from the last ones sent (untimed)."""
        key = (self.u_lo[k], self.u_hi[k], tuple(self.x_lo[k]), tuple(self.x_hi[k]))
        if key != self._last:
            x_min, x_max = knot_bounds(self.x_lo[k], self.x_hi[k], self.n, self.N)
            self.solver.set_bound_constraints(x_min, x_max, np.full((self.m, self.N), self.u_lo[k]),
                                              np.full((self.m, self.N), self.u_hi[k]))
            self._last = key
            self.bound_updates += 1


def solve_sequence(prob: dict, settings: dict) -> dict:
    """Every state of `prob` in order through the public API, timed per call."""
    seq = Sequence(prob, settings)
    out = {"u0": [], "u": [], "iterations": [], "solved": [], "call_us": []}
    for k, x0 in enumerate(seq.x0):
        seq.bounds_for(k)
        x0 = np.ascontiguousarray(x0)
        t0 = time.perf_counter_ns()
        seq.solver.set_x0(x0)
        sol = seq.solver.solve()
        out["call_us"].append((time.perf_counter_ns() - t0) / 1e3)
        info = seq.solver._solver.solution
        out["iterations"].append(int(info.iter))
        out["solved"].append(bool(info.solved))
        u = np.asarray(sol["controls_all"], dtype=float).reshape(-1, seq.m)
        out["u0"].append(float(u[0, 0]))
        out["u"].append(u[:, 0].tolist())
    out["bound_updates"] = seq.bound_updates
    return out


def solve_only_times(prob: dict, settings: dict) -> list:
    """The same sequence on a fresh solver, timing only the C++ solve (the pybind method that
    TinyMPC.solve wraps); the iterates evolve exactly as in solve_sequence."""
    seq = Sequence(prob, settings)
    core = seq.solver._solver
    times = []
    for k, x0 in enumerate(seq.x0):
        seq.bounds_for(k)
        core.set_x0(np.ascontiguousarray(x0))
        t0 = time.perf_counter_ns()
        core.solve()
        times.append((time.perf_counter_ns() - t0) / 1e3)
    return times


def main(argv) -> int:
    problem_path, result_path = argv[1], argv[2]
    doc = peer_io.read(problem_path, "tinympc-problem")
    settings = doc["settings"]
    from importlib.metadata import version

    import tinympc  # noqa: F401  (fail here, before redirecting stdout, if it is missing)
    # TinyMPC's C++ prints "Solver converged in N iterations" on std::cout at every solve: send
    # the process's stdout to /dev/null while solving (the result goes to a file).
    saved = os.dup(1)
    devnull = os.open(os.devnull, os.O_WRONLY)
    sys.stdout.flush()
    os.dup2(devnull, 1)
    try:
        results = {}
        for name, prob in doc["problems"].items():
            r = solve_sequence(prob, settings)
            r["solve_us"] = solve_only_times(prob, settings)
            results[name] = r
    finally:
        sys.stdout.flush()
        os.dup2(saved, 1)
        os.close(devnull)
    peer_io.write(result_path, "tinympc-result",
                  {"versions": {"tinympc": version("tinympc"), "numpy": np.__version__,
                                "python": sys.version.split()[0]},
                   "settings": settings, "problems": results})
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv))
