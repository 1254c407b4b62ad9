"""State and disturbance estimation of one subsystem, as flight code does it: a steady-state Kalman
filter on the subsystem state augmented with a constant input disturbance (or, kind "observer",
today's pole-placement observer of z alone).

Augmented model, xa = [x; d] (n + 1), v the axis input the rotors received:

    xa+ = Aa xa + Ba v,   Aa = [A B; 0 1],  Ba = [B; 0]        (d: a constant input bias)
    y   = Ca xa + noise                                          (Ca = [I 0]: the whole state measured)

Every sample, in filter form:

    update   xa   = xa_prior + L (y - Ca xa_prior)              (the estimate the MPC solves from)
    predict  xa_prior+ = Aa xa + Ba v

Glitch rejection: a measurement whose innovation y - Ca xa_prior exceeds gate_bound (config
gate_sigmas standard deviations of the innovation) in the entry of the axis output (position or
yaw: the absolute measurements a barometer, GPS or compass provides, and glitches in) is used by
neither the estimator nor the MPC (xa = xa_prior, the axis solves from its one-step prediction);
after `reinit_after` rejected samples in a row the next one restarts the state estimate from the
measurement (the disturbance estimate kept), so a real change (a new position fix) is followed and
large noise is never rejected for long. Rates and velocities are not gated: a disturbance that
appears (a rotor bias, a gust) shows first in them, and the filter must learn it.

With the sensor noise of config [sensors] (V, diagonal) and the process noise of [estimator] (W:
white noise on the input channel, Ba Ba' sigma_v^2, plus a random walk of d, sigma_d^2 per sample)
the gain is the stationary Kalman gain, L = Pp Ca' (Ca Pp Ca' + V)^-1 with Pp the stabilizing
solution of the filter DARE (scipy.linalg.solve_discrete_are). Because d is estimated on every
axis, the target (xs, us) removes any constant input bias: a rotor-gain mismatch or a weak rotor
leaves no steady offset in x, y and yaw either, not only in z.

Noise adaptation (axes whose first state is a body rate: x, y, yaw): the filter also holds the
stationary gains for the rate sensor's sigma times 2, 4, .. 2^k (the rate levels) and, on x and y,
for every sensor's sigma times 2, 4, .. 2^k2 with d's random walk times the square root of that
(the noise levels). Each good sample updates two running means of half the squared change of the
innovation, var+ = (1 - forgetting) var + forgetting (e_k - e_k-1)^2 / 2 (white noise counts in
full, a slowly varying model error hardly): the rate's, and the mean over the angle, velocity and
position rows of theirs, each divided by its designed innovation variance. The noise levels come
first: the highest whose predicted (normalized) innovation variance that mean exceeds updates the
estimate, as when every sensor is noisier than designed no single one can stand in for another
(unless the rate's level is more than GYRO_ALONE above it: then the gyro is the noisy one).
Else the highest rate level whose predicted rate innovation variance the rate's mean
exceeds: a noisy gyro is then not followed, the rate comes from the angle and the model. At
power-up the rate estimate starts at rest: the steady-state gains have no initial covariance, the
gyro's noise is unknown before any sample, and a noisy first sample believed whole would,
propagated, be taken up by d before the angles expose it. A start in flight (a handover) believes
the first sample.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.linalg

from .model import wrap_angle
from .observer import disturbance_observer

# A noise level is taken only while the gyro's own level is at most this many above it: a gyro 8x
# (or more) noisier than the angles, velocities and positions is a noisy gyro, which the rate levels
# serve, not a noisy vehicle (measured on the campaigns' flights: rate noise 40x puts the rate level
# at 4-6 with the noise level at 0-2, ten times every sensor puts both at 2-4).
GYRO_ALONE = 2


@dataclass(frozen=True, eq=False)
class Estimator:
    """The estimator of one axis on xa = [x; d]; shapes with n states and m measured outputs."""
    kind: str                  # "kalman": the MPC solves from the estimate; "observer": from the measurement
    Aa: np.ndarray             # (n+1, n+1)
    Ba: np.ndarray             # (n+1,)
    Ca: np.ndarray             # (m, n+1) the measured outputs (rows of [I 0])
    L: np.ndarray              # (n+1, m) filter gain
    posterior_sigma: np.ndarray    # (n+1,) steady-state standard deviation of the estimate's error
    innovation_sigma: np.ndarray   # (m,) steady-state standard deviation of the innovation
    wrap: int = -1             # the state that is an angle compared modulo 2π (yaw), or -1
    gate_bound: np.ndarray | None = None   # (m,) largest plausible innovation per output (inf: not gated)
    reinit_after: int = 1      # rejections in a row after which the next sample restarts the estimate
    bank_L: np.ndarray | None = None            # (k + k2, n+1, m) gains of the rate levels, then of the noise levels; None: no adaptation
    rate_threshold: np.ndarray | None = None    # (k,) rate level j+1's predicted squared rate innovation
    noise_threshold: np.ndarray | None = None   # (k2,) noise level j+1's predicted normalized innovation variance
    noise_weight: np.ndarray | None = None      # (m,) the noise mean's weights: 1 / ((m-1) S_ii), 0 on the rate
    forgetting: float = 0.0    # weight of the newest squared innovation in the running means

    @property
    def n(self) -> int:
        return self.Aa.shape[0] - 1

    def innovation(self, prior: np.ndarray, y: np.ndarray) -> np.ndarray:
        """y - Ca prior (m,), an angle's entry modulo 2π."""
        e = y - self.Ca @ prior
        if self.wrap >= 0:
            rows = self.Ca[:, self.wrap] != 0
            e[rows] = wrap_angle(e[rows])
        return e

    def plausible(self, e: np.ndarray) -> bool:
        """Whether every entry of the innovation e (m,) lies within its gate_bound (no bound: always)."""
        return self.gate_bound is None or bool(np.all(np.abs(e) <= self.gate_bound))

    @property
    def levels(self) -> int:
        """Gain levels beyond the nominal gain, rate and noise levels (0: no adaptation)."""
        return 0 if self.bank_L is None else len(self.bank_L)

    @property
    def rate_levels(self) -> int:
        return 0 if self.rate_threshold is None else len(self.rate_threshold)

    @property
    def noise_levels(self) -> int:
        return self.levels - self.rate_levels

    def start(self, x: np.ndarray, at_rest: bool = False) -> np.ndarray:
        """The first estimate, from a measured state x (n,): d = 0, an angle wrapped; at_rest
        (power-up) and with rate adaptation, the rate (state 0) zero."""
        xa = np.concatenate((x, [0.0]))
        if self.wrap >= 0:
            xa[self.wrap] = wrap_angle(xa[self.wrap])
        if at_rest and self.levels:
            xa[0] = 0.0
        return xa

    def running_means(self) -> np.ndarray:
        """The adaptation's state before any sample (2 + m): the running means [rate, noise] as
        designed (the rate's innovation variance; 1, the noise mean being normalized) and the
        last innovation (0)."""
        return np.concatenate(([self.innovation_sigma[0] ** 2, 1.0], np.zeros(self.Ca.shape[0])))

    def adapt(self, means: np.ndarray, e: np.ndarray) -> int:
        """Fold the innovation e (m,) of a good sample into the running means (in place) and
        return the gain level to update with: a noise level (k + 1 ..) when the noise mean exceeds
        the first noise threshold and the rate level is at most GYRO_ALONE above it, else the rate
        level (0 ..). The means are of half the squared
        change of the innovation: white noise counts in full, a slowly varying model error (a
        mismatched plant, a hard manoeuvre) hardly at all."""
        if not self.levels:
            return 0
        f = self.forgetting
        de = e[0] - means[2]
        means[0] = (1.0 - f) * means[0] + f * 0.5 * de * de
        s = 0.0
        for j in range(len(e)):
            de = e[j] - means[2 + j]
            means[2 + j] = e[j]
            s += self.noise_weight[j] * de * de
        means[1] = (1.0 - f) * means[1] + f * 0.5 * s
        noisy = int(np.count_nonzero(means[1] > self.noise_threshold))
        rate = int(np.count_nonzero(means[0] > self.rate_threshold))
        if noisy and noisy + GYRO_ALONE >= rate:
            return self.rate_levels + noisy
        return rate

    def update(self, prior: np.ndarray, e: np.ndarray, level: int = 0) -> np.ndarray:
        """The estimate xa (n+1,) from the prior and its innovation e = innovation(prior, y) (m,),
        with the gain of `level` (0: the nominal L; then bank_L's). An angle state (wrap) stays in
        (-π, π] (its innovation is taken modulo 2π), so a measured yaw that wraps from +π to -π is
        a small change, not a turn."""
        L = self.L if level == 0 else self.bank_L[level - 1]
        xa = prior + L @ e
        if self.wrap >= 0:
            xa[self.wrap] = wrap_angle(xa[self.wrap])
        return xa

    def predict(self, xa: np.ndarray, v: float) -> np.ndarray:
        """The prior of the next sample from the estimate and the input v the rotors received."""
        return self.Aa @ xa + self.Ba * v


def augment(A: np.ndarray, B: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(Aa, Ba): the model with a constant input disturbance, x+ = A x + B (v + d), d+ = d."""
    n = A.shape[0]
    Aa = np.block([[A, B], [np.zeros((1, n)), np.ones((1, 1))]])
    return Aa, np.concatenate((B[:, 0], [0.0]))


def kalman_filter(A: np.ndarray, B: np.ndarray, sensor_sigma: np.ndarray, input_sigma: float,
                  disturbance_sigma: float) -> Estimator:
    """The steady-state Kalman filter of a subsystem (A (n, n), B (n, 1)) and its input disturbance,
    every state measured with white noise of standard deviation sensor_sigma (n,); process noise:
    input_sigma on the input channel, disturbance_sigma per sample on d (input units)."""
    n = A.shape[0]
    Aa, Ba = augment(A, B)
    Ca = np.hstack((np.eye(n), np.zeros((n, 1))))
    W = np.outer(Ba, Ba) * input_sigma ** 2
    W[n, n] = disturbance_sigma ** 2
    V = np.diag(np.asarray(sensor_sigma, dtype=float) ** 2)
    Pp = scipy.linalg.solve_discrete_are(Aa.T, Ca.T, W, V)
    S = Ca @ Pp @ Ca.T + V
    L = Pp @ Ca.T @ np.linalg.inv(S)
    P = (np.eye(n + 1) - L @ Ca) @ Pp
    return Estimator("kalman", Aa, Ba, Ca, L, np.sqrt(np.diag(P)), np.sqrt(np.diag(S)))


def output_observer(A: np.ndarray, B: np.ndarray, C: np.ndarray, poles, sensor_sigma: float,
                    input_sigma: float, disturbance_sigma: float) -> Estimator:
    """The pole-placement observer of SPEC §3 (the report's: output y = C x, error poles `poles`)
    in filter form: its predictor gain Lp, xa+ = Aa xa + Ba v + Lp (y - Ca xa), is Aa L. The noise
    levels only size its error statistics (a Lyapunov equation), the gain is the poles'."""
    obs = disturbance_observer(A, B, C, poles)
    Ca = obs.Ca[None, :]
    L = np.linalg.solve(obs.Aa, obs.L)[:, None]
    W = np.outer(obs.Ba, obs.Ba) * input_sigma ** 2
    W[-1, -1] = disturbance_sigma ** 2
    V = np.array([[sensor_sigma ** 2]])
    # prior error e+ = (Aa - Aa L Ca) e + w - Aa L noise
    F = obs.Aa - obs.Aa @ L @ Ca
    G = obs.Aa @ L
    Pp = scipy.linalg.solve_discrete_lyapunov(F, W + G @ V @ G.T)
    S = Ca @ Pp @ Ca.T + V
    P = (np.eye(len(obs.Ba)) - L @ Ca) @ Pp @ (np.eye(len(obs.Ba)) - L @ Ca).T + L @ V @ L.T
    return Estimator("observer", obs.Aa, obs.Ba, Ca, L, np.sqrt(np.diag(P)), np.sqrt(np.diag(S)))
