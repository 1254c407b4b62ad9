"""The numpy twin of the generated dual active-set QP solver (templates/qp/quad_qp.c.j2).

The method (Goldfarb and Idnani's dual method in the form of DAQP, Arnström, Bemporad and Axehill
2022) works on the least-distance problem of codegen.active_set: min 1/2 ||w||^2 s.t.
dl <= M w <= du with unit rows, through the Gram matrix G = M M' only. It keeps a working set W of
constraints held at one of their bounds (side +1: upper, -1: lower), signed multipliers lam on W
(side * lam >= 0: dual feasible) and the factorization L D L' = G[W, W] (L unit lower triangular),
updated when a constraint is added (one new row) and removed (a rank-one update of the rows after
it). One iteration:

- with the factorization of W: lam* = -(G[W, W])^-1 b[W]. If lam* is dual feasible it becomes the
  iterate; the plan w = -M[W]' lam* then holds every constraint of W with equality, and the others'
  values M w = -G[:, W] lam* say which is violated most. If one is violated by more than the primal
  tolerance per unit of 1 + sum |lam*| (what those values are accurate to), it is added. If none is,
  the final check: lam* takes REFINE_STEPS steps of iterative refinement on the unit rows (the
  residual b[W] - M[W] w, solved with the same factorization) in twice the working precision: the
  multipliers as hi + lo parts, the plan and the residuals compensated (_two_sum, _two_prod; in
  float a soft working set's multipliers sum to 1e3, and a plan formed from them in the working
  precision is off by eps sum |lam|), on the data's two parts (codegen.active_set.split: M and the
  bounds to twice float's precision). If the plan still misses W's equations by more than the
  primal tolerance (the Gram matrix squares the condition of M[W], so an ill-conditioned working
  set can lose all its digits in float), lam comes from a Householder QR of M[W]' from scratch,
  whose accuracy goes with the condition itself, refined the same way; if even that misses them,
  the solve ends with SOLVER_ERROR. Then the rows those values cannot vouch for (within twice that
  of a bound) are checked again on that plan, which does not lose the digits -G[:, W] lam* loses to
  large multipliers: the plan is optimal if they hold to the final tolerance (tolerances.final:
  the unit rows on the data's two parts resolve far smaller violations than the Gram values; the
  plan z then compensated too) and the refined multipliers have the right sign to it (one on the
  wrong side leaves W at a zero step: the dual tolerance let it in on the Gram factor's values),
  else the most violated one is added, and the next lam* is refined the same way before its
  signs decide (the Gram values do not resolve that row's violation). If lam* is not
  dual feasible, lam moves towards lam* until the first multiplier reaches zero, and that
  constraint leaves W.
- a constraint whose new pivot is below the pivot tolerance (or with nz constraints in W already)
  depends on W: then lam moves along the direction that keeps w and raises the dual objective
  (the new multiplier grows, W's follow its combination) until one of W's multipliers reaches zero;
  that one leaves and the new one enters. If none ever reaches zero, the dual is unbounded: the QP
  is primal infeasible.

Cycling, which exact arithmetic rules out and rounding does not: a constraint that left W at a
zero step (its multiplier already zero) and is the next to enter at the same bound (it would have the
same wrong-signed multiplier again), or an exchange of dependent constraints that undoes the
previous one with W otherwise unchanged in between, would repeat forever; the solve ends with
SOLVER_ERROR. Any other change of W in between (a constraint in, or out at a partial step) moved
the plan and raised the dual objective, so an exchange after it that swaps the same pair back is
progress, not a cycle: the memory of the last exchange is cleared by it.

Drift: W's constraints hold with equality at lam* in exact arithmetic; when a dual feasible lam*
misses them by more than the primal tolerance per unit of 1 + sum |lam*| (rounding grows with the
multipliers), the factorization has drifted and is rebuilt from scratch (one iteration); if a
fresh one misses them too, the solve ends with SOLVER_ERROR. At the cap the iterate is dual, not primal, feasible: MAX_ITER, never
applied. Warm start: the working set (signs per row) of the last plan, shifted by the caller; its
multipliers start at zero. Ties go to the first index, as in the C.

Every operation is done in the C's order with the C's real type, so in double precision the twin
and the C take the same steps bit for bit, and in float (numpy float32) nearly so.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from quadmpc.codegen import status as st
from quadmpc.codegen.active_set import REFINE_STEPS, ActiveSetQp, split

DTYPES = {"float": np.float32, "double": np.float64}


@dataclass(frozen=True)
class Solution:
    """The result of one solve; nc constraints."""
    status: int                 # codegen.status code
    iterations: int
    z0: float                   # first decision variable (meaningful when solved)
    z: np.ndarray               # (nz,) the plan, rinv (w + w_lo) + zc compensated (meaningful when solved)
    signs: np.ndarray           # (nc,) +1 / -1: in the working set at its upper / lower bound; 0: not
    lam: np.ndarray             # (nc,) multipliers of the unit-row problem, signed, 0 off the working set
    refactorizations: int
    compared_steps: int = 0     # dual steps whose leaving constraint was chosen among >= 2 nonzero multipliers


class _Factor:
    """The working set and L D L' = G[W, W] (the C's static workspace)."""

    def __init__(self, G: np.ndarray, nz: int, pivot_tol):
        self.G = G
        self.nz = nz
        self.pivot_tol = pivot_tol
        self.L = np.zeros((nz, nz), dtype=G.dtype)
        self.D = np.zeros(nz, dtype=G.dtype)
        self.c = np.zeros(nz, dtype=G.dtype)     # combination of W a rejected constraint depends on
        self.W, self.side, self.lam = [], [], []
        self.compared = 0      # dual steps whose ratio test compared >= 2 nonzero multipliers (Solution)

    def add(self, i: int, side: int, lam) -> bool:
        """Append constraint i (its new row of L, its pivot); False, with self.c its combination of
        W, when its pivot says it depends on W."""
        G, L, D, W = self.G, self.L, self.D, self.W
        k = len(W)
        t = []
        for q in range(k):
            s = G[W[q], i]
            for p in range(q):
                s = s - L[q, p] * t[p]
            t.append(s)
        ell = [t[q] / D[q] for q in range(k)]
        d = G[i, i]
        for q in range(k):
            d = d - t[q] * ell[q]
        if k == self.nz or d <= self.pivot_tol:
            self.backward(ell, self.c)
            return False
        for q in range(k):
            L[k, q] = ell[q]
        D[k] = d
        W.append(i)
        self.side.append(side)
        self.lam.append(lam)
        return True

    def remove(self, r: int) -> None:
        """Drop position r of W: the rows after it take a rank-one update by D[r] L[r+1:, r], then
        row and column r are deleted."""
        L, D = self.L, self.D
        k = len(self.W)
        a = D[r]
        w = [L[q, r] for q in range(r + 1, k)]
        m = len(w)
        for i in range(m):
            row = r + 1 + i
            p = w[i]
            dn = D[row] + a * p * p
            beta = p * a / dn
            a = D[row] * a / dn
            D[row] = dn
            for j in range(i + 1, m):
                rj = r + 1 + j
                w[j] = w[j] - p * L[rj, row]
                L[rj, row] = L[rj, row] + beta * w[j]
        for q in range(r + 1, k):
            for p in range(q):
                if p < r:
                    L[q - 1, p] = L[q, p]
                elif p > r:
                    L[q - 1, p - 1] = L[q, p]
            D[q - 1] = D[q]
        del self.W[r], self.side[r], self.lam[r]

    def solve(self, b: list) -> list:
        """lam* = -(L D L')^-1 b."""
        L, D = self.L, self.D
        k = len(b)
        t = []
        for q in range(k):
            s = -b[q]
            for p in range(q):
                s = s - L[q, p] * t[p]
            t.append(s)
        for q in range(k):
            t[q] = t[q] / D[q]
        x = [0] * k
        self.backward(t, x)
        return x

    def backward(self, y: list, out) -> None:
        """out[:k] = L'^-1 y, k = len(y): the back substitution of add's dependency and of solve."""
        L, k = self.L, len(y)
        for q in range(k - 1, -1, -1):
            s = y[q]
            for p in range(q + 1, k):
                s = s - L[p, q] * out[p]
            out[q] = s

    def refactor(self) -> None:
        """L D L' of W from scratch; a constraint that now looks dependent leaves W."""
        old = list(zip(self.W, self.side, self.lam))
        self.W, self.side, self.lam = [], [], []
        for i, s, lam in old:
            self.add(i, s, lam)


def solve(qp: ActiveSetQp, theta: np.ndarray, warm: np.ndarray | None = None, real: str = "double",
          max_iter: int | None = None) -> Solution:
    """Solve the axis QP at parameters theta (nt,), warm-started from the working set `warm` (nc,:
    sign per row, e.g. the last Solution.signs shifted by MpcQp.shift; None: cold, from qp.cold), in the real
    type of a build ("float" or "double"), capped at qp.max_iter iterations (or max_iter)."""
    dt = DTYPES[real]
    tol = qp.tolerances[real]
    primal_tol, dual_tol = dt(tol.primal), dt(tol.dual)
    ulps = dt(4) * np.finfo(dt).eps          # a few ulps

    def refine(x: list):
        """At most REFINE_STEPS steps of refinement of the multipliers x + lam_lo of W (x in
        place); the low parts lam_lo and the plan (w, w_lo)."""
        lam_lo = np.zeros(k, dtype=dt)
        b_lo[:] = [bound_lo(i, s, v) for i, s, v in zip(f.W, f.side, b)]
        for _ in range(REFINE_STEPS):
            w, w_lo = _plan(f.W, x, lam_lo, M, M_lo, dt)
            delta = f.solve(list(_residuals(M, M_lo, f.W, np.array(b, dtype=dt), np.array(b_lo, dtype=dt), w, w_lo, dt)))
            within = True        # a step that moves no high part: the next would gain nothing
            for q in range(k):
                x[q], t = _two_sum(x[q], delta[q])
                lam_lo[q] = lam_lo[q] + t
                within = within and t == delta[q]
            if within:
                break
        return (lam_lo, *_plan(f.W, x, lam_lo, M, M_lo, dt))

    def bound_lo(i: int, side: int, v):
        """The low part of row i's bound at `side` beyond its value v in the working precision:
        E[i] (p + p_lo) + e[i] compensated on the data's two parts, minus v (the C's bound_lo)."""
        e, e_lo = (eu[i], eu_lo[i]) if side > 0 else (el[i], el_lo[i])
        acc, lo_sum = e, e_lo
        for j in np.flatnonzero(E[i]):
            acc, lo_sum = _add_product(acc, lo_sum, E[i, j], p[j], E[i, j] * p_lo[j] + E_lo[i, j] * p[j], dt)
        return (acc - v) + lo_sum

    def misses(w, w_lo):
        """Whether the plan misses one of W's equations by more than the primal tolerance and a
        few ulps of |b| and the plan's size (what the refinement reaches is relative to it)."""
        size = dt(0)
        for x in w:
            size = size + abs(x)
        bw = np.array(b, dtype=dt)
        res = _residuals(M, M_lo, f.W, bw, np.array(b_lo, dtype=dt), w, w_lo, dt)
        return bool(np.any(np.abs(res) > primal_tol + ulps * (np.abs(bw) + size)))
    cap = qp.max_iter if max_iter is None else max_iter
    nc, nz = qp.nc, qp.nz
    G, TG, TC = qp.G.astype(dt), qp.TG.astype(dt), qp.TC.astype(dt)
    (M, M_lo), (E, E_lo), (el, el_lo), (eu, eu_lo) = (split(a, real) for a in (qp.M, qp.E, qp.el, qp.eu))
    data = (nc, M, M_lo, *split(qp.rinv, real), *split(qp.zc, real))     # what the plan z is formed from
    theta = np.asarray(theta).astype(dt)
    p, p_lo = theta.copy(), np.zeros(qp.nt, dtype=dt)
    p[:qp.n], p_lo[:qp.n] = _two_sum(theta[:qp.n], -theta[qp.n:2 * qp.n])
    b_lo = []

    c = np.zeros(nc, dtype=dt)
    for j in range(qp.nt):
        c = c + E[:, j] * p[j]
    lo, hi = c + el, c + eu
    f = _Factor(G, nz, dt(tol.pivot))
    warm = qp.cold if warm is None else warm
    for i in np.flatnonzero(warm):
        side = 1 if warm[i] > 0 else -1
        if np.isfinite(hi[i] if side > 0 else lo[i]):
            f.add(int(i), side, dt(0))
    fresh, refactorizations, it = True, 0, 0
    pending, pending_side, pending_lam = -1, 0, dt(0)
    unvouched = False
    # (row, side) the last zero step removed, and the last exchange added / removed (while W is
    # otherwise unchanged since)
    zero_out, swap_in, swap_out = None, None, None
    while True:
        if it >= cap:
            return _result(st.MAX_ITER, it, f, dt, data, refactorizations)
        it += 1
        k = len(f.W)
        if pending >= 0:
            # pending depends on W: move along p (w fixed) until a multiplier of W reaches zero
            step = [-pending_side * f.c[q] for q in range(k)]
            alpha, block = None, -1
            for q in range(k):
                if f.side[q] * step[q] < -dual_tol:
                    a = -f.lam[q] / step[q]
                    if alpha is None or a < alpha:
                        alpha, block = a, q
            if block < 0:
                return _result(st.PRIMAL_INFEASIBLE, it, f, dt, data, refactorizations)
            if (pending, pending_side) == swap_out and (f.W[block], f.side[block]) == swap_in:   # undoing the last exchange
                return _result(st.SOLVER_ERROR, it, f, dt, data, refactorizations)
            for q in range(k):
                f.lam[q] = f.lam[q] + alpha * step[q]
            pending_lam = pending_lam + alpha * pending_side
            swap_out, zero_out = (f.W[block], f.side[block]), None
            f.remove(block)
            fresh = False
            if f.add(pending, pending_side, pending_lam):
                swap_in, pending = (pending, pending_side), -1
            continue
        b = [hi[i] if s > 0 else lo[i] for i, s in zip(f.W, f.side)]
        lam_star = f.solve(b)
        if unvouched:      # a row in on the unit rows' values, below what the Gram factor resolves
            refine(lam_star)
            unvouched = False
        alpha, block, nonzero = None, -1, 0
        for q in range(k):
            if f.side[q] * lam_star[q] < -dual_tol:
                a = f.lam[q] / (f.lam[q] - lam_star[q])
                nonzero += f.lam[q] != 0
                if alpha is None or a < alpha:
                    alpha, block = a, q
        f.compared += nonzero >= 2
        if block >= 0:
            for q in range(k):
                f.lam[q] = f.lam[q] + alpha * (lam_star[q] - f.lam[q])
            zero_out = (f.W[block], f.side[block]) if alpha == 0 else None
            swap_in = swap_out = None
            f.remove(block)
            fresh = False
            continue
        f.lam = list(lam_star)
        y = _values(f, G, TG, TC, qp.t0, dt)
        drift, size = dt(0), dt(1)
        for q in range(k):
            drift = max(drift, abs(y[f.W[q]] - b[q]))
            size = size + abs(f.lam[q])
        if drift > primal_tol * size:
            if fresh:
                return _result(st.SOLVER_ERROR, it, f, dt, data, refactorizations)
            f.refactor()
            fresh, refactorizations = True, refactorizations + 1
            continue
        trust = primal_tol * size
        i, side = _most_violated(y, lo, hi, f.W, trust)
        if i < 0:
            # rows these values cannot vouch for (within 2 trust of a bound) are checked on the unit rows
            inw = set(f.W)
            near = [r for r in range(nc) if r not in inw and (hi[r] - y[r] < trust + trust or y[r] - lo[r] < trust + trust)]
            lam_lo, w, w_lo = refine(f.lam)
            if misses(w, w_lo):
                f.lam = _qr_solve(M[f.W], b, dt)
                lam_lo, w, w_lo = refine(f.lam)
                if misses(w, w_lo):
                    return _result(st.SOLVER_ERROR, it, f, dt, data, refactorizations)
            best, block = -dt(tol.final), -1
            for q in range(len(f.W)):      # a refined multiplier on the wrong side: its row leaves at a zero step
                if f.side[q] * f.lam[q] < best:
                    best, block = f.side[q] * f.lam[q], q
            if block >= 0:
                zero_out, swap_in, swap_out = (f.W[block], f.side[block]), None, None
                f.remove(block)
                fresh = False
                continue
            best = dt(tol.final)
            for r in near:        # a free side (the C's bound +-1e30) is never violated
                up = low = -np.inf
                if np.isfinite(hi[r]):
                    up = -_residuals(M, M_lo, [r], hi[r:r + 1], np.array([bound_lo(r, 1, hi[r])]), w, w_lo, dt)[0]
                if np.isfinite(lo[r]):
                    low = _residuals(M, M_lo, [r], lo[r:r + 1], np.array([bound_lo(r, -1, lo[r])]), w, w_lo, dt)[0]
                if up > best:
                    best, i, side = up, r, 1
                if low > best:
                    best, i, side = low, r, -1
            if i < 0:
                return _result(st.SOLVED, it, f, dt, data, refactorizations, lam_lo)
            unvouched = True
        if (i, side) == zero_out:   # back in at once, at the same bound, after leaving at a zero step
            return _result(st.SOLVER_ERROR, it, f, dt, data, refactorizations)
        fresh, zero_out = False, None
        if f.add(i, side, dt(0)):
            swap_in = swap_out = None
        else:
            pending, pending_side, pending_lam = i, side, dt(0)


def _values(f: _Factor, G: np.ndarray, TG: np.ndarray, TC: np.ndarray, t0: int, dt) -> np.ndarray:
    """y = -G[:, W] lam (nc,), W in order; rows t0.. (Xf's facets of a long QP) as -g_i' xi with
    xi = sum of lam_q C[:, W_q] (codegen.active_set), as the C's gram_values."""
    nc = G.shape[0]
    y = np.zeros(nc, dtype=dt)
    xi = np.zeros(TC.shape[0], dtype=dt)
    for q, r in enumerate(f.W):
        y[:t0] = y[:t0] - f.lam[q] * G[r, :t0]
        if t0 < nc:
            xi = xi + f.lam[q] * TC[:, r]
    acc = np.zeros(nc - t0, dtype=dt)
    for j in range(len(xi)):
        acc = acc + TG[:, j] * xi[j]
    y[t0:] = -acc
    return y


def _most_violated(y, lo, hi, W: list, tol) -> tuple[int, int]:
    """(row, side) of the constraint outside W that the values y (nc,) violate most, by more than
    tol; (-1, 0) if none. Sides: +1 upper, -1 lower; ties to the first row, upper before lower."""
    up, low = y - hi, lo - y
    up[W] = -np.inf
    low[W] = -np.inf
    both = np.column_stack((up, low)).ravel()
    j = int(np.argmax(both))
    return (j // 2, 1 if j % 2 == 0 else -1) if both[j] > tol else (-1, 0)


def _two_sum(a, b):
    """(s, e) with a + b = s + e exactly (Knuth's TwoSum), in the real type of a and b (scalars or
    arrays)."""
    s = a + b
    z = s - a
    return s, (a - (s - z)) + (b - z)


def _two_prod(a, b, dt):
    """(p, e) with a b = p + e exactly: e the rounding error of p = a b, which the C takes from a
    fused multiply-add, fma(a, b, -p). Here in float from the exact double product, in double by
    Dekker's product of Veltkamp's halves (exact in any IEEE arithmetic, so the same bits)."""
    p = a * b
    if dt is np.float32:
        return p, (np.multiply(a, b, dtype=np.float64) - p.astype(np.float64)).astype(dt)
    a1, a2 = _split(a)
    b1, b2 = _split(b)
    return p, a2 * b2 - (((p - a1 * b1) - a2 * b1) - a1 * b2)


def _add_product(s, lo, a, b, extra, dt):
    """(s, lo) with s + lo += a b + extra, compensated as the C's add_product: the product's
    rounding error and the sum's gathered in lo with extra (a low part's product). A subtraction
    is the product of -a (the same bits)."""
    pr, e = _two_prod(a, b, dt)
    s, t = _two_sum(s, pr)
    return s, lo + ((t + e) + extra)


def _split(a):
    """a = hi + lo, each with half of double's 53 significant bits (Veltkamp)."""
    c = 134217729.0 * a           # 2^27 + 1
    hi = c - (c - a)
    return hi, a - hi


def _residuals(M: np.ndarray, M_lo: np.ndarray, rows: list, b: np.ndarray, b_lo: np.ndarray, w: np.ndarray,
               w_lo: np.ndarray, dt) -> np.ndarray:
    """(b + b_lo)[q] - (M + M_lo)[rows[q]] (w + w_lo) for every q, compensated (the C's
    row_residual: the terms in column order, a zero entry, which the C's sparse row skips, changing
    nothing)."""
    s, c = b.copy(), b_lo.copy()
    R, R_lo = M[rows], M_lo[rows]
    for j in range(M.shape[1]):
        s, c = _add_product(s, c, -R[:, j], w[j], -(R[:, j] * w_lo[j] + R_lo[:, j] * w[j]), dt)
    return s + c


def _qr_solve(MW: np.ndarray, b: list, dt) -> list:
    """lam of the working set's equations M[W] w = b, w = -M[W]' lam, by the Householder QR of
    M[W]' = Q R (k columns, from scratch): R' u = b, R lam = -u. Its accuracy goes with the
    condition of M[W], where the Gram factor's goes with its square."""
    k, nz = MW.shape
    A = [MW[q].copy() for q in range(k)]          # column q of M[W]'
    rdiag = []
    for j in range(k):
        v = A[j]
        norm2 = dt(0)
        for i in range(j, nz):
            norm2 = norm2 + v[i] * v[i]
        alpha = np.sqrt(norm2)
        if v[j] > 0:
            alpha = -alpha
        v[j] = v[j] - alpha
        t = dt(0)
        for i in range(j, nz):
            t = t + v[i] * v[i]
        for q in range(j + 1, k):
            c = A[q]
            s = dt(0)
            for i in range(j, nz):
                s = s + v[i] * c[i]
            s = (s + s) / t
            for i in range(j, nz):
                c[i] = c[i] - s * v[i]
        rdiag.append(alpha)
    u = []
    for q in range(k):
        s = b[q]
        for j in range(q):
            s = s - A[q][j] * u[j]
        u.append(s / rdiag[q])
    lam = [dt(0)] * k
    for q in range(k - 1, -1, -1):
        s = u[q]
        for j in range(q + 1, k):
            s = s - A[j][q] * lam[j]
        lam[q] = s / rdiag[q]
    return [-x for x in lam]


def _plan(W: list, lam: list, lam_lo: np.ndarray, M: np.ndarray, M_lo: np.ndarray, dt) -> tuple[np.ndarray, np.ndarray]:
    """(w, w_lo) (nz,) with w + w_lo = -(M + M_lo)[W]' (lam + lam_lo), compensated as the C's plan()."""
    nz = M.shape[1]
    w, w_lo = np.zeros(nz, dtype=dt), np.zeros(nz, dtype=dt)
    for q, i in enumerate(W):
        w, w_lo = _add_product(w, w_lo, -lam[q], M[i], -(lam_lo[q] * M[i] + lam[q] * M_lo[i]), dt)
    return w, w_lo


def _result(status: int, it: int, f: _Factor, dt, data: tuple, refactorizations: int,
            lam_lo: np.ndarray | None = None) -> Solution:
    """data: (nc, M, M_lo, rinv, rinv_lo, zc, zc_lo) in the working precision; lam_lo: the low parts
    of the multipliers of the final check (SOLVED), else zero. The plan z = rinv (w + w_lo) + zc,
    compensated on the data's two parts (the C's plan and z)."""
    nc, M, M_lo, rinv, rinv_lo, zc, zc_lo = data
    signs = np.zeros(nc)
    lam = np.zeros(nc)
    lam_lo = np.zeros(len(f.W), dtype=dt) if lam_lo is None else lam_lo
    for q, i in enumerate(f.W):
        signs[i] = f.side[q]
        lam[i] = f.lam[q]
    w, w_lo = _plan(f.W, f.lam, lam_lo, M, M_lo, dt)
    z = np.zeros(len(w))
    for j in range(len(w)):
        acc, lo = _add_product(zc[j], zc_lo[j], rinv[j], w[j], rinv[j] * w_lo[j] + rinv_lo[j] * w[j], dt)
        z[j] = acc + lo
    return Solution(status, it, float(z[0]), z, signs, lam, refactorizations, f.compared)
