"""What the sensor noise costs a design: the stationary spread of the true state, of the estimate's
error and of the axis input in the linear closed loop of one axis (LQG covariance analysis).

The loop is the design's own: the plant x+ = A x + B (v + w), every sensor y = x + nu (nu white,
standard deviation `multiple` times config [sensors]), the axis estimator (its gain at `level`:
0 the nominal gain, then the rate levels' and the noise levels' gains, as Estimator.update takes
them), and the MPC's law where no constraint is active: the prestabilized condensing makes the
unconstrained MPC the LQR law around its target, v = us + K (x0 - xs) with [xs; us] = Md d_hat
(reference 0), x0 the estimate (kind "kalman") or the measurement (kind "observer", or no
estimator). With z = [x; prior] the loop is linear,

    z+ = F z + G [nu; w],   stationary covariance X = F X F' + G diag(Vnu, sigma_w^2) G'

(scipy.linalg.solve_discrete_lyapunov). No constraint, saturation, dispersion or nonlinearity is
in it: it is the spread the noise causes before any bound acts, so a state whose sigma is near its
bound (roll and pitch against the angle box) has the bound active much of the time from noise alone.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.linalg

from .design import AxisDesign


@dataclass(frozen=True)
class NoiseBudget:
    """Stationary standard deviations of one axis' linear loop; shapes with n states."""
    axis: str
    multiple: float              # the sensors' noise, times config [sensors]
    level: int                   # the estimator gain used (0: nominal, then bank_L's)
    state_sigma: np.ndarray      # (n,) of the true state about its target (the state's units)
    estimate_sigma: np.ndarray   # (n,) of the error of the state the MPC solves from
    input_sigma: float           # of the axis input v (input units)
    spectral_radius: float       # of the closed loop (< 1: the spread is finite)


def noise_level(ax: AxisDesign, multiple: float) -> int:
    """The gain level the estimator holds under white noise of `multiple` times [sensors] on every
    sensor: the highest noise level whose design (2^j times [sensors]) is at most the multiple, or
    0 (the nominal gain; an axis without noise levels)."""
    est = ax.estimator
    if est is None or not est.noise_levels or multiple < 2.0:
        return 0
    j = min(int(np.floor(np.log2(multiple))), est.noise_levels)
    return est.rate_levels + j


def noise_budget(ax: AxisDesign, sensor_sigma: np.ndarray, multiple: float, level: int | None = None,
                 input_noise: float = 0.0) -> NoiseBudget:
    """The axis' LQG spread with every sensor at `multiple` times sensor_sigma (n,) (config
    [sensors] per state of the axis), the estimator's gain at `level` (None: noise_level), white
    noise of standard deviation input_noise on the plant's input (input units; the loop's plant
    has none)."""
    A, B, K, n = ax.sub.A, ax.sub.B, ax.K, ax.sub.A.shape[0]
    level = noise_level(ax, multiple) if level is None else level
    Vnu = np.diag((multiple * np.asarray(sensor_sigma, dtype=float)) ** 2)
    est = ax.estimator
    if est is None:
        # the MPC solves from the measurement: v = K (x + nu)
        F = A + B @ K
        G = np.hstack((B @ K, B))
        Gx, Gn = K, K
    else:
        L = est.L if level == 0 else est.bank_L[level - 1]
        S = est.Ca[:, :n]                                  # the measured states
        Md = ax.target.Md
        gain_d = float(Md[n] - K[0] @ Md[:n])                # v's dependence on d_hat through the target
        ed = np.zeros((1, n + 1))
        ed[0, n] = gain_d
        J = np.eye(n + 1) - L @ est.Ca                      # estimate = J prior + L S (x + nu)
        if est.kind == "kalman":
            Fa = np.hstack((K, [[0.0]])) + ed                # v = Fa estimate
            Gx, Gp, Gn = Fa @ L @ S, Fa @ J, Fa @ L @ S
        else:
            Gx, Gp, Gn = K + ed @ L @ S, ed @ J, K + ed @ L @ S
        m = n + 1
        Ba = est.Ba[:, None]
        F = np.block([[A + B @ Gx, B @ Gp], [est.Aa @ L @ S + Ba @ Gx, est.Aa @ J + Ba @ Gp]])
        G = np.block([[B @ Gn, B], [est.Aa @ L @ S + Ba @ Gn, np.zeros((m, 1))]])
    W = scipy.linalg.block_diag(Vnu, [[input_noise ** 2]])
    rho = float(np.max(np.abs(np.linalg.eigvals(F))))
    if rho >= 1.0:
        inf = np.full(n, np.inf)
        return NoiseBudget(ax.name, multiple, level, inf, inf, np.inf, rho)
    X = scipy.linalg.solve_discrete_lyapunov(F, G @ W @ G.T)
    # v = Gx x + Gp p + Gn nu, and the error of the state the MPC solves from, e = x0 - x
    if est is None:
        Cv, Dv = Gx, Gn
        Ce, De = np.zeros((n, n)), np.eye(n)
    else:
        Cv, Dv = np.hstack((Gx, Gp)), Gn
        if est.kind == "kalman":
            Ce = np.hstack((L[:n] @ S - np.eye(n), J[:n]))
            De = L[:n] @ S
        else:
            Ce, De = np.zeros((n, n + m)), np.eye(n)
    var_v = Cv @ X @ Cv.T + Dv @ Vnu @ Dv.T
    var_e = Ce @ X @ Ce.T + De @ Vnu @ De.T
    return NoiseBudget(ax.name, multiple, level, np.sqrt(np.diag(X)[:n]), np.sqrt(np.diag(var_e)),
                       float(np.sqrt(var_v[0, 0])), rho)


def sensor_shares(ax: AxisDesign, sensor_sigma: np.ndarray, multiple: float) -> np.ndarray:
    """(m, n): the share of sensor i's noise in state j's stationary variance, every sensor at
    `multiple` times sensor_sigma (n,) and the estimator at the gain the whole noise holds
    (noise_level). The loop is linear and the sensors' noises independent, so each state's
    variance is the sum of one budget per sensor and its shares sum to 1."""
    sigma = np.asarray(sensor_sigma, dtype=float)
    level = noise_level(ax, multiple)
    total = noise_budget(ax, sigma, multiple, level).state_sigma ** 2
    alone = [noise_budget(ax, np.where(np.arange(len(sigma)) == i, sigma, 0.0), multiple, level).state_sigma ** 2
             for i in range(len(sigma))]
    return np.array(alone) / total
