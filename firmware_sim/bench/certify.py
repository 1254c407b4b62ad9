"""Exact complexity certification of the active-set solver's cold iteration count (issue 12), by
following the solver on regions of the parameters (Arnström and Axehill's approach).

The axis QP depends on p = [e, d] (the state's error from its target and the input disturbance;
bench.qp_samples: the reference does not move the QP), and the parameter region is the axis'
feasible set, the projection of the lifted polytope {(p, z) : l <= A z <= u, slacks 0} of
FeasibleSampler. On a region where the working set W is fixed, the multipliers lam* of W are
affine in p (the factorization depends on W alone), so are the constraint values y = -G[:, W]
lam* and the bounds: each decision the solver takes (which multipliers of lam* have the wrong
sign, which row is violated most, whether one is violated at all) is the sign of an affine
function, and splitting the region by it (linear programs) gives regions where the path is fixed.
A dual step whose leaving constraint is chosen among two or more nonzero multipliers compares
lam_q / (lam_q - lam*_q) with lam_r / (lam_r - lam*_r): a quadric, not a hyperplane; and a partial
step with a nonzero multiplier leaves lam rational in p. Where such a comparison (or a dependent
exchange, or a decision on a rational lam) is needed, the certification stops there and says so
(bench.qp.census counts how often the sampled solves need one: z, x and y often, yaw never).

Exact arithmetic: no tolerance but the factorization's pivot (which depends on W alone, not on p),
no drift and no refinement; a leaf's count is the twin's wherever p is not within rounding of a
region's boundary. Regions thinner than MIN_RADIUS (Chebyshev radius in p) are dropped.
"""
from __future__ import annotations

import json
from dataclasses import dataclass

import numpy as np
from quadmpc.codegen.config import AXES, load_config
from quadmpc.codegen.design import design
from quadmpc.firmware_sim.bench.qp_samples import FeasibleSampler
from quadmpc.firmware_sim.paths import results_dir
from quadmpc.firmware_sim.reference.active_set import _Factor
from scipy.optimize import linprog

MIN_RADIUS = 1e-9        # regions (and decisions) thinner than this in p are not followed
MAX_NODES = 3000         # solver passes followed at most over all regions (yaw: about 6 minutes)


@dataclass(frozen=True)
class Certificate:
    axis: str
    certified: bool               # every region followed to the end of its solve
    why_not: str                  # "" when certified, else the decision that is not polyhedral
    iterations_max: int           # the largest count over the regions followed (certified: over all)
    leaves: list                  # (halfspaces H (m, k), h (m,), iterations, status) per final region
    nodes: int                    # solver passes followed


class _Region:
    """The feasible set of the axis intersected with H p <= h."""

    def __init__(self, sampler: FeasibleSampler, H: np.ndarray, h: np.ndarray):
        self.s, self.H, self.h = sampler, H, h

    def cut(self, a: np.ndarray, b: float) -> "_Region":
        """The region with a' p <= b added."""
        return _Region(self.s, np.vstack((self.H, a)), np.append(self.h, b))

    def chebyshev(self) -> tuple[float, np.ndarray | None]:
        """(radius, center) of the region's Chebyshev ball in p (its cuts; the feasible set taken as
        it is): (-1, None) when empty."""
        s, k = self.s, self.s.k
        nz = s.qp.nz
        # variables (p, z, t): maximize t, H p + t |H_i| <= h, the lifted feasible set
        norms = np.linalg.norm(self.H, axis=1) if len(self.H) else np.zeros(0)
        A = [np.hstack((s.A_ub, np.zeros((len(s.A_ub), 1))))]
        b = [s.b_ub]
        if len(self.H):
            A.append(np.hstack((self.H, np.zeros((len(self.H), nz)), norms[:, None])))
            b.append(self.h)
        c = np.zeros(k + nz + 1)
        c[-1] = -1.0
        r = linprog(c, A_ub=np.vstack(A), b_ub=np.concatenate(b), bounds=s.lp_bounds + [(None, 1.0)],
                    method="highs")
        return (-r.fun, r.x[:k]) if r.status == 0 else (-1.0, None)

    def radius(self) -> float:
        return self.chebyshev()[0]

    def admits(self, a: np.ndarray, b: float) -> bool:
        """Whether a' p < b holds on a part of the region thicker than MIN_RADIUS."""
        return self.cut(a, b).radius() > MIN_RADIUS


def _affine_bounds(sampler: FeasibleSampler, aq) -> tuple[np.ndarray, np.ndarray]:
    """(lo, hi) (nc, k + 1): the QP's row bounds as affine functions [coefficients, constant] of p
    (exact: the map from p to the bounds is affine; inf where a side is free)."""
    k = sampler.k

    def bounds(p: np.ndarray):
        return aq.bounds(sampler.T @ p)

    lo0, hi0 = bounds(np.zeros(k))
    lo, hi = np.zeros((aq.nc, k + 1)), np.zeros((aq.nc, k + 1))
    lo[:, -1], hi[:, -1] = lo0, hi0
    for j in range(k):
        e = np.zeros(k)
        e[j] = 1.0
        lj, hj = bounds(e)
        with np.errstate(invalid="ignore"):      # inf - inf on the free sides, replaced by 0
            lo[:, j] = np.where(np.isfinite(lo0), lj - lo0, 0.0)
            hi[:, j] = np.where(np.isfinite(hi0), hj - hi0, 0.0)
    return lo, hi


def certify(d, axis: str, max_nodes: int = MAX_NODES) -> Certificate:
    """Follow the cold solve of `axis` of design d over its feasible parameter set."""
    aq = d.axes[axis].active_set
    sampler = FeasibleSampler(d, axis, seed=0, disturbance=True)
    k = sampler.k
    lo, hi = _affine_bounds(sampler, aq)
    pivot = aq.tolerances["double"].pivot
    leaves, nodes, why = [], 0, ""
    zero = np.zeros(k + 1)

    f0 = _Factor(aq.G.astype(float), aq.nz, pivot)
    for i in np.flatnonzero(aq.cold):
        side = 1 if aq.cold[i] > 0 else -1
        if np.isfinite((hi if side > 0 else lo)[i, -1]):
            f0.add(int(i), side, None)
    # a node: (region, W, side, lam (affine rows or None: rational in p), iterations so far, zero_out)
    stack = [(_Region(sampler, np.zeros((0, k)), np.zeros(0)), list(f0.W), list(f0.side),
              [zero.copy() for _ in f0.W], 0, None)]

    def factor(W, side):
        f = _Factor(aq.G.astype(float), aq.nz, pivot)
        for i, s in zip(W, side):
            if not f.add(i, s, None):
                raise AssertionError("a working set the solver built must factor again")
        return f

    while stack and not why:
        region, W, side, lam, it, zero_out = stack.pop()
        nodes += 1
        if nodes > max_nodes:
            why = f"more than {max_nodes} solver passes"
            break
        it += 1
        f = factor(W, side)
        kw = len(W)
        B = np.array([(hi if s > 0 else lo)[i] for i, s in zip(W, side)]).reshape(kw, k + 1)
        # lam* = f.solve(b) is linear in b: one solve per column of the affine map
        star = np.column_stack([f.solve(list(B[:, j])) for j in range(k + 1)]) if kw else np.zeros((0, k + 1))
        # the wrong-signed multipliers: split the region until each one's sign is fixed on it
        undecided = None
        wrong = []
        for q in range(kw):
            g = side[q] * star[q]                   # side lam*_q >= 0: dual feasible
            can_neg = region.admits(g[:k], -g[-1])  # g' p + g0 < 0 somewhere
            can_pos = region.admits(-g[:k], g[-1])
            if can_neg and can_pos:
                undecided = g
                break
            if can_neg:
                wrong.append(q)
        if undecided is not None:
            g = undecided
            stack.append((region.cut(g[:k], -g[-1]), W, side, lam, it - 1, zero_out))
            stack.append((region.cut(-g[:k], g[-1]), W, side, lam, it - 1, zero_out))
            nodes -= 1
            continue
        if wrong:
            zero_q = [q for q in wrong if lam[q] is not None and not lam[q].any()]
            if zero_q:
                block, new_lam, new_zero_out = zero_q[0], lam, (W[zero_q[0]], side[zero_q[0]])
            elif len(wrong) == 1:
                block, new_lam, new_zero_out = wrong[0], [None] * kw, None
            else:
                why = (f"iteration {it}: the leaving constraint is chosen among {len(wrong)} nonzero "
                       f"multipliers (a quadric boundary in p)")
                break
            keep = [q for q in range(kw) if q != block]
            stack.append((region, [W[q] for q in keep], [side[q] for q in keep],
                          [new_lam[q] for q in keep], it, new_zero_out))
            continue
        Y = -aq.G[:, W] @ star if kw else np.zeros((aq.nc, k + 1))
        inw = set(W)
        cands = []
        for i in range(aq.nc):
            if i in inw:
                continue
            if np.isfinite(hi[i, -1]):
                cands.append((i, 1, Y[i] - hi[i]))
            if np.isfinite(lo[i, -1]):
                cands.append((i, -1, lo[i] - Y[i]))
        live = [c for c in cands if region.admits(-c[2][:k], c[2][-1])]     # violated somewhere
        rest = region
        for i, s, v in live:
            rest = rest.cut(v[:k], -v[-1])                                   # v <= 0: not violated
        if rest.radius() > MIN_RADIUS:
            leaves.append((rest.H, rest.h, it, "solved"))
        for n_, (i, s, v) in enumerate(live):
            sub = region.cut(-v[:k], v[-1])                                   # v > 0
            for m_, (_, _, u) in enumerate(live):
                if m_ != n_:
                    w_ = u - v                                               # v >= u (ties: the first)
                    sub = sub.cut(w_[:k], -w_[-1])
            if sub.radius() <= MIN_RADIUS:
                continue
            if (i, s) == zero_out:
                leaves.append((sub.H, sub.h, it, "solver_error"))
                continue
            f2 = factor(W, side)
            if not f2.add(i, s, None):
                why = f"iteration {it}: a dependent exchange (row {i})"
                break
            stack.append((sub, W + [i], side + [s], [row.copy() for row in star] + [zero.copy()],
                          it, None))
    its = max((leaf[2] for leaf in leaves), default=0)
    return Certificate(axis, not why and not stack, why, its, leaves, nodes)


def center(sampler: FeasibleSampler, H: np.ndarray, h: np.ndarray) -> np.ndarray:
    """The Chebyshev center (in p) of a leaf's region."""
    r, p = _Region(sampler, H, h).chebyshev()
    assert r > MIN_RADIUS
    return p


def run(d=None, axes=AXES, max_nodes: int = MAX_NODES) -> dict:
    """{axis: {certified, why_not, iterations_max, regions, passes}} of design d (default: the
    flight profile), printed and written to results/bench_certify.json (`quadmpc bench --parts
    certify`, not in the default parts: it does not finish)."""
    d = design(load_config("flight")) if d is None else d
    print(f"certification of the cold iteration count (firmware_sim/bench/certify.py), at most {max_nodes} passes:")
    out = {}
    for a in axes:
        c = certify(d, a, max_nodes)
        out[a] = {"certified": c.certified, "why_not": c.why_not, "iterations_max": c.iterations_max,
                  "regions": len(c.leaves), "passes": c.nodes}
        print(f"{a:<5}{'certified' if c.certified else 'not certified'}: largest count {c.iterations_max} over "
              f"{len(c.leaves)} final regions, {c.nodes} solver passes followed" + (f"; {c.why_not}" if c.why_not else ""))
    results_dir().mkdir(parents=True, exist_ok=True)
    (results_dir() / "bench_certify.json").write_text(json.dumps(out, indent=1) + "\n")
    return out
