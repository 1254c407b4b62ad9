"""Condensed QP of one subsystem's MPC (SPEC §3), with affine maps from the parameters to q, l, u.

Horizon convention: N inputs u_0..u_{N-1}, states x_0..x_N, x_0 measured. In deviation variables
dx = x - xs, du = u - us the problem is

    min  sum_{i<N} dx_i' Q dx_i + du_i' R du_i + dx_N' P dx_N  [+ sum_i l1 s_i + l2 s_i^2]
    s.t. dx_{i+1} = A dx_i + B du_i,  lo <= us + du_i <= hi,
         smin <= xs + dx_i <= smax (i = 1..N-1)    [soft: smin - s_i <= .. <= smax + s_i, s_i >= 0]
         Hf dx_N <= hf  (Xf shifted to xs; Xf ⊆ X covers the state box at i = N)

Condensed around the LQR law (du_i = K dx_i + c_i, see build_qp): min 1/2 z' Pq z + q' z,
l <= Aq z <= u, where z = [c_0..c_{N-1}, slacks] and with the parameter vector
theta = [x0 (n), xs (n), us (1)]

    q = Mq theta + cq,   l = Ml theta + cl,   u = Mu theta + cu   (cl may hold -inf, cu +inf).

Soft state constraints (the default for the angle bounds): one slack per constrained state and
stage x_1..x_{N-1}, an exact L1 penalty l1 (above the largest multiplier the hard problem shows,
so wherever the hard problem is feasible its optimum is the soft one's) plus a small quadratic l2
that keeps the Hessian positive definite. Input box and terminal set stay hard.

Regulation is the case xs = 0, us = 0. This object knows no solver.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .polytope import Polytope


def round_sig(a, digits: int):
    """Round every entry to `digits` significant digits (infinities and zeros kept)."""
    a = np.asarray(a, dtype=float)
    out = a.copy()
    finite = np.isfinite(a) & (a != 0)
    mag = np.floor(np.log10(np.abs(a[finite])))
    scale = 10.0 ** (digits - 1 - mag)
    out[finite] = np.round(a[finite] * scale) / scale
    return out


@dataclass(frozen=True)
class Block:
    """A stretch of QP variables or rows laid out stage by stage: `per_stage` entries per stage
    from `start` to `stop`; the warm start moves it `per_stage` entries per sample."""
    start: int
    stop: int
    per_stage: int


@dataclass(frozen=True, eq=False)
class MpcQp:
    """Condensed QP data; shapes with nz = N + slacks (one input per axis), nc constraints,
    nt = 2n + 1."""
    name: str
    N: int
    n: int
    P: np.ndarray          # (nz, nz) Hessian, symmetric positive definite
    A: np.ndarray          # (nc, nz) constraint matrix
    Mq: np.ndarray         # (nz, nt)
    cq: np.ndarray         # (nz,)
    Ml: np.ndarray         # (nc, nt)
    cl: np.ndarray         # (nc,)
    Mu: np.ndarray         # (nc, nt)
    cu: np.ndarray         # (nc,)
    Kv: np.ndarray         # (nt,) first input v_0 = Kv theta + z[0]
    rows: dict             # constraint rows: name -> Block for "input", "state", "slack", "terminal"
    variables: dict        # decision entries: name -> Block for "input" (c), "slack"
    Hf: np.ndarray         # (nf, n) the terminal rows' facets: A[terminal] = Hf Phi (each entry rounded)
    Phi: np.ndarray        # (n, nz) the terminal state's map of the decisions, dx_N = Sx_N dx0 + Phi z

    @property
    def nz(self) -> int:
        return self.P.shape[0]

    @property
    def nc(self) -> int:
        return self.A.shape[0]

    def first_input(self, theta: np.ndarray, z: np.ndarray) -> float:
        """The input applied now, v_0 = us + K dx0 + c_0, from the parameters and a QP solution."""
        return float(self.Kv @ theta + z[0])

    @property
    def staged_variables(self) -> tuple:
        """The variable blocks the warm start moves: every block (inputs, slacks)."""
        return tuple(b for b in self.variables.values() if b.stop > b.start)

    @property
    def staged_rows(self) -> tuple:
        """The row blocks whose multipliers move with their stage: all but the terminal rows."""
        return tuple(b for name, b in self.rows.items() if name != "terminal" and b.stop > b.start)

    @property
    def y_rest(self) -> np.ndarray:
        """(nc,) the multipliers of a plan at rest, the cold and the freed warm start: zero, but on
        the slack rows s >= 0, whose multipliers hold each unused slack at zero against its linear
        penalty (stationarity P s + cq + y = 0 at s = 0, soft rows inactive: y = -cq). Starting
        them at zero would cost ADMM tens of iterations per step to find them again."""
        y = np.zeros(self.nc)
        rows, slack = self.rows["slack"], self.variables["slack"]
        y[rows.start:rows.stop] = -self.cq[slack.start:slack.stop]
        return y

    def shift(self, z: np.ndarray, y: np.ndarray, k: int = 1) -> tuple[np.ndarray, np.ndarray]:
        """Warm start k samples after the solution (z (nz,), y (nc,)) was computed.

        The plan moves k stages forward and its freed last stages take the terminal LQR law (c = 0,
        no slack), which Xf keeps admissible: under the nominal model the shifted plan is feasible.
        Multipliers of the staged rows (input, state box, slack) move with their stage (y_rest
        where freed); terminal multipliers stay.
        """
        def move(v, blocks, rest):
            out = v.copy()
            for b in blocks:
                part = v[b.start:b.stop]
                out[b.start:b.stop] = rest[b.start:b.stop]
                step = b.per_stage * k
                if step < len(part):
                    out[b.start:b.stop - step] = part[step:]
            return out

        return move(z, self.staged_variables, np.zeros(self.nz)), move(y, self.staged_rows, self.y_rest)

    def shrunk_state_rows(self, f: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(dl, du) (nc,): what the bounds l, u move by when the state box at x_{i+1} shrinks to f[i]
        times itself about zero (f (N-1,), each in (0, 1]); the other rows stay. Used by the x and y
        QPs of the heading frame (codegen.design.heading_shrink)."""
        rows = self.rows["state"]
        dl, du = np.zeros(self.nc), np.zeros(self.nc)
        k = np.repeat(1.0 - np.asarray(f, dtype=float), rows.per_stage)
        cl, cu = self.cl[rows.start:rows.stop], self.cu[rows.start:rows.stop]
        dl[rows.start:rows.stop] = -k * np.where(np.isfinite(cl), cl, 0.0)
        du[rows.start:rows.stop] = -k * np.where(np.isfinite(cu), cu, 0.0)
        return dl, du

    def theta(self, x0: np.ndarray, xs: np.ndarray, us: float) -> np.ndarray:
        return np.concatenate((x0, xs, [us]))

    def vectors(self, x0: np.ndarray, xs: np.ndarray, us: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(q, l, u) for measured state x0 (n,), target state xs (n,) and target input us."""
        t = self.theta(x0, xs, us)
        return self.Mq @ t + self.cq, self.Ml @ t + self.cl, self.Mu @ t + self.cu


def prediction_matrices(A: np.ndarray, B: np.ndarray, N: int) -> tuple[np.ndarray, np.ndarray]:
    """Sx (N n, n), Su (N n, N m) with [x_1; ...; x_N] = Sx x_0 + Su [u_0; ...; u_{N-1}]."""
    n, m = B.shape
    Sx = np.zeros((N * n, n))
    Su = np.zeros((N * n, N * m))
    Ai = np.eye(n)
    powers = []
    for i in range(N):
        powers.append(Ai @ B)            # A^i B
        Ai = A @ Ai
        Sx[i * n:(i + 1) * n] = Ai       # A^{i+1}
    for i in range(N):
        for j in range(i + 1):
            Su[i * n:(i + 1) * n, j * m:(j + 1) * m] = powers[i - j]
    return Sx, Su


def build_qp(name: str, A: np.ndarray, B: np.ndarray, K: np.ndarray, N: int,
             input_lo: float, input_hi: float, state_min: np.ndarray, state_max: np.ndarray,
             Xf: Polytope, weight: float, soft: tuple | None = None, digits: int = 12) -> MpcQp:
    """Condense the MPC of one single-input subsystem around its LQR law; outputs rounded.

    A (n, n), B (n, 1), K (1, n) the LQR law of (Q, R) whose DARE solution P is the terminal cost,
    weight = R + B'PB, state_min/max (n,) with +-inf for no bound, Xf the terminal set in deviation
    coordinates; soft = (l1, l2): the state box soft with penalty l1 s + l2 s^2 per slack (MPC cost
    units per unit of violation), None: hard.

    Prestabilized condensing: du_i = K dx_i + c_i with c the decision. With the DARE solution as
    terminal cost the MPC cost is exactly dx0' P dx0 + sum_i c_i' (R + B'PB) c_i for any input
    sequence (complete the square stage by stage), so the Hessian of c is a multiple of the
    identity and its linear term is zero: scaled by 1 / (2 weight) to Pq = I. All dependence on the
    state moves into the constraints, and the solver sees a perfectly conditioned cost. Slacks, in
    the same scaling, get the diagonal l2 / weight and the constant linear term l1 / (2 weight).
    The applied input is v_0 = us + K dx0 + c_0 (see MpcQp.first_input).
    """
    n = A.shape[0]
    nt = 2 * n + 1
    Acl = A + B @ K
    Sx, Su = prediction_matrices(Acl, B, N)
    # dx_0..dx_{N-1} stacked: [dx0; x_1..x_{N-1}]
    Sx0 = np.vstack((np.eye(n), Sx[:-n]))
    Su0 = np.vstack((np.zeros((n, N)), Su[:-n]))
    Kbar = np.kron(np.eye(N), K)
    # theta = [x0, xs, us]; dx0 = x0 - xs = D theta
    D = np.hstack((np.eye(n), -np.eye(n), np.zeros((n, 1))))
    Ixs = np.hstack((np.zeros((n, n)), np.eye(n), np.zeros((n, 1))))
    Ius = np.zeros((1, nt))
    Ius[0, -1] = 1.0
    boxed = [j for j in range(n) if np.isfinite(state_min[j]) or np.isfinite(state_max[j])]
    m = len(boxed) if soft is not None else 0     # slacks per stage
    ns = m * (N - 1)
    nz = N + ns

    A_rows, Ml, cl, Mu, cu = [], [], [], [], []
    rows = {}

    def add(a_c, a_s, ml, lo, mu, hi):
        """Rows a_c c + a_s s with bounds ml theta + lo <= . <= mu theta + hi (r rows)."""
        A_rows.append(np.hstack((a_c, a_s)))
        Ml.append(ml)
        cl.append(lo)
        Mu.append(mu)
        cu.append(hi)
        return sum(len(a) for a in cl)

    # inputs: lo <= us + (K Sx0 dx0) + (K Su0 + I) c <= hi
    shift = -np.repeat(Ius, N, axis=0) - Kbar @ Sx0 @ D
    end = add(Kbar @ Su0 + np.eye(N), np.zeros((N, ns)), shift, np.full(N, input_lo), shift,
              np.full(N, input_hi))
    rows["input"] = Block(0, end, 1)
    # state box on x_1..x_{N-1}: smin <= xs_j + (Sx dx0 + Su c)_ij <= smax, soft: +- s_ij
    start = end
    for i in range(N - 1):
        for k, j in enumerate(boxed):
            r = i * n + j
            shift = -Ixs[j:j + 1] - Sx[r:r + 1] @ D
            no_bound = np.zeros((1, nt))
            if soft is None:
                end = add(Su[r:r + 1], np.zeros((1, ns)), shift, [state_min[j]], shift, [state_max[j]])
                continue
            e = np.zeros((1, ns))
            e[0, i * m + k] = 1.0
            end = add(Su[r:r + 1], e, shift, [state_min[j]], no_bound, [np.inf])       # x + s >= smin
            end = add(Su[r:r + 1], -e, no_bound, [-np.inf], shift, [state_max[j]])     # x - s <= smax
    rows["state"] = Block(start, end, (2 if soft else 1) * len(boxed))
    # slacks: s >= 0
    start = end
    if ns:
        end = add(np.zeros((ns, N)), np.eye(ns), np.zeros((ns, nt)), np.zeros(ns), np.zeros((ns, nt)),
                  np.full(ns, np.inf))
    rows["slack"] = Block(start, end, m)
    # terminal: Hf (Sx_N dx0 + Su_N c) <= hf
    SxN, SuN = Sx[-n:], Su[-n:]
    nf = Xf.H.shape[0]
    start = end
    end = add(Xf.H @ SuN, np.zeros((nf, ns)), np.zeros((nf, nt)), np.full(nf, -np.inf), -Xf.H @ SxN @ D, Xf.h)
    rows["terminal"] = Block(start, end, 0)

    def r(a):
        return round_sig(a, digits)

    l1, l2 = soft if soft is not None else (0.0, 0.0)
    P = np.diag(np.concatenate((np.ones(N), np.full(ns, l2 / weight))))
    cq = np.concatenate((np.zeros(N), np.full(ns, l1 / (2.0 * weight))))
    Kv = np.concatenate((K[0], -K[0], [1.0]))
    variables = {"input": Block(0, N, 1), "slack": Block(N, nz, m)}
    return MpcQp(name, N, n, r(P), r(np.vstack(A_rows)), np.zeros((nz, nt)), r(cq), r(np.vstack(Ml)),
                 r(np.concatenate(cl)), r(np.vstack(Mu)), r(np.concatenate(cu)), r(Kv), rows, variables,
                 Xf.H, np.hstack((SuN, np.zeros((n, ns)))))
