"""The axis QP as the dual active-set solver sees it: a least-distance problem on unit rows.

The condensed QP (codegen.mpc_qp) min 1/2 z'Pz + q'z s.t. l <= A z <= u, with P diagonal and
positive, becomes with w = R z + R^-1 q (R = P^1/2, diagonal)

    min 1/2 ||w||^2   s.t.   dl <= M w <= du,     M = S A R^-1,
    dl = S (l + A P^-1 q),   du = S (u + A P^-1 q),

S scaling every row of A R^-1 to unit norm (so every tolerance is relative and the Gram matrix
G = M M' has a unit diagonal). Each row bounds one quantity from both sides, so both bounds share
one affine map: dl = E p + el, du = E p + eu (el = -inf or eu = +inf where a side is free), of the
deviation parameters p = [x0 - xs, xs, us] rather than theta = [x0, xs, us]: the QP depends on the
state through x0 - xs, and a map of theta would subtract two large numbers (a position far from the
origin) inside every bound, which costs a float build its accuracy. The solver factorizes working
sets of G, checks the plan w = -M[W]' lam on the unit rows M and returns z = rinv w + zc (the
linear term q is constant: a slack's l1 weight), of which the controller needs only z_0.

In a design with a long QP (more than LONG_QP rows: a 100 Hz terminal set gives the x/y QPs 345
rows, 268 of them facets of Xf) most rows lie on the terminal state, M_i = g_i' Phi_r for the facets
i (g_i = S_i Hf_i, Phi_r = Phi R^-1, n x nz): their values -G[i, W] lam are then -g_i' xi with
xi = sum over W of lam_q C_q, C = Phi_r M' (n x nc): n multiply-adds a row and n a member of W
instead of one a row and member (factored, every axis of such a design; G stays for the
factorization). The generated solver has that path where it packs G (codegen.emit_qp), past the
same count.

A float build stores what its final check reads (M, the bounds' maps, rinv, zc) in two parts,
hi + lo (split): the check's compensated residuals then see the data to twice float's precision, and
its refined plan is the exact data's optimum to about 1e-12 where the float data's own optimum is
off by their rounding (eps times the working set's condition).

The QP data are already rounded by the design (round_digits); what is derived here is computed
with correctly rounded sums (math.fsum) and kept in full double precision, so the Python twin
(firmware_sim/reference/active_set.py) and the generated C read the same numbers on any machine.
(Rounding G to 12 digits would perturb an ill-conditioned working set by its condition number
times 1e-12: errors up to 5e-8 in double.)
"""
from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from .mpc_qp import MpcQp

# Steps of iterative refinement in the solver's final check at most, the residual compensated
# (twice the working precision, on the data's two parts): from the Gram factor's solution each step
# gains the digits its condition leaves, and a step that moves no multiplier's high part ends it.
# One step leaves the flight profile's float x/y plans within 2.7e-4 / 1.2e-4 over the 1e5 samples
# of `quadmpc bench --parts qp`, two within 3.2e-6 / 1.4e-6 (the p95 is 5.5e-8 either way).
REFINE_STEPS = 2
# Past this many rows in any axis, a design's QPs are long: G packed (codegen.emit_qp) and every
# axis' terminal rows factored (the module docstring).
LONG_QP = 256


@dataclass(frozen=True, eq=False)
class ActiveSetQp:
    """The least-distance form of one axis QP; nz variables, nc constraints, nt = 2 n + 1
    parameters."""
    n: int                 # states: theta = [x0 (n), xs (n), us], p = [x0 - xs, xs, us]
    nz: int                # decision variables
    nc: int                # constraint rows
    nt: int                # parameters, 2 n + 1
    G: np.ndarray          # (nc, nc) Gram matrix of the unit rows, symmetric, unit diagonal
    M: np.ndarray          # (nc, nz) the unit rows
    E: np.ndarray          # (nc, nt) dl = E p + el, du = E p + eu
    el: np.ndarray         # (nc,) -inf where the row has no lower bound
    eu: np.ndarray         # (nc,) +inf where the row has no upper bound
    rinv: np.ndarray       # (nz,) the plan z = rinv w + zc: 1 / r
    zc: np.ndarray         # (nz,) -q / r^2 (q constant)
    r: np.ndarray          # (nz,) sqrt of the Hessian diagonal: w = r (z - zc)
    row_scale: np.ndarray  # (nc,) S: QP multipliers y = S lam
    cold: np.ndarray       # (nc,) working set of a cold start: +1 / -1 where the upper / lower bound
                           # holds at hover (theta = 0) with z = 0, the hover plan of a prestabilized QP
    max_iter: int          # iteration cap per solve ([active_set.max_iter])
    tolerances: dict       # "float" / "double" -> config.ActiveSetTolerances
    t0: int                # rows t0.. get their values through the terminal state (factored); nc: none
    TG: np.ndarray         # (nc - t0, n) g_i = S_i Hf_i of those rows
    TC: np.ndarray         # (n, nc) C = Phi R^-1 M' (n x 0 when t0 = nc)

    def deviation(self, theta: np.ndarray) -> np.ndarray:
        """p = [x0 - xs, xs, us] of theta = [x0, xs, us] (nt,)."""
        p = np.array(theta, dtype=float)
        p[:self.n] = p[:self.n] - p[self.n:2 * self.n]
        return p

    def bounds(self, theta: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(dl, du) (nc,) at parameters theta (nt,)."""
        c = self.E @ self.deviation(theta)
        return c + self.el, c + self.eu


def split(a, real: str) -> tuple[np.ndarray, np.ndarray]:
    """(hi, lo) of a in the real type of a build: hi = a rounded, lo = the rest rounded (zero in
    double, where the data are exact), so hi + lo holds a to twice the working precision."""
    a = np.asarray(a, dtype=float)
    dt = np.float32 if real == "float" else np.float64
    hi = a.astype(dt)
    with np.errstate(invalid="ignore"):
        lo = np.where(np.isfinite(a), a - hi.astype(float), 0.0).astype(dt)
    return hi, lo


def exact_product(A: np.ndarray, B: np.ndarray) -> np.ndarray:
    """A @ B with every sum correctly rounded (math.fsum): the same bits on every machine, which a
    BLAS product need not give."""
    return np.array([[math.fsum(a * b) for b in B.T] for a in A]).reshape(A.shape[0], B.shape[1])


def active_set_qp(qp: MpcQp, max_iter: int, tolerances: dict) -> ActiveSetQp:
    """The least-distance form of `qp` (see the module docstring). Raises ValueError for a QP outside
    the form the solver takes: a Hessian that is not diagonal and positive, a zero row, a row with
    no bound, an equality row, or a row whose two finite bounds move with different maps of theta."""
    P = np.asarray(qp.P, dtype=float)
    h = np.diag(P).copy()
    if np.any(P != np.diag(h)) or np.any(h <= 0):
        raise ValueError(f"axis {qp.name}: the active-set solver needs a diagonal, positive Hessian")
    if np.any(qp.Mq != 0):
        raise ValueError(f"axis {qp.name}: the active-set solver needs a linear term constant in theta")
    r = np.sqrt(h)
    Ar = qp.A / r
    norms = np.sqrt([math.fsum(row * row) for row in Ar])
    if np.any(norms == 0):
        raise ValueError(f"axis {qp.name}: constraint rows {np.flatnonzero(norms == 0).tolist()} are zero")
    lower, upper = np.isfinite(qp.cl), np.isfinite(qp.cu)
    if np.any(~lower & ~upper):
        raise ValueError(f"axis {qp.name}: rows {np.flatnonzero(~lower & ~upper).tolist()} bound nothing")
    both = lower & upper
    if np.any(both & np.any(qp.Ml != qp.Mu, axis=1)):
        raise ValueError(f"axis {qp.name}: a row's lower and upper bound move with different maps of theta")
    if np.any(both & (qp.cl >= qp.cu)):
        raise ValueError(f"axis {qp.name}: equality rows are not supported (cl >= cu)")
    S = 1.0 / norms
    M = Ar * S[:, None]
    G = exact_product(M, M.T)
    G = np.triu(G) + np.triu(G, 1).T                 # exactly symmetric
    np.fill_diagonal(G, 1.0)
    Pinv_A = qp.A / h                                # A P^-1
    theta_map = np.where(upper[:, None], qp.Mu, qp.Ml)
    # theta = T p: x0 = (x0 - xs) + xs
    n = qp.n
    T = np.eye(2 * n + 1)
    T[:n, n:2 * n] = np.eye(n)
    E = S[:, None] * exact_product(theta_map, T)
    shift = exact_product(Pinv_A, qp.cq[:, None])[:, 0]
    el = np.where(lower, S * (qp.cl + shift), -np.inf)
    eu = np.where(upper, S * (qp.cu + shift), np.inf)
    cold = np.where(qp.cu == 0, 1.0, 0.0) - np.where(qp.cl == 0, 1.0, 0.0)
    return ActiveSetQp(n, qp.nz, qp.nc, 2 * n + 1, G, M, E, el, eu, 1.0 / r, -qp.cq / h, r, S, cold, max_iter,
                       tolerances, qp.nc, np.zeros((0, n)), np.zeros((n, 0)))


def factored(q: ActiveSetQp, qp: MpcQp) -> ActiveSetQp:
    """q (the least-distance form of qp) with its terminal rows' values through the terminal state
    (the module docstring): t0, TG = g, TC = C."""
    terminal = qp.rows["terminal"]
    if terminal.stop != q.nc:
        raise ValueError(f"axis {qp.name}: the terminal rows must come last")
    t0 = terminal.start
    return replace(q, t0=t0, TG=q.row_scale[t0:, None] * qp.Hf, TC=exact_product(qp.Phi * q.rinv, q.M.T))
