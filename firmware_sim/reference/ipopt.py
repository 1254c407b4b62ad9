"""The NMPC stepped with IPOPT from Python (CasADi nlpsol): the reference the generated NMPC C is
checked against, and the seed report's method."""
from __future__ import annotations

import math

import numpy as np
from quadmpc.codegen import status as st
from quadmpc.codegen.nmpc_problem import (
    NU,
    NX,
    NmpcProblem,
    build_nlp,
    first_input,
    hover_guess,
    input_ok,
    ipopt_solver,
    nlp_parameter,
    shift,
)
from quadmpc.firmware_sim.protocol import StepResult

IPOPT_STATUS = {
    "Solve_Succeeded": st.SOLVED,
    "Maximum_Iterations_Exceeded": st.MAX_ITER,
    "Maximum_CpuTime_Exceeded": st.MAX_ITER,
    "Maximum_WallTime_Exceeded": st.MAX_ITER,
    "Infeasible_Problem_Detected": st.PRIMAL_INFEASIBLE,
}


class IpoptController:
    """The NMPC stepped with IPOPT from Python: the reference the generated C is checked against.

    One step: check the input, shift the previous primal-dual solution one stage (or, with none
    left, start from hover at the measured state), solve, apply u_0 if IPOPT reports success.
    Otherwise (and on bad input) nothing is committed and u is the shifted previous plan, hover once
    it has run out after N steps: the same rule as the C's NMPC alone; with `linear` (the Python
    linear reference) u is instead that controller's, which takes over on every step IPOPT does
    not solve, restarts when it takes over after IPOPT control, and flies until IPOPT has solved
    handback_after steps in a row, as the C flight controller's linear MPCs do. The status and the IPOPT iteration count are reported on all four axis entries.
    """

    name = "nmpc-ipopt"

    def __init__(self, prob: NmpcProblem, tol: float | None = None, max_iter: int | None = None, linear=None):
        self.prob = prob
        self.linear = linear
        self.nlp = build_nlp(prob)
        s = prob.settings
        self.tol = s.ipopt_tol if tol is None else tol
        self.solver = ipopt_solver(self.nlp, self.tol, s.ipopt_max_iter if max_iter is None else max_iter)
        self.reset()

    def reset(self) -> None:
        self.w = hover_guess(self.prob, np.zeros(NX))     # the plan (and warm start)
        self.lam_w = np.zeros(self.prob.nw)
        self.lam_g = np.zeros(self.prob.ng)
        self.age = self.prob.N                             # steps since the plan was made; N: none left
        self.last_kkt = math.nan
        self.linear_in_control = False
        self.solved_in_a_row = 0
        self.estimator = True
        if self.linear is not None:
            self.linear.reset()

    def set_estimator(self, enabled: bool) -> None:
        """The linear controller's disturbance estimates (the NMPC has none)."""
        self.estimator = bool(enabled)
        if self.linear is not None:
            self.linear.set_estimator(enabled)

    def solve(self, x: np.ndarray, ref: np.ndarray) -> tuple[int, int]:
        """One warm-started IPOPT solve; commits the solution on success. Returns (status, iterations)."""
        prob = self.prob
        if self.age >= prob.N:
            self.w, self.lam_w, self.lam_g = hover_guess(prob, x), np.zeros(prob.nw), np.zeros(prob.ng)
        p = nlp_parameter(prob, x, ref)
        r = self.solver(x0=self.w, p=p, lbx=self.nlp.lbw, ubx=self.nlp.ubw, lbg=self.nlp.lbg,
                        ubg=self.nlp.ubg, lam_x0=self.lam_w, lam_g0=self.lam_g)
        stats = self.solver.stats()
        status = st.SOLVED if stats["success"] else IPOPT_STATUS.get(stats["return_status"], st.SOLVER_ERROR)
        w = np.array(r["x"]).ravel()
        if status == st.SOLVED and not np.all(np.isfinite(w)):
            status = st.SOLVER_ERROR
        if status == st.SOLVED:
            self.w = w
            self.lam_w = np.array(r["lam_x"]).ravel()
            self.lam_g = np.array(r["lam_g"]).ravel()
            self.last_kkt = float(self.nlp.kkt(w, p, self.lam_w, self.lam_g))
            self.age = 0
        return status, int(stats["iter_count"])

    def step(self, x: np.ndarray, ref: np.ndarray) -> StepResult:
        prob = self.prob
        if self.age < prob.N:              # time moved on by one sample since the last step
            self.w, self.lam_w, self.lam_g = shift(prob, self.w, self.lam_w, self.lam_g)
            self.age += 1
        iters = 0
        if not input_ok(prob.limits, x, ref):
            status = st.BAD_INPUT
        else:
            status, iters = self.solve(x, ref)
        d_hat = 0.0
        self.solved_in_a_row = self.solved_in_a_row + 1 if status == st.SOLVED else 0
        handback = self.solved_in_a_row >= prob.settings.handback_after
        if self.linear is not None and (status != st.SOLVED or (self.linear_in_control and not handback)):
            if not self.linear_in_control:
                self.linear.reset(in_flight=True)
                self.linear.set_estimator(self.estimator)
                self.linear_in_control = True
            r = self.linear.step(x, ref)
            u, d_hat = r.u, r.d_hat
        else:
            self.linear_in_control = False
            u = (np.clip(first_input(prob, self.w), prob.u_min, prob.u_max) if self.age < prob.N
                 else np.full(NU, prob.us))
        return StepResult(u, np.full(4, status), np.full(4, iters), d_hat)
