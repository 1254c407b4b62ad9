"""acados peer: runs inside build/peers/acados-venv (python acados_peer.py PROBLEM RESULT WORKDIR).

The NMPC of SPEC §4 as an acados OCP (the 0.2 Python API: ocp.dims.N): the 12-state model as an
explicit ODE, integrated by acados' ERK with 4 stages and 1 step per shooting interval (classical
RK4 with h = tf / N, as ours), N shooting intervals, LINEAR_LS stage cost on y = [x; u] with
yref = [x_ref; us] and W = 2 diag(Q, R) / h: acados multiplies each stage cost 0.5 |y - yref|^2_W
by the interval length h, so the stage cost is exactly ours, (x - x_ref)' Q (x - x_ref) +
(u - us)' R (u - us); no terminal cost (ny_e = 0); the rotor box on every u_k; x_0 fixed to the
measured state. Solver: SQP_RTI, Gauss-Newton Hessian, acados' default QP solver
(PARTIAL_CONDENSING_HPIPM) with its default settings.

PROBLEM (an "acados-problem" document, see peer_io): the plant constants, h, Q, R, us, the rotor
limits and per horizon N the recorded segments (scenarios), each a list of NLP parameters p =
[x (12), ref the NLP sees (4)] (ours: positions already governed, yaw moved next to x's).

Two passes per horizon, each over every segment in order, starting each segment from hover:
  rti        one solve() (one SQP-RTI iteration) per state, initialized with the previous
             solution shifted one stage (the new last input hover, the new last state repeated,
             as our rti C shifts); timed with perf_counter_ns around solve() and by acados'
             own time_tot; the setter/getter calls around it (x0, yref, the shift) timed apart.
  converged  the same states, solve() repeated until neither the states nor the inputs of the
             plan move by more than `converge_tol` (SQP with full Gauss-Newton steps): acados'
             optimum of the same NLP, to compare with ours.

RESULT (an "acados-result" document): per horizon and pass the first inputs, statuses, times
(microseconds) and iteration counts, plus the build time and versions.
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

NX, NU = 12, 4


def quad_dynamics(ca, plant: dict):
    """(x, u, xdot = f(x, u)) as CasADi SX of the SPEC §1 model, from the plant constants:
    w' = I^-1 (M - w x I w), (roll, pitch, yaw)' = w, v' = F/m [sin p, -sin r cos p, cos r cos p]
    - g e_z, p' = v, with F = kF sum(u), M = (kF L (u1 - u3), kF L (u2 - u0), kM (u0 - u1 + u2 - u3))."""
    m, g = float(plant["mass"]), float(plant["gravity"])
    Ix, Iy, Iz = (float(v) for v in plant["inertia"])
    kF, kM, L = float(plant["k_F"]), float(plant["k_M"]), float(plant["arm"])
    x = ca.SX.sym("x", NX)
    u = ca.SX.sym("u", NU)
    wx, wy, wz = x[0], x[1], x[2]
    roll, pitch = x[3], x[4]
    F = kF * (u[0] + u[1] + u[2] + u[3])
    Mx = kF * L * (u[1] - u[3])
    My = kF * L * (u[2] - u[0])
    Mz = kM * (u[0] - u[1] + u[2] - u[3])
    wdot = ca.vertcat((Mx - wy * wz * (Iz - Iy)) / Ix,
                      (My - wz * wx * (Ix - Iz)) / Iy,
                      (Mz - wx * wy * (Iy - Ix)) / Iz)
    vdot = ca.vertcat(F / m * ca.sin(pitch),
                      -F / m * ca.sin(roll) * ca.cos(pitch),
                      F / m * ca.cos(roll) * ca.cos(pitch) - g)
    return x, u, ca.vertcat(wdot, x[0:3], vdot, x[6:9])


def stage_reference(p, us: float) -> np.ndarray:
    """yref (16,) = [x_ref (12); us (4)]: x_ref zero but yaw (index 5) and px py pz (9..11) from p."""
    y = np.zeros(NX + NU)
    y[5] = p[15]
    y[9:12] = p[12:15]
    y[NX:] = us
    return y


def cost_weight(Q, R, h: float) -> np.ndarray:
    """W of the LINEAR_LS stage cost such that h * 0.5 |y - yref|^2_W = our stage cost."""
    return np.diag(np.concatenate((np.asarray(Q, dtype=float), np.asarray(R, dtype=float)))) * 2.0 / h


def build_solver(doc: dict, N: int, workdir: str):
    """The acados SQP-RTI solver of the module docstring for horizon N, generated and compiled in
    workdir/N<N>/."""
    import casadi as ca
    from acados_template import AcadosModel, AcadosOcp, AcadosOcpSolver

    x, u, f = quad_dynamics(ca, doc["plant"])
    xdot = ca.SX.sym("xdot", NX)
    model = AcadosModel()
    model.name = f"quadmpc_peer_N{N}"
    model.x, model.u, model.xdot = x, u, xdot
    model.f_expl_expr = f
    model.f_impl_expr = xdot - f

    h = float(doc["h"])
    ocp = AcadosOcp()
    ocp.model = model
    ocp.dims.N = N
    ocp.cost.cost_type = "LINEAR_LS"
    ocp.cost.cost_type_e = "LINEAR_LS"
    Vx = np.zeros((NX + NU, NX))
    Vx[:NX, :] = np.eye(NX)
    Vu = np.zeros((NX + NU, NU))
    Vu[NX:, :] = np.eye(NU)
    ocp.cost.Vx, ocp.cost.Vu = Vx, Vu
    ocp.cost.W = cost_weight(doc["Q"], doc["R"], h)
    ocp.cost.yref = stage_reference(np.zeros(16), float(doc["us"]))
    ocp.cost.W_e = np.zeros((0, 0))
    ocp.cost.Vx_e = np.zeros((0, NX))
    ocp.cost.yref_e = np.zeros(0)
    ocp.constraints.lbu = np.full(NU, float(doc["u_min"]))
    ocp.constraints.ubu = np.full(NU, float(doc["u_max"]))
    ocp.constraints.idxbu = np.arange(NU)
    ocp.constraints.x0 = np.zeros(NX)
    so = ocp.solver_options
    so.tf = N * h
    so.nlp_solver_type = "SQP_RTI"
    so.hessian_approx = "GAUSS_NEWTON"
    so.integrator_type = "ERK"
    so.sim_method_num_stages = 4
    so.sim_method_num_steps = 1
    so.print_level = 0
    folder = os.path.join(workdir, f"N{N}")
    os.makedirs(folder, exist_ok=True)
    ocp.code_export_directory = os.path.join(folder, "c_generated_code")
    solver = AcadosOcpSolver(ocp, json_file=os.path.join(folder, "ocp.json"), verbose=False)
    settings = {"nlp_solver_type": so.nlp_solver_type, "qp_solver": so.qp_solver,
                "hessian_approx": so.hessian_approx, "integrator_type": so.integrator_type,
                "sim_method_num_stages": so.sim_method_num_stages,
                "sim_method_num_steps": so.sim_method_num_steps, "qp_solver_iter_max": so.qp_solver_iter_max,
                "qp_solver_cond_N": so.qp_solver_cond_N, "tf": so.tf}
    return solver, settings


class Plan:
    """The iterate of the solver (x_0..x_N, u_0..u_{N-1}) read, shifted and written back."""

    def __init__(self, solver, N: int, us: float):
        self.solver, self.N, self.us = solver, N, us

    def hover(self, x0) -> tuple[np.ndarray, np.ndarray]:
        return np.tile(np.asarray(x0, dtype=float), (self.N + 1, 1)), np.full((self.N, NU), self.us)

    def read(self) -> tuple[np.ndarray, np.ndarray]:
        s = self.solver
        return (np.array([s.get(k, "x") for k in range(self.N + 1)]),
                np.array([s.get(k, "u") for k in range(self.N)]))

    def write(self, X, U) -> None:
        s = self.solver
        for k in range(self.N):
            s.set(k, "x", X[k])
            s.set(k, "u", U[k])
        s.set(self.N, "x", X[self.N])

    def shifted(self, X, U) -> tuple[np.ndarray, np.ndarray]:
        Xs = np.vstack((X[1:], X[-1:]))
        Us = np.vstack((U[1:], np.full((1, NU), self.us)))
        return Xs, Us

    def set_problem(self, p) -> None:
        """x_0 = p[:12] and the stage references of p."""
        s = self.solver
        x0 = np.asarray(p[:NX], dtype=float)
        s.set(0, "lbx", x0)
        s.set(0, "ubx", x0)
        y = stage_reference(p, self.us)
        for k in range(self.N):
            s.cost_set(k, "yref", y)


def rti_pass(solver, N: int, us: float, segments) -> dict:
    plan = Plan(solver, N, us)
    out = {"u0": [], "status": [], "solve_us": [], "time_tot_us": [], "overhead_us": [], "qp_iter": []}
    for seg in segments:
        X = U = None
        for p in seg["p"]:
            t0 = time.perf_counter_ns()
            plan.set_problem(p)
            Xw, Uw = plan.hover(p[:NX]) if X is None else plan.shifted(X, U)
            plan.write(Xw, Uw)
            t1 = time.perf_counter_ns()
            status = solver.solve()
            t2 = time.perf_counter_ns()
            tot = float(np.asarray(solver.get_stats("time_tot")).ravel()[0])
            qp_iter = np.atleast_1d(solver.get_stats("qp_iter"))
            X, U = plan.read()
            t3 = time.perf_counter_ns()
            out["u0"].append(U[0].tolist())
            out["status"].append(int(status))
            out["solve_us"].append((t2 - t1) / 1e3)
            out["time_tot_us"].append(tot * 1e6)
            out["overhead_us"].append(((t1 - t0) + (t3 - t2)) / 1e3)
            out["qp_iter"].append(int(qp_iter.sum()))
    return out


def converged_pass(solver, N: int, us: float, segments, tol: float, max_iter: int) -> dict:
    plan = Plan(solver, N, us)
    out = {"u0": [], "iterations": [], "converged": [], "status": [], "residuals": []}
    for seg in segments:
        X = U = None
        for p in seg["p"]:
            plan.set_problem(p)
            Xw, Uw = plan.hover(p[:NX]) if X is None else plan.shifted(X, U)
            plan.write(Xw, Uw)
            done, status, it = False, 0, 0
            while it < max_iter and not done:
                status = solver.solve()
                it += 1
                Xn, Un = plan.read()
                done = max(np.abs(Xn - Xw).max(), np.abs(Un - Uw).max()) <= tol
                Xw, Uw = Xn, Un
            X, U = Xw, Uw
            out["u0"].append(U[0].tolist())
            out["iterations"].append(it)
            out["converged"].append(bool(done))
            out["status"].append(int(status))
            out["residuals"].append([float(r) for r in solver.get_residuals()])
    return out


def main(argv) -> int:
    problem_path, result_path, workdir = argv[1], argv[2], argv[3]
    doc = peer_io.read(problem_path, "acados-problem")
    from importlib.metadata import version

    import casadi

    us = float(doc["us"])
    horizons = {}
    for key, hz in doc["horizons"].items():
        N = int(key)
        t0 = time.perf_counter()
        solver, settings = build_solver(doc, N, workdir)
        build_s = time.perf_counter() - t0
        segments = hz["segments"]
        rti = rti_pass(solver, N, us, segments)
        conv = converged_pass(solver, N, us, segments, float(doc["converge_tol"]), int(doc["converge_max_iter"]))
        horizons[key] = {"build_s": build_s, "settings": settings, "rti": rti, "converged": conv}
    peer_io.write(result_path, "acados-result",
                  {"versions": {"comma-deps-acados": version("comma-deps-acados"), "casadi": casadi.__version__,
                                "numpy": np.__version__, "python": sys.version.split()[0]},
                   "horizons": horizons})
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv))
