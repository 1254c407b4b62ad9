"""What makes the flown plant differ from the design model: parameter mismatch, input delay, gusts
and rotor faults (the scenario's [mismatch], [[gust]] and [[rotor_fault]] tables).

The Python plants (quadmpc.firmware_sim.loop.plant) evaluate gusts and rotor faults once per RK4
substep, at the substep's midpoint, the MuJoCo plant once per step of its own, at its midpoint, so
an event that starts on a control sample acts from that sample on in every plant.
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np
from quadmpc.codegen.config import PlantConfig


@dataclass(frozen=True)
class Mismatch:
    """The flown plant as factors on the design's plant parameters; all ones (and no delay) is the
    design model itself."""
    mass: float = 1.0                           # factor on the mass
    inertia: tuple = (1.0, 1.0, 1.0)            # factors on Ixx, Iyy, Izz (a true_inertia's products: on
                                                # their square roots, Ixy by sqrt(f_x f_y), ...)
    rotor_gain: tuple = (1.0, 1.0, 1.0, 1.0)    # factor on each rotor's thrust and moment
    delay_steps: int = 0                        # the command of t_k reaches the rotors at t_{k+delay_steps}
    inertia_products: tuple = (0.0, 0.0, 0.0)   # Ixy, Ixz, Iyz added to the flown body, as shares of
                                                # sqrt(Ixx Iyy), sqrt(Ixx Izz), sqrt(Iyy Izz) (a battery off centre)

    def flown(self, p: PlantConfig) -> PlantConfig:
        """The plant parameters actually flown: mass and inertia scaled (rotor gains act on the input);
        a true_inertia J becomes S J S, S = diag(sqrt(factors)), which stays positive definite; products
        of inertia add their shares (below 0.5 each, so the body stays positive definite)."""
        s = np.sqrt(np.array(self.inertia, dtype=float))
        inertia = tuple(i * f for i, f in zip(p.inertia, self.inertia))
        J = np.array(p.true_inertia) * np.outer(s, s) if p.true_inertia else np.diag(inertia)
        if any(self.inertia_products):
            root = np.sqrt(np.diag(J))
            for (i, j), share in zip(((0, 1), (0, 2), (1, 2)), self.inertia_products):
                J[i, j] = J[j, i] = J[i, j] + share * root[i] * root[j]
        true = tuple(map(tuple, J.tolist())) if p.true_inertia or any(self.inertia_products) else ()
        return dataclasses.replace(p, mass=p.mass * self.mass, true_inertia=true, inertia=inertia)


@dataclass(frozen=True)
class Gust:
    """A force on the body in the world frame, N (3,), held over [t_s, t_s + duration_s)."""
    t_s: float
    duration_s: float
    force: tuple

    def active(self, t: float) -> bool:
        return self.t_s <= t < self.t_s + self.duration_s


@dataclass(frozen=True)
class RotorFault:
    """From t_s on, rotor `rotor` (1..4) gives `efficiency` of its thrust and moment."""
    t_s: float
    rotor: int
    efficiency: float


def gust_force(gusts, t: float) -> np.ndarray:
    """Sum of the gust forces active at time t (s), world frame, N (3,)."""
    force = np.zeros(3)
    for g in gusts:
        if g.active(t):
            force += g.force
    return force


def rotor_gain(mismatch: Mismatch, faults, t: float) -> np.ndarray:
    """Factor on each rotor's thrust and moment at time t (s), (4,): the mismatch gain times the
    efficiency of every fault that has started."""
    gain = np.array(mismatch.rotor_gain, dtype=float)
    for f in faults:
        if t >= f.t_s:
            gain[f.rotor - 1] *= f.efficiency
    return gain
