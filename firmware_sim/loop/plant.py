"""The flown plant of SPEC §1, sampled with a zero-order hold: the Python models and the factory.

Between two control samples the rotor commands are held constant and the vehicle's ODE
(`codegen.model.dynamics_numpy` of [plant] model, "seed" or "rigid") is integrated with fixed-step
RK4 (SPEC §1 asks for >= 20 substeps). The plant, not the controller, adds the rotor bias of the
disturbance scenarios and clips every rotor to its limits, in that order.

The flown plant may differ from the design's: its body's inertia is [plant] true_inertia where given
(codegen.model.body_inertia), each rotor's thrust acts at its position ([[plant.rotor]], G), and
(quadmpc.firmware_sim.loop.disturbances) mass and inertia are scaled by the mismatch factors, each rotor's thrust and moment scaled by its gain (mismatch
times the efficiency of its faults), and the gusts' world-frame force added. Gains and gusts are
evaluated at each substep's midpoint time. And what the design leaves out ([plant]):

- motor lag (motor_time_constant_s = tau > 0): each rotor's output m follows its clipped command u
  as m' = (u - m) / tau. Under the held command that is m(s) = u + (m0 - u) e^(-s/tau), which the
  plant evaluates exactly at every RK4 stage; the four outputs are states 12..15 of the plant state.
  With tau = 0 the rotors give their command at once and the plant state is the 12-state.
- drag (drag_linear c1, drag_quadratic c2): a force -(c1 v_b + c2 |v_b| v_b) per axis in the body
  frame (v_b = R^T v, the air at rest), as a real airframe's drag acts along its own axes, turned to
  the world frame by R.

A plant is anything with Ts, state_size, initial_state(x0) and step(x, u_cmd, t); make_plant builds
the one [plant] model names (MuJoCo's is quadmpc.firmware_sim.loop.mujoco_plant).
"""
from __future__ import annotations

import numpy as np
from quadmpc.codegen.config import PlantConfig
from quadmpc.codegen.model import VEHICLE_MODELS, dynamics_numpy, hover_input, rotation
from quadmpc.firmware_sim.loop.disturbances import Mismatch, gust_force, rotor_gain


def applied_input(config: PlantConfig, u_cmd: np.ndarray, rotor_bias: float) -> np.ndarray:
    """Rotor input the motors are commanded (4,): clip(u_cmd + rotor_bias, u_min, u_max)."""
    u = np.asarray(u_cmd, dtype=float) + rotor_bias
    return np.clip(u, config.u_min, config.u_max)


def initial_state(config: PlantConfig, x0: np.ndarray, extra: int) -> np.ndarray:
    """A plant's state (12 + extra,) at the vehicle state x0 (12,): its `extra` rotor states (motor
    outputs, 0 or one per rotor) at the hover commands, as a vehicle hovering before the run has them."""
    x0 = np.asarray(x0, dtype=float)
    if x0.shape != (12,):
        raise ValueError(f"x0 must be the 12-state, got shape {x0.shape}")
    if extra not in (0, 4):
        raise ValueError(f"a plant carries no rotor states or one per rotor (4), not {extra}")
    return np.concatenate((x0, hover_input(config)[:extra]))


def check_state(x: np.ndarray, size: int) -> np.ndarray:
    """x as a float array of shape (size,), else ValueError (a lagged plant carries its rotors)."""
    x = np.array(x, dtype=float)
    if x.shape != (size,):
        raise ValueError(f"the plant state has {size} entries (12 + the rotors' lag states), got shape {x.shape}")
    return x


class Plant:
    """Sampled nonlinear Python plant (seed or rigid body): x_next = step(x, u_cmd, t).

    config:       the plant parameters ([plant]: mass, inertia, mixing, rotor limits, model, lag, drag)
    Ts:           sample time, s (the input hold interval)
    rotor_bias:   added to every rotor command before clipping (dimensionless command units)
    substeps:     RK4 steps per sample
    mismatch:     factors on mass, inertia and rotor gains (its delay_steps is the runner's job)
    gusts:        Gust events (world-frame forces)
    rotor_faults: RotorFault events
    """

    def __init__(self, config: PlantConfig, Ts: float, rotor_bias: float = 0.0, substeps: int = 20,
                 mismatch: Mismatch = Mismatch(), gusts=(), rotor_faults=()):
        if config.model not in VEHICLE_MODELS:
            raise ValueError(f"Plant flies the models {', '.join(VEHICLE_MODELS)}, not {config.model!r} "
                             "(make_plant builds every plant)")
        if not Ts > 0:
            raise ValueError(f"Ts must be > 0, got {Ts!r}")
        if int(substeps) != substeps or substeps < 1:
            raise ValueError(f"substeps must be a positive integer, got {substeps!r}")
        self.config = config
        self.Ts = float(Ts)
        self.rotor_bias = float(rotor_bias)
        self.substeps = int(substeps)
        self.mismatch = mismatch
        self.gusts = tuple(gusts)
        self.rotor_faults = tuple(rotor_faults)
        self.flown = mismatch.flown(config)
        self._f = dynamics_numpy(self.flown, config.model)
        self._h = self.Ts / self.substeps
        self._drag = (np.array(config.drag_linear), np.array(config.drag_quadratic))
        self._has_drag = any(config.drag_linear) or any(config.drag_quadratic)
        tau = config.motor_time_constant_s
        self.state_size = 12 + (4 if tau > 0 else 0)
        # e^(-s/tau) at every half substep s = j h / 2 of a sample: the lagged rotors at each RK4 stage
        self._decay = np.exp(-0.5 * self._h * np.arange(2 * self.substeps + 1) / tau) if tau > 0 else None

    def applied_input(self, u_cmd: np.ndarray) -> np.ndarray:
        """Rotor input the motors are commanded (4,): clip(u_cmd + rotor_bias, u_min, u_max)."""
        return applied_input(self.config, u_cmd, self.rotor_bias)

    def initial_state(self, x0: np.ndarray) -> np.ndarray:
        """The plant state (state_size,) at the vehicle state x0 (12,), any lagged rotors at hover."""
        return initial_state(self.config, x0, self.state_size - 12)

    def step(self, x: np.ndarray, u_cmd: np.ndarray, t: float = 0.0) -> np.ndarray:
        """State one sample later (state_size,), from state x (state_size,) at time t (s) and rotor
        commands u_cmd (4,)."""
        u = self.applied_input(u_cmd)
        x = check_state(x, self.state_size)
        body, rotors = x[:12], x[12:]
        h, decay = self._h, self._decay
        static = not (self.gusts or self.rotor_faults)
        gain, accel = np.asarray(self.mismatch.rotor_gain), None
        if static and decay is None:
            u_flown = u * gain
            for _ in range(self.substeps):
                body = self._rk4(body, (u_flown,) * 3, None)
            return body
        for i in range(self.substeps):
            if not static:
                t_mid = t + (i + 0.5) * h
                gain = rotor_gain(self.mismatch, self.rotor_faults, t_mid)
                accel = np.zeros(12)
                accel[6:9] = gust_force(self.gusts, t_mid) / self.flown.mass
            if decay is None:
                stages = (u * gain,) * 3
            else:
                stages = tuple(gain * (u + (rotors - u) * decay[2 * i + j]) for j in range(3))
            body = self._rk4(body, stages, accel)
        if decay is None:
            return body
        return np.concatenate((body, u + (rotors - u) * decay[-1]))

    def _derivative(self, x: np.ndarray, u: np.ndarray, accel: np.ndarray | None) -> np.ndarray:
        """xdot (12,) of the vehicle at x (12,) with rotor outputs u (4,), plus drag and accel (12,)
        (None for none)."""
        xdot = self._f(x, u)
        if self._has_drag:
            R = rotation(x[3], x[4], x[5], self.config.model)
            v_body = R.T @ x[6:9]
            linear, quadratic = self._drag
            xdot[6:9] -= R @ (linear * v_body + quadratic * np.abs(v_body) * v_body) / self.flown.mass
        if accel is not None:
            xdot += accel
        return xdot

    def _rk4(self, x: np.ndarray, u: tuple, accel: np.ndarray | None) -> np.ndarray:
        """One RK4 substep of xdot = f(x, u(s)) + accel from x (12,): u the rotor outputs (4,) at the
        substep's start, middle and end; accel (12,) held, None for none."""
        h, f = self._h, self._derivative
        k1 = f(x, u[0], accel)
        k2 = f(x + 0.5 * h * k1, u[1], accel)
        k3 = f(x + 0.5 * h * k2, u[1], accel)
        k4 = f(x + h * k3, u[2], accel)
        return x + h / 6.0 * (k1 + 2.0 * (k2 + k3) + k4)


def make_plant(config: PlantConfig, Ts: float, rotor_bias: float = 0.0, mismatch: Mismatch = Mismatch(),
               gusts=(), rotor_faults=()):
    """The plant config.model names ("seed", "rigid": Plant; "mujoco": MujocoPlant), with the
    scenario's bias, mismatch, gusts and rotor faults, sampled at Ts (s)."""
    if config.model == "mujoco":
        # imported here: MuJoCo loads only when a run flies it
        from quadmpc.firmware_sim.loop.mujoco_plant import MujocoPlant
        return MujocoPlant(config, Ts, rotor_bias, mismatch, gusts, rotor_faults)
    return Plant(config, Ts, rotor_bias, mismatch=mismatch, gusts=gusts, rotor_faults=rotor_faults)
