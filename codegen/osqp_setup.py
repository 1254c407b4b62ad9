"""OSQP on the axis QPs: the settings an axis' solver carries, its status codes in ours, and a
solver set up on the QP data. Emission (OSQP code generation) and the Python reference controller
both start from here, so the generated workspace and the reference solve the same problem."""
from __future__ import annotations

import numpy as np
import osqp
import scipy.sparse as sp

from . import status as st
from .config import Config
from .mpc_qp import MpcQp

OSQP_STATUS = {
    osqp.SolverStatus.OSQP_SOLVED: st.SOLVED,
    osqp.SolverStatus.OSQP_MAX_ITER_REACHED: st.MAX_ITER,
    # OSQP says "solved inaccurate" only at the iteration cap: not solved, not applied.
    osqp.SolverStatus.OSQP_SOLVED_INACCURATE: st.MAX_ITER,
    osqp.SolverStatus.OSQP_PRIMAL_INFEASIBLE: st.PRIMAL_INFEASIBLE,
    osqp.SolverStatus.OSQP_PRIMAL_INFEASIBLE_INACCURATE: st.PRIMAL_INFEASIBLE,
    osqp.SolverStatus.OSQP_DUAL_INFEASIBLE: st.DUAL_INFEASIBLE,
    osqp.SolverStatus.OSQP_DUAL_INFEASIBLE_INACCURATE: st.DUAL_INFEASIBLE,
}


def osqp_settings(config: Config, axis: str) -> dict:
    """The OSQP settings of an axis (config [osqp] and its [axes.*] max_iter)."""
    s = config.osqp
    return dict(rho=s.rho, sigma=s.sigma, alpha=s.alpha, eps_abs=s.eps_abs, eps_rel=s.eps_rel,
                max_iter=config.axes[axis].max_iter, check_termination=s.check_termination,
                check_dualgap=s.check_dualgap,
                scaling=s.scaling, adaptive_rho=False, polishing=False, warm_starting=True, verbose=False)


def make_solver(qp: MpcQp, settings: dict) -> osqp.OSQP:
    """An OSQP solver for the axis QP, set up at the hover state (q, l, u replaced every step)."""
    n = qp.n
    q, l, u = qp.vectors(np.zeros(n), np.zeros(n), 0.0)
    solver = osqp.OSQP()
    solver.setup(P=sp.triu(sp.csc_matrix(qp.P), format="csc"), q=q, A=sp.csc_matrix(qp.A), l=l, u=u,
                 **settings)
    return solver
