"""Discrete LQR with the project's sign convention: the law is u = K x."""
from __future__ import annotations

import numpy as np
import scipy.linalg


def dlqr(A: np.ndarray, B: np.ndarray, Q: np.ndarray, R: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Infinite-horizon discrete LQR.

    A (n, n), B (n, m), Q (n, n) PSD, R (m, m) PD. Returns (K (m, n), P (n, n)) with P the
    stabilizing DARE solution P = Q + A'PA - A'PB (R + B'PB)^-1 B'PA and
    K = -(R + B'PB)^-1 B'PA, so that u = K x (K is minus python-control's dlqr gain).
    """
    R = np.atleast_2d(R)
    P = scipy.linalg.solve_discrete_are(A, B, Q, R)
    P = 0.5 * (P + P.T)
    K = -np.linalg.solve(R + B.T @ P @ B, B.T @ P @ A)
    return K, P
