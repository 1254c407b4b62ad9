"""MuJoCo as an independent plant: the same vehicle flown by a physics engine nobody here wrote.

The MJCF is generated from [plant] (mjcf_for) or is the user's own file ([plant] mjcf, with the
actuators of rotors 1..4 named by [plant] mjcf_actuators). The generated one: one free body with the
mass and the inertia of the true body at its origin (codegen.model.body_inertia: [plant]
true_inertia, products of inertia included, else the diagonal inertia), a site per rotor at its
position (codegen.vehicle.rotors: [[plant.rotor]] or the plus-frame shorthand), each rotor a site
actuator whose force k_F,i u acts along body z at the site and whose torque ±k_M,i u acts about
body z (gear = [0, 0, k_F,i, 0, 0, ±k_M,i], + for a cw rotor), so the thrust turns with the body
within a step; with motor_time_constant_s > 0 each actuator is a first-order filter of its command (its
activation is the rotor output). Gravity along -z, RK4, no contacts, no aerodynamics.

The state, in the project's 12-state order [wx wy wz, roll pitch yaw, vx vy vz, px py pz] and then
MuJoCo's activations (data.act, na of them): the free joint's qpos is the body origin's position and
its orientation quaternion (roll, pitch, yaw are the Euler angles of R = Rz Ry Rx, the rigid
model's, yaw unwrapped to within π of the yaw the sample began with); its qvel[0:3] is the origin's
velocity in the world frame and qvel[3:6] the angular velocity in the body frame (the body rates).
In the generated model the origin is the centre of mass; in a user's it is what their file says.

Each control sample sets MuJoCo's state from x, holds the commands (bias added, clipped) in
data.ctrl, and takes Ts / timestep steps (the model's timestep shrunk to divide Ts); the rotor
gains scale the rotor actuators' gear (thrust and moment, after any lag), a gust is a world-frame
force at the centre of mass (data.xfrc_applied), both evaluated at each step's midpoint. Mass and
inertia mismatch make the generated body that of Mismatch.flown (as the Python plants fly it); a
user's file has its body's mass and principal moments scaled. If MuJoCo finds the state
unusable (it would reset the simulation), the state becomes NaN, as a diverging ODE would.
"""
from __future__ import annotations

import math
from contextlib import contextmanager
from pathlib import Path

import mujoco
import numpy as np
from quadmpc.codegen.config import ConfigError, PlantConfig
from quadmpc.codegen.model import body_inertia, euler_angles, rotation, wrap_angle
from quadmpc.codegen.vehicle import rotors
from quadmpc.firmware_sim.loop.disturbances import Mismatch, gust_force, rotor_gain
from quadmpc.firmware_sim.loop.plant import applied_input, check_state, initial_state

TIMESTEP = 1e-3     # s, the generated model's step (largest; shrunk to divide Ts)
# MuJoCo's warnings that mean it reset the simulation (a state or acceleration beyond use)
_RESETS = (mujoco.mjtWarning.mjWARN_BADQPOS, mujoco.mjtWarning.mjWARN_BADQVEL, mujoco.mjtWarning.mjWARN_BADQACC)


@contextmanager
def _quiet():
    """MuJoCo's warnings kept off the console and out of its log file (MUJOCO_LOG.TXT in the current
    folder) while the plant steps: the plant reports an unusable state as NaN itself."""
    previous = mujoco.get_mju_user_warning()
    mujoco.set_mju_user_warning(lambda message: None)
    try:
        yield
    finally:
        mujoco.set_mju_user_warning(previous)


def mjcf_for(p: PlantConfig) -> str:
    """The MJCF text of the vehicle of [plant] p (see the module docstring)."""
    def num(*values) -> str:
        return " ".join(repr(float(v)) for v in values)     # every digit: the model is the config's

    tau = p.motor_time_constant_s
    lag = f' dyntype="filter" dynprm="{num(tau)}"' if tau > 0 else ""
    rs = rotors(p)
    sites = "\n".join(f'      <site name="rotor{i + 1}" pos="{num(*r.position, 0)}"/>' for i, r in enumerate(rs))
    actuators = "\n".join(f'    <general name="{name}" site="rotor{i + 1}" '
                          f'gear="{num(0, 0, r.k_F, 0, 0, r.spin * r.k_M)}"{lag}/>'
                          for i, (name, r) in enumerate(zip(p.mjcf_actuators, rs)))
    J = body_inertia(p)
    # MuJoCo's fullinertia order: Ixx Iyy Izz Ixy Ixz Iyz
    inertia = (f'fullinertia="{num(*np.diag(J), J[0, 1], J[0, 2], J[1, 2])}"' if p.true_inertia
               else f'diaginertia="{num(*p.inertia)}"')
    return f"""<mujoco model="quadmpc">
  <option timestep="{num(TIMESTEP)}" gravity="{num(0, 0, -p.gravity)}" integrator="RK4">
    <flag contact="disable"/>
  </option>
  <worldbody>
    <body name="vehicle">
      <freejoint name="vehicle"/>
      <inertial pos="0 0 0" mass="{num(p.mass)}" {inertia}/>
{sites}
    </body>
  </worldbody>
  <actuator>
{actuators}
  </actuator>
</mujoco>
"""


def load_model(p: PlantConfig) -> mujoco.MjModel:
    """The compiled MuJoCo model of [plant] p: the user's file, or the one generated from p."""
    if p.mjcf:
        # from the path, so that the file's includes and assets resolve beside it
        return mujoco.MjModel.from_xml_path(str(Path(p.mjcf)))
    return mujoco.MjModel.from_xml_string(mjcf_for(p))


def quaternion(angles: np.ndarray) -> np.ndarray:
    """MuJoCo's quaternion (w, x, y, z) (4,) of (roll, pitch, yaw) (3,), rad, of R = Rz Ry Rx."""
    q = np.empty(4)
    mujoco.mju_mat2Quat(q, rotation(*angles, "rigid").ravel())
    return q


def angles_of(q: np.ndarray) -> np.ndarray:
    """(roll, pitch, yaw) (3,), rad, of MuJoCo's quaternion q (4,), by R = Rz Ry Rx."""
    R = np.empty(9)
    mujoco.mju_quat2Mat(R, q)
    return euler_angles(R.reshape(3, 3))


class MujocoPlant:
    """The MuJoCo plant: x_next = step(x, u_cmd, t), the interface of plant.Plant.

    config:       [plant] (mass, inertia, rotors and lag for the generated MJCF; mjcf, mjcf_actuators)
    Ts:           sample time, s (the input hold interval)
    rotor_bias:   added to every rotor command before clipping
    mismatch:     factors on the free body's mass and principal moments and on the rotor gains
    gusts:        Gust events (world-frame forces at the centre of mass)
    rotor_faults: RotorFault events
    """

    def __init__(self, config: PlantConfig, Ts: float, rotor_bias: float = 0.0, mismatch: Mismatch = Mismatch(),
                 gusts=(), rotor_faults=()):
        if not Ts > 0:
            raise ValueError(f"Ts must be > 0, got {Ts!r}")
        if any(config.drag_linear) or any(config.drag_quadratic):
            raise ConfigError("'plant.drag_linear/drag_quadratic' act on the Python plants only; MuJoCo's "
                              "aerodynamics are its MJCF's (fluid forces): set them to zero for the mujoco plant")
        self.config = config
        self.Ts = float(Ts)
        self.rotor_bias = float(rotor_bias)
        self.mismatch = mismatch
        self.gusts = tuple(gusts)
        self.rotor_faults = tuple(rotor_faults)
        # the generated body is the flown one; a user's is scaled below, once its body is known
        m = self.model = load_model(config if config.mjcf else mismatch.flown(config))
        free = np.flatnonzero(m.jnt_type == mujoco.mjtJoint.mjJNT_FREE)
        if len(free) != 1 or m.nq != 7 or m.nv != 6:
            raise ConfigError(f"'plant.mjcf' {config.mjcf or '(generated)'}: the vehicle must be one free body and "
                              f"nothing else moves (found {len(free)} free joints, nq = {m.nq}, nv = {m.nv})")
        self._body = int(m.jnt_bodyid[free[0]])
        self._rotors = []
        for name in config.mjcf_actuators:
            i = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_ACTUATOR, name)
            if i < 0:
                have = [mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_ACTUATOR, k) for k in range(m.nu)]
                raise ConfigError(f"'plant.mjcf_actuators': no actuator {name!r} in "
                                  f"{config.mjcf or 'the generated MJCF'} (it has {have})")
            self._rotors.append(i)
        if config.mjcf:
            m.body_mass[self._body] *= mismatch.mass
            m.body_inertia[self._body] *= np.asarray(mismatch.inertia)
        self.substeps = max(1, math.ceil(self.Ts / m.opt.timestep - 1e-9))
        m.opt.timestep = self.Ts / self.substeps
        self.data = mujoco.MjData(m)
        mujoco.mj_setConst(m, self.data)     # the constants of the scaled body
        self._gear = m.actuator_gear[self._rotors].copy()
        self._set_gain(np.asarray(mismatch.rotor_gain, dtype=float))
        self.state_size = 12 + m.na

    def applied_input(self, u_cmd: np.ndarray) -> np.ndarray:
        """Rotor input the motors are commanded (4,): clip(u_cmd + rotor_bias, u_min, u_max)."""
        return applied_input(self.config, u_cmd, self.rotor_bias)

    def initial_state(self, x0: np.ndarray) -> np.ndarray:
        """The plant state (state_size,) at the vehicle state x0 (12,), every activation at hover."""
        return initial_state(self.config, x0, self.model.na)

    def _set_gain(self, gain: np.ndarray) -> None:
        self.model.actuator_gear[self._rotors] = self._gear * gain[:, None]

    def step(self, x: np.ndarray, u_cmd: np.ndarray, t: float = 0.0) -> np.ndarray:
        """State one sample later (state_size,), from state x (state_size,) at time t (s) and rotor
        commands u_cmd (4,)."""
        x = check_state(x, self.state_size)
        m, d = self.model, self.data
        d.qpos[0:3] = x[9:12]
        d.qpos[3:7] = quaternion(x[3:6])
        d.qvel[0:3] = x[6:9]
        d.qvel[3:6] = x[0:3]
        d.act[:] = x[12:]
        d.ctrl[:] = 0.0
        d.ctrl[self._rotors] = self.applied_input(u_cmd)
        d.time = t
        for w in _RESETS:
            d.warning[w].number = 0
        with _quiet():
            if not (self.gusts or self.rotor_faults):
                mujoco.mj_step(m, d, self.substeps)
            else:
                dt = m.opt.timestep
                for i in range(self.substeps):
                    t_mid = t + (i + 0.5) * dt
                    self._set_gain(rotor_gain(self.mismatch, self.rotor_faults, t_mid))
                    d.xfrc_applied[self._body, 0:3] = gust_force(self.gusts, t_mid)
                    mujoco.mj_step(m, d)
                self._set_gain(np.asarray(self.mismatch.rotor_gain, dtype=float))
        if any(d.warning[w].number for w in _RESETS):
            return np.full(self.state_size, np.nan)
        angles = angles_of(d.qpos[3:7])
        angles[2] = x[5] + wrap_angle(angles[2] - x[5])      # yaw unwrapped: the turn since the sample began
        return np.concatenate((d.qvel[3:6], angles, d.qvel[0:3], d.qpos[0:3], d.act))
