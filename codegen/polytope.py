"""H-polytopes {x : H x <= h}, with LP-based redundancy removal, Chebyshev ball and 2-D projection."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.optimize import linprog
from scipy.spatial import ConvexHull

LP_TOL = 1e-9


def support(H: np.ndarray, h: np.ndarray, c: np.ndarray) -> tuple[float, np.ndarray | None]:
    """max c'x s.t. H x <= h, by HiGHS. Returns (value, argmax); (inf, None) if unbounded.

    Raises ValueError if the set is empty.
    """
    free = [(None, None)] * H.shape[1]
    res = linprog(-c, A_ub=H, b_ub=h, bounds=free, method="highs")
    if res.status == 3:
        return np.inf, None
    if res.status == 2:
        # HiGHS' presolve can call an unbounded LP infeasible: ask the feasibility question alone.
        if linprog(np.zeros_like(c), A_ub=H, b_ub=h, bounds=free, method="highs").status == 0:
            return np.inf, None
        raise ValueError("support: the polytope is empty")
    if res.status != 0:
        raise RuntimeError(f"support: LP failed ({res.message})")
    return -res.fun, res.x


def normalize(H: np.ndarray, h: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Scale every row to unit 2-norm (same set, better conditioned LPs and QPs)."""
    s = np.linalg.norm(H, axis=1)
    return H / s[:, None], h / s


@dataclass(frozen=True, eq=False)
class Polytope:
    """{x in R^n : H x <= h}; H (m, n), h (m,)."""
    H: np.ndarray
    h: np.ndarray

    @property
    def dim(self) -> int:
        return self.H.shape[1]

    def contains(self, x: np.ndarray, tol: float = 0.0) -> bool:
        return bool(np.all(self.H @ x <= self.h + tol))

    def intersect(self, other: "Polytope") -> "Polytope":
        return Polytope(np.vstack((self.H, other.H)), np.concatenate((self.h, other.h)))

    def minimal(self, tol: float = LP_TOL) -> tuple["Polytope", int]:
        """Redundant rows removed (one LP per row), rows normalized. Returns (polytope, LPs solved).

        Row i is redundant when max H_i x over the other kept rows (plus H_i x <= h_i + 1, to keep
        the LP bounded) does not exceed h_i.
        """
        H, h = normalize(self.H, self.h)
        # Drop exact duplicates first: they are redundant w.r.t. each other and would both stay.
        _, first = np.unique(np.round(np.column_stack((H, h)), 12), axis=0, return_index=True)
        keep = sorted(first)
        lps = 0
        i = 0
        while i < len(keep):
            row = keep[i]
            others = [k for k in keep if k != row]
            Hl = np.vstack((H[others], H[row]))
            hl = np.concatenate((h[others], [h[row] + 1.0]))
            value, _ = support(Hl, hl, H[row])
            lps += 1
            if value <= h[row] + tol:
                keep.pop(i)
            else:
                i += 1
        return Polytope(H[keep], h[keep]), lps

    def chebyshev_ball(self) -> tuple[np.ndarray, float]:
        """Center (n,) and radius of the largest Euclidean ball inside (one LP)."""
        norms = np.linalg.norm(self.H, axis=1)
        n = self.dim
        c = np.zeros(n + 1)
        c[-1] = -1.0
        res = linprog(c, A_ub=np.column_stack((self.H, norms)), b_ub=self.h,
                      bounds=[(None, None)] * n + [(0, None)], method="highs")
        if res.status != 0:
            raise ValueError(f"chebyshev_ball: {res.message}")
        return res.x[:n], float(res.x[-1])

    def projection_vertices(self, dims: tuple[int, int], directions: int = 256) -> np.ndarray:
        """Vertices (k, 2) of the projection onto coordinates `dims`, counter-clockwise.

        Support points in `directions` evenly spread directions, then their convex hull: exact
        vertices of the projection, an inner approximation that converges as directions grow.
        """
        pts = []
        for angle in np.linspace(0.0, 2 * np.pi, directions, endpoint=False):
            c = np.zeros(self.dim)
            c[list(dims)] = (np.cos(angle), np.sin(angle))
            value, x = support(self.H, self.h, c)
            if x is None:
                raise ValueError("projection_vertices: the polytope is unbounded")
            pts.append(x[list(dims)])
        pts = np.array(pts)
        hull = ConvexHull(pts)
        return pts[hull.vertices]


def box(lo: np.ndarray, hi: np.ndarray) -> Polytope:
    """{lo <= x <= hi} with infinite bounds dropped; lo, hi (n,)."""
    n = len(lo)
    rows, rhs = [], []
    for i in range(n):
        e = np.zeros(n)
        e[i] = 1.0
        if np.isfinite(hi[i]):
            rows.append(e)
            rhs.append(hi[i])
        if np.isfinite(lo[i]):
            rows.append(-e)
            rhs.append(-lo[i])
    return Polytope(np.array(rows).reshape(-1, n), np.array(rhs))
