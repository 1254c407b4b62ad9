"""Disturbance observer for offset-free tracking (SPEC §3): a Luenberger observer on [x; d].

Augmented model: [x; d]+ = [A B; 0 1][x; d] + [B; 0] v, y = [C 0][x; d]. The update

    xhat+ = Aa xhat + Ba v + L (y - Ca xhat)

is fed the input v that was actually applied (after clipping), so saturation cannot wind it up.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.signal import place_poles


@dataclass(frozen=True, eq=False)
class Observer:
    Aa: np.ndarray   # (n+1, n+1)
    Ba: np.ndarray   # (n+1,)
    Ca: np.ndarray   # (n+1,)
    L: np.ndarray    # (n+1,) gain; eig(Aa - L Ca) are the configured poles

    def update(self, xhat: np.ndarray, v: float, y: float) -> np.ndarray:
        """Next estimate [x; d] (n+1,) from the estimate, the applied input v and the output y."""
        return self.Aa @ xhat + self.Ba * v + self.L * (y - self.Ca @ xhat)


def place(A: np.ndarray, B: np.ndarray, poles) -> np.ndarray:
    """Gain K (m, n) with eig(A - B K) = poles (scipy's pole placement)."""
    return place_poles(A, B, np.asarray(poles, dtype=float)).gain_matrix


def disturbance_observer(A: np.ndarray, B: np.ndarray, C: np.ndarray, poles) -> Observer:
    """Observer of x (n) and an input disturbance d, with error poles `poles` (n+1)."""
    n = A.shape[0]
    Aa = np.block([[A, B], [np.zeros((1, n)), np.ones((1, 1))]])
    Ba = np.concatenate((B[:, 0], [0.0]))
    Ca = np.concatenate((C[0], [0.0]))
    L = place(Aa.T, Ca[:, None], poles).T[:, 0]
    return Observer(Aa, Ba, Ca, L)
