"""Feasible parameters of an axis QP, drawn at random, with the exact optimum at each (DAQP).

An axis QP depends on theta = [x0, xs, us], with (xs, us) = Mr ref + Md d from the target map
(d: the axis' input disturbance estimate) and x0 = xs + e. The axis' feasible set is where its
constraints can be met: the projection of the lifted polytope {(e, d, z) : l <= A z <= u} with every
slack of the soft state constraints at zero (where the hard problem is feasible, the soft QP has
its optimum; outside, any state is feasible for the soft QP), and e within the plausibility limits
of the C API (config [limits]; beyond them the step rejects the input). That set is
sampled uniformly by rejection from its bounding box along its principal axes (from a pilot
sample; each side by linear programming), references uniformly across the plausible range
(+-REFERENCE_RANGE m; yaw +-pi, and a yaw error within +-pi, as the step wraps it), d across the
axis' [-d_max, d_max]. theta is rounded to float32, so that the float and double builds see the same
QP, and kept when DAQP (primal_tol 1e-10, the exactness oracle) solves it.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import daqp
import numpy as np
from scipy.optimize import linprog

EXACT_TOL = 1e-10                # DAQP primal tolerance of the exact optimum
DAQP_INF = 1e30
REFERENCE_RANGE = 10.0           # m: x, y, z references drawn in +-this (the scenarios stay within 4 m)
PILOT = 400                      # accepted samples that give the principal axes


@dataclass(frozen=True)
class Exact:
    """DAQP's optimum of K QPs: z (K, nz), multipliers lam (K, nc) (DAQP's sign convention: + upper,
    - lower bound), flag (K,) (1: optimal, -1: infeasible)."""
    z: np.ndarray
    lam: np.ndarray
    flag: np.ndarray


class Oracle:
    """DAQP set up once on an axis QP; exact(thetas) solves it at each theta (primal_tol 1e-10)."""

    def __init__(self, qp):
        self.qp = qp
        self.model = daqp.Model()
        q, l, u = self._vectors(np.zeros(qp.Ml.shape[1]))
        self.model.setup(np.array(qp.P, dtype=float), q, np.array(qp.A, dtype=float), u, l,
                         np.zeros(qp.nc, dtype=np.int32))
        self.model.settings = {"primal_tol": EXACT_TOL}

    def _vectors(self, theta):
        q = self.qp.Mq @ theta + self.qp.cq
        l, u = self.qp.Ml @ theta + self.qp.cl, self.qp.Mu @ theta + self.qp.cu
        return q, np.maximum(l, -DAQP_INF), np.minimum(u, DAQP_INF)

    def exact(self, thetas: np.ndarray) -> Exact:
        zs, lams, flags = [], [], []
        for theta in thetas:
            q, l, u = self._vectors(theta)
            self.model.update(f=q, bupper=u, blower=l)
            z, _, flag, info = self.model.solve()
            zs.append(z)
            lams.append(info["lam"])
            flags.append(flag)
        return Exact(np.array(zs), np.array(lams), np.array(flags))


class FeasibleSampler:
    """Uniform samples of an axis' feasible parameters (see the module docstring)."""

    def __init__(self, design, axis: str, seed: int = 0, disturbance: bool = True):
        """disturbance: draw the input disturbance d in [-d_max, d_max] of the axis (else d = 0:
        the first step of a controller, before any estimate)."""
        self.ax = ax = design.axes[axis]
        self.qp = qp = ax.qp
        self.n = n = qp.n
        self.d_max = ax.d_max if disturbance else 0.0
        self.k = k = n + 1 if self.d_max > 0 else n       # p = [e, d], or e
        self.rng = np.random.default_rng(seed)
        self.oracle = Oracle(qp)
        # theta = T p + R ref with p = [e, d]: x0 = xs + e, xs = Md[:n] d + Mr[:n] ref, us = Md[-1] d + Mr[-1] ref
        nt = 2 * n + 1
        T = np.zeros((nt, n + 1))
        T[:n, :n] = np.eye(n)
        T[:n, n] = T[n:2 * n, n] = ax.target.Md[:n]
        T[-1, n] = ax.target.Md[-1]
        self.T = T[:, :k]
        self.R = np.concatenate((ax.target.Mr[:n], ax.target.Mr[:n], ax.target.Mr[-1:]))
        self.ref_range = math.pi if ax.wraps else REFERENCE_RANGE
        rows, rhs = [], []
        for M, c, sign in ((qp.Mu, qp.cu, 1.0), (qp.Ml, qp.cl, -1.0)):
            finite = np.isfinite(c)
            MT = M @ self.T                      # sign (A z - M T p) <= sign c (ref does not move the QP)
            rows.append(sign * np.hstack((-MT, qp.A))[finite])
            rhs.append(sign * c[finite])
        self.A_ub, self.b_ub = np.vstack(rows), np.concatenate(rhs)
        bounds = ([(-b, b) for b in ax.bounds] + [(-self.d_max, self.d_max)] * (k - n)
                  + [(None, None)] * qp.nz)
        slack = qp.variables["slack"]
        for i in range(slack.start, slack.stop):        # the hard constraints hold: no slack
            bounds[k + i] = (0.0, 0.0)
        if ax.wraps:
            bounds[ax.sub.output] = (-math.pi, math.pi)
        self.lp_bounds = bounds
        self.V = np.eye(k)
        self.lo, self.hi = self._box(self.V)
        pilot = self._draw(PILOT)[0][:, :k]
        self.V = np.linalg.eigh(np.cov(pilot.T))[1].T
        self.lo, self.hi = self._box(self.V)

    def _box(self, V: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Bounds of v_j' p over the feasible set for every row v_j of V (2 (n + 1) LPs)."""
        lo, hi = [], []
        for v in V:
            c = np.concatenate((v, np.zeros(self.qp.nz)))
            lo.append(linprog(c, A_ub=self.A_ub, b_ub=self.b_ub, bounds=self.lp_bounds).fun)
            hi.append(-linprog(-c, A_ub=self.A_ub, b_ub=self.b_ub, bounds=self.lp_bounds).fun)
        return np.array(lo), np.array(hi)

    def _draw(self, count: int) -> tuple[np.ndarray, np.ndarray, Exact, int]:
        """(p with ref appended (count, k + 1), theta (count, nt), exact optima, candidates tried)."""
        keep_p, keep_t, keep_z, keep_l, tried = [], [], [], [], 0
        n = self.n
        while sum(len(t) for t in keep_t) < count:
            m = 2 * (count - sum(len(t) for t in keep_t)) + 64
            c = self.rng.uniform(self.lo, self.hi, size=(m, self.k))
            p = c @ self.V                        # V orthogonal: p = V' c
            ok = np.ones(len(p), dtype=bool)
            if self.k > n:
                ok &= np.abs(p[:, n]) <= self.d_max
            if self.ax.wraps:
                ok &= np.abs(p[:, self.ax.sub.output]) <= math.pi
            p = p[ok]
            ref = self.rng.uniform(-self.ref_range, self.ref_range, size=len(p))
            theta = (p @ self.T.T + ref[:, None] * self.R).astype(np.float32).astype(float)
            ex = self.oracle.exact(theta)
            tried += len(p)
            good = ex.flag == 1
            keep_p.append(np.column_stack((p, ref))[good])
            keep_t.append(theta[good])
            keep_z.append(ex.z[good])
            keep_l.append(ex.lam[good])
        cat = [np.concatenate(a)[:count] for a in (keep_p, keep_t, keep_z, keep_l)]
        return cat[0], cat[1], Exact(cat[2], cat[3], np.ones(count, dtype=int)), tried

    def sample(self, count: int) -> tuple[np.ndarray, Exact, float]:
        """(theta (count, nt), their exact optima, the acceptance rate of the rejection)."""
        _, theta, ex, tried = self._draw(count)
        return theta, ex, count / tried

    def successors(self, theta: np.ndarray, ex: Exact) -> np.ndarray:
        """The parameters one step later under the QP's own model, the exact optimal input applied
        and the target kept: x1 = xs + A (x0 - xs) + B (v0 - us) (feasible: the shifted plan is; not
        rounded to float32, which could move a plan on the boundary outside)."""
        n, sub = self.n, self.ax.sub
        x0, xs, us = theta[:, :n], theta[:, n:2 * n], theta[:, -1]
        v0 = theta @ self.qp.Kv + ex.z[:, 0]
        x1 = xs + (x0 - xs) @ sub.A.T + (v0 - us)[:, None] * sub.B[:, 0]
        return np.column_stack((x1, theta[:, n:]))
