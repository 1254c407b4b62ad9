"""Design configuration: one TOML file of defaults (configs/default.toml), user overrides on top.

A user file names only what it changes. Every key is checked against the defaults; a bad value
raises ConfigError naming the key and what is allowed.
"""
from __future__ import annotations

import copy
import hashlib
import json
import math
import tomllib
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .resources import CONFIGS, resolve
from .vehicle import MAX_CONDITION, SPINS, Rotor, condition, hover_input, mixing_matrix

AXES = ("x", "y", "z", "yaw")
AXIS_STATES = {"x": 4, "y": 4, "z": 2, "yaw": 2}
DEFAULT_CONFIG = CONFIGS / "default.toml"


class ConfigError(ValueError):
    """A configuration value is missing, unknown or out of range; the message names the key."""


# The plants the loop can fly (config [plant] model): SPEC §1's seed model, the rigid body, MuJoCo.
PLANT_MODELS = ("seed", "rigid", "mujoco")
# [design] xy_frame: the x and y MPCs see world-frame positions and velocities, or the heading
# frame's (rotated by -yaw), where SPEC §2's x/y subsystems are exact for a rigid body
XY_FRAMES = ("world", "heading")


@dataclass(frozen=True)
class PlantConfig:
    mass: float          # kg
    gravity: float       # m/s^2
    inertia: tuple       # (Ixx, Iyy, Izz), kg m^2, the design's (principal axes along the body's)
    k_F: float | None    # N per unit rotor command  \ the plus-frame shorthand (codegen.vehicle.plus_frame);
    k_M: float | None    # N m per unit rotor command | None when the vehicle is its rotor tables
    arm: float | None    # m                          /
    u_min: float         # rotor command limits
    u_max: float
    rotors: tuple        # codegen.vehicle.Rotor per [[plant.rotor]] table, in u[] order; (): the shorthand
    # The flown plant only (the design's model is SPEC §1's; see firmware_sim/loop/plant.py):
    true_inertia: tuple          # (3, 3) rows, kg m^2, the body the plants fly; (): diag(inertia)
    model: str                   # PLANT_MODELS
    motor_time_constant_s: float # first-order rotor lag, s; 0: none
    drag_linear: tuple           # (x, y, z) in the body frame, N per m/s
    drag_quadratic: tuple        # (x, y, z) in the body frame, N per (m/s)^2
    mjcf: str                    # mujoco: the user's MJCF file; "": generated from this config
    mjcf_actuators: tuple        # mujoco: the names of rotor 1..4's actuators


@dataclass(frozen=True)
class AxisConfig:
    name: str
    N: int               # number of inputs u_0..u_{N-1}
    max_iter: int        # ADMM iteration cap per control step
    reference_rate: float  # m/s or rad/s the governed reference may move at; inf = no governor
    Q: tuple             # (n, n) state weight, row tuples
    R: float             # input weight
    state_min: tuple     # (n,) box on x_1..x_N, -inf for none
    state_max: tuple
    input_lo: float      # handout box of the subsystem input v
    input_hi: float
    d_share: float       # the disturbance room as a share of the axis input box, min(-lo, hi)
    d_max: float | None  # or as abs(input disturbance), input units; None: from d_share

    @property
    def Q_matrix(self) -> np.ndarray:
        return np.array(self.Q, dtype=float)


@dataclass(frozen=True)
class ObserverConfig:
    poles: tuple         # poles of the augmented z observer error dynamics (estimator kind "observer")


@dataclass(frozen=True)
class SensorsConfig:
    """Standard deviation of the measured state's white noise per group (config [sensors])."""
    rate: float          # rad/s (wx wy wz)
    angle: float         # rad (roll pitch yaw)
    velocity: float      # m/s
    position: float      # m

    def sigma(self, state: str) -> float:
        """The noise level of a state by its name (codegen.model.STATE_NAMES)."""
        if state in ("roll", "pitch", "yaw"):
            return self.angle
        return {"w": self.rate, "v": self.velocity, "p": self.position}[state[0]]


@dataclass(frozen=True)
class EstimatorConfig:
    """The per-axis estimator (config [estimator], see codegen.estimator)."""
    kind: str                    # "kalman" (every axis, MPC from the estimate) or "observer" (z only)
    input_sigma: float           # process noise on each axis input (input units)
    disturbance_sigma: float     # random walk of the input disturbance per sample (input units)
    angle_margin_sigmas: float   # QP angle bounds tightened by this many sigma of the angle estimate
    gate_sigmas: float           # a measurement whose innovation exceeds this many sigma is rejected
    reinit_after: int            # after this many rejections in a row, restart from the measurement
    rate_levels: int             # gains for the rate noise at 2, 4, .. 2^rate_levels x [sensors] rate; 0: off
    rate_forgetting: float       # weight of the newest squared innovation in its running mean
    noise_levels: int            # x/y: gains for every sensor at 2, 4, .. 2^noise_levels x [sensors]; 0: off


@dataclass(frozen=True)
class OsqpConfig:
    rho: float
    sigma: float
    alpha: float
    eps_abs: float
    eps_rel: float
    check_termination: int
    check_dualgap: bool          # OSQP 1.x: a solve also needs the duality gap within the tolerance
    scaling: int
    angle_margin: float  # rad, tightening of angle bounds inside the QP


QP_SOLVERS = ("osqp", "active_set")
REALS = ("float", "double")


@dataclass(frozen=True)
class ActiveSetTolerances:
    """Tolerances of the dual active-set solver in one real type (config [active_set.float] or
    [active_set.double]); constraint rows are scaled to unit norm, so all three are relative."""
    primal: float        # largest violation of a constraint at which a plan counts as primal feasible
    final: float         # the same in the final check: a row near its bound, on the unit rows to twice
                         # the working precision (the data's two parts)
    dual: float          # a multiplier of the wrong sign by at most this counts as zero
    pivot: float         # a new working-set pivot below this: the constraint is (nearly) dependent


@dataclass(frozen=True)
class ActiveSetConfig:
    """The dual active-set QP solver (config [active_set]; used when [qp] solver = "active_set")."""
    max_iter: dict       # axis -> iteration cap per control step (working-set changes + 1)
    tolerances: dict     # "float" / "double" -> ActiveSetTolerances


@dataclass(frozen=True)
class SoftConfig:
    """Soft state constraints of the linear MPCs (config [soft_constraints])."""
    enabled: bool
    l1_weight: float     # exact L1 penalty per unit of violation (MPC cost units per rad)
    l2_weight: float     # quadratic penalty per unit of violation squared

    @property
    def weights(self) -> tuple | None:
        """(l1, l2) for codegen.mpc_qp.build_qp, or None for hard constraints."""
        return (self.l1_weight, self.l2_weight) if self.enabled else None


@dataclass(frozen=True)
class LimitsConfig:
    max_abs_position: float
    max_abs_velocity: float
    max_abs_angle: float
    max_abs_rate: float
    max_abs_yaw: float
    fallback_max_error: float


@dataclass(frozen=True)
class NmpcConfig:
    N: int
    h: float                 # s, RK4 step (config "Ts" resolved to the sample time)
    Q: float
    R: float
    solver: str
    model: str                   # the prediction model: "seed" (SPEC §1's) or "rigid" (codegen.model)
    soft_angle_weight: float
    soft_angle_limit: float
    max_position_error: float
    qp_rho: float
    qp_alpha: float
    qp_tol: float
    qp_tol_rel: float
    qp_max_iter: int
    qp_rho_check: int
    qp_rho_updates: int
    qp_rho_ratio: float          # rho is updated when primal/dual residual balance is off by this
    qp_rho_min: float            # range of the adapted rho
    qp_rho_max: float
    qp_angle_rho_scale: float    # penalty of the soft-angle split, relative to rho
    handback_after: int          # flight controller: NMPC solves in a row before it takes control back
    sqp_tol: float
    sqp_max_iter: int
    ipopt_tol: float
    ipopt_max_iter: int


@dataclass(frozen=True)
class NmpcEkfConfig:
    """The rti NMPC's extended Kalman filter (config [nmpc] estimator = "ekf", [nmpc.ekf]; see
    templates/nmpc/ekf.c.j2)."""
    rate_sigma: float            # measurement noise sigma, rad/s
    angle_sigma: float           # rad
    velocity_sigma: float        # m/s
    position_sigma: float        # m
    input_sigma: float           # process noise on each rotor command over a sample (command units)
    disturbance_sigma: float     # random walk of each rotor's input disturbance per sample
    initial_disturbance_sigma: float  # of each rotor's disturbance at a (re)start
    gate_sigmas: float           # a measurement whose innovation exceeds this many sigma is rejected
    reinit_after: int            # steps in a row with most measurements rejected before a restart
    noise_forgetting: float      # noise adaptation: forgetting of its running mean per sample
    max_noise_scale: float       # the largest factor on the angle, velocity and position variances

    @property
    def measurement_sigmas(self) -> tuple:
        """(12,) in the state order [w, angles, v, p]."""
        return (self.rate_sigma,) * 3 + (self.angle_sigma,) * 3 + (self.velocity_sigma,) * 3 + (self.position_sigma,) * 3


NMPC_ESTIMATORS = ("none", "ekf")


@dataclass(frozen=True)
class TargetConfig:
    """The flight controller the C must fit (config [target])."""
    cpu_hz: float            # core clock
    control_rate_hz: float   # the rate the MPC must be able to run at
    budget_share: float      # share of the control period one step may take
    ram_bytes: int           # RAM the controller may take (.data + .bss + stack)

    @property
    def budget_instructions(self) -> float:
        """Instructions one step may take at one instruction per cycle."""
        return self.cpu_hz / self.control_rate_hz * self.budget_share


@dataclass(frozen=True)
class DegradedConfig:
    """Degraded sensing (config [degraded]): the x/y QPs' roll/pitch bound while the axis filter
    holds a noise level (every sensor noisier than designed)."""
    noise_level: int         # from this noise level of the x/y estimator on (0: off)
    max_abs_angle: float     # rad, the angle bound of the QP then (tightened like the nominal one)
    hold_level: int          # once entered, kept while the noise level is at least this (<= noise_level)


@dataclass(frozen=True)
class Config:
    plant: PlantConfig
    Ts: float
    input_box: str
    round_digits: int
    delay_steps: int     # samples between computing a command and the rotors receiving it (0 or 1)
    xy_frame: str        # the frame the x and y MPCs work in: "world" or "heading" (XY_FRAMES)
    axes: dict           # axis name -> AxisConfig, in AXES order
    observer: ObserverConfig
    sensors: SensorsConfig
    estimator: EstimatorConfig
    osqp: OsqpConfig
    soft: SoftConfig
    degraded: DegradedConfig
    qp_solver: str       # the axis QP solver of the linear MPCs: "osqp" or "active_set"
    active_set: ActiveSetConfig
    limits: LimitsConfig
    nmpc: NmpcConfig
    nmpc_ekf: NmpcEkfConfig | None   # [nmpc] estimator = "ekf": its settings; "none": None
    target: TargetConfig
    effective: dict      # the merged TOML tree, for --show and the hash

    @property
    def hash(self) -> str:
        """SHA-256 of the effective config (canonical JSON), first 16 hex digits. With the NMPC's
        estimator off its keys generate nothing, so they are left out: such a config keeps the hash
        (and the pinned generated trees) it had before the option existed."""
        tree = self.effective
        if self.nmpc_ekf is None:
            tree = copy.deepcopy(tree)
            for key in ("estimator", "ekf"):
                tree["nmpc"].pop(key)
        text = json.dumps(tree, sort_keys=True, separators=(",", ":"), default=str)
        return hashlib.sha256(text.encode()).hexdigest()[:16]


SHORTHAND = ("k_F", "k_M", "arm")     # [plant]'s plus-frame shorthand of the rotors
ROOM = ("d_share", "d_max")            # an axis' disturbance room, either way


def _merge_user(base: dict, over: dict) -> dict:
    """_merge of a user tree: a vehicle is its [[plant.rotor]] tables or the plus-frame shorthand,
    never both. Rotor tables drop the defaults' shorthand from the tree, so the effective config
    shows the vehicle as given (and --show round-trips)."""
    plant = over.get("plant")
    if isinstance(plant, dict):
        named = [k for k in SHORTHAND if k in plant]
        if plant.get("rotor"):
            if named:
                raise ConfigError(f"'plant.rotor' tables and the plus-frame shorthand "
                                  f"{', '.join(f'plant.{k}' for k in named)} are both given: give one")
            base = copy.deepcopy(base)
            for k in SHORTHAND:
                base["plant"].pop(k, None)
        elif named and "k_F" not in base["plant"]:
            raise ConfigError(f"'plant.{named[0]}' is the plus-frame shorthand, and this vehicle is its "
                              "'plant.rotor' tables: change those")
    axes = over.get("axes")
    for name, axis in (axes.items() if isinstance(axes, dict) else ()):
        given = [k for k in ROOM if isinstance(axis, dict) and k in axis]
        if len(given) == 2:
            raise ConfigError(f"'axes.{name}.d_share' and 'axes.{name}.d_max' are both given: give one")
        if given and isinstance(base.get("axes", {}).get(name), dict):
            # the one given replaces the other, so the effective config shows the room as given
            base = copy.deepcopy(base)
            other = ROOM[1 - ROOM.index(given[0])]
            base["axes"][name].pop(other, None)
            base["axes"][name].setdefault(given[0], axis[given[0]])
    return _merge(base, over, "")


def _merge(base: dict, over: dict, path: str) -> dict:
    out = copy.deepcopy(base)
    for key, value in over.items():
        name = f"{path}.{key}" if path else key
        if key not in base:
            allowed = ", ".join(sorted(base))
            raise ConfigError(f"unknown key '{name}'; allowed here: {allowed}")
        if isinstance(base[key], dict):
            if not isinstance(value, dict):
                raise ConfigError(f"'{name}' must be a table")
            out[key] = _merge(base[key], value, name)
        else:
            out[key] = value
    return out


def _number(tree: dict, key: str, path: str, lo=-math.inf, hi=math.inf, lo_open=False,
            integer=False) -> float:
    name = f"{path}.{key}"
    value = tree[key]
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ConfigError(f"'{name}' must be a number, got {value!r}")
    if integer and int(value) != value:
        raise ConfigError(f"'{name}' must be an integer, got {value!r}")
    bad_lo = value <= lo if lo_open else value < lo
    if math.isnan(value) or bad_lo or value > hi:
        left = "(" if lo_open else "["
        raise ConfigError(f"'{name}' = {value!r} is outside the allowed range {left}{lo}, {hi}]")
    return int(value) if integer else float(value)


def _flag(tree: dict, key: str, path: str) -> bool:
    if not isinstance(tree[key], bool):
        raise ConfigError(f"'{path}.{key}' must be true or false, got {tree[key]!r}")
    return tree[key]


def _vector(tree: dict, key: str, path: str, n: int) -> tuple:
    name = f"{path}.{key}"
    value = tree[key]
    if not isinstance(value, list) or len(value) != n or not all(
            isinstance(v, (int, float)) and not isinstance(v, bool) for v in value):
        raise ConfigError(f"'{name}' must be a list of {n} numbers, got {value!r}")
    return tuple(float(v) for v in value)


def _axis(name: str, tree: dict) -> AxisConfig:
    path = f"axes.{name}"
    n = AXIS_STATES[name]
    N = _number(tree, "N", path, lo=1, hi=500, integer=True)
    max_iter = _number(tree, "max_iter", path, lo=1, hi=100000, integer=True)
    reference_rate = _number(tree, "reference_rate", path, lo=0.0, lo_open=True)
    q = tree["Q"]
    if isinstance(q, list) and q and all(isinstance(r, list) for r in q):
        Q = np.array(q, dtype=float)
        if Q.shape != (n, n):
            raise ConfigError(f"'{path}.Q' must be {n} numbers (diagonal) or {n}x{n}, got shape {Q.shape}")
    else:
        Q = np.diag(_vector(tree, "Q", path, n))
    if not np.all(np.isfinite(Q)) or not np.allclose(Q, Q.T):
        raise ConfigError(f"'{path}.Q' must be finite and symmetric")
    if np.linalg.eigvalsh(Q).min() < -1e-12:
        raise ConfigError(f"'{path}.Q' must be positive semidefinite (smallest eigenvalue "
                          f"{np.linalg.eigvalsh(Q).min():.3g} < 0)")
    R = _number(tree, "R", path, lo=0.0, lo_open=True)
    state_min = _vector(tree, "state_min", path, n)
    state_max = _vector(tree, "state_max", path, n)
    for i, (lo, hi) in enumerate(zip(state_min, state_max)):
        if not lo < 0.0 < hi:
            raise ConfigError(f"'{path}.state_min/state_max'[{i}] = [{lo}, {hi}] must contain hover "
                              "(0) strictly inside")
    lo = _number(tree, "input_lo", path)
    hi = _number(tree, "input_hi", path)
    if not lo < 0.0 < hi:
        raise ConfigError(f"'{path}.input_lo/input_hi' = [{lo}, {hi}] must contain hover (0) "
                          "strictly inside")
    # the disturbance room: d_max in input units, or d_share of the box (the design checks either
    # against the box it uses, the LP box being known only there)
    d_max = _number(tree, "d_max", path, lo=0.0) if "d_max" in tree else None
    d_share = _number(tree, "d_share", path, lo=0.0, hi=1.0) if d_max is None else math.nan
    if d_share == 1.0:
        raise ConfigError(f"'{path}.d_share' = 1.0 leaves no input to steer with: allowed [0, 1)")
    return AxisConfig(name, N, max_iter, reference_rate, tuple(map(tuple, Q.tolist())), R, state_min, state_max,
                      lo, hi, d_share, d_max)


def _active_set(tree: dict) -> ActiveSetConfig:
    caps = tree["max_iter"]
    max_iter = {a: _number(caps, a, "active_set.max_iter", lo=1, hi=10000, integer=True) for a in AXES}
    tolerances = {}
    for real in REALS:
        t = tree[real]
        path = f"active_set.{real}"
        tolerances[real] = ActiveSetTolerances(**{k: _number(t, k, path, lo=0.0, hi=1e-2, lo_open=True)
                                                  for k in ("primal", "final", "dual", "pivot")})
    return ActiveSetConfig(max_iter, tolerances)


def _flown_plant(p: dict) -> dict:
    """The [plant] keys of the flown plant only (PlantConfig's model .. mjcf_actuators), checked."""
    if p["model"] not in PLANT_MODELS:
        raise ConfigError(f"'plant.model' = {p['model']!r}; allowed: {', '.join(map(repr, PLANT_MODELS))}")
    drag = {}
    for key in ("drag_linear", "drag_quadratic"):
        drag[key] = _vector(p, key, "plant", 3)
        if not all(0.0 <= c < math.inf for c in drag[key]):
            raise ConfigError(f"'plant.{key}' = {list(drag[key])!r}: each entry must be finite and >= 0")
    mjcf = p["mjcf"]
    if not isinstance(mjcf, str) or (mjcf and not Path(mjcf).is_file()):
        raise ConfigError(f"'plant.mjcf' = {mjcf!r} must be \"\" (generated from [plant]) or an MJCF file")
    names = p["mjcf_actuators"]
    if (not isinstance(names, list) or len(names) != 4 or not all(isinstance(n, str) and n for n in names)
            or len(set(names)) != 4):
        raise ConfigError(f"'plant.mjcf_actuators' must be 4 distinct actuator names (rotors 1..4), got {names!r}")
    return dict(model=p["model"], motor_time_constant_s=_number(p, "motor_time_constant_s", "plant", lo=0.0, hi=1.0),
                **drag, mjcf=mjcf, mjcf_actuators=tuple(names))


def _rotor_tables(tables) -> tuple:
    """The vehicle's Rotors of [[plant.rotor]] (a list of tables), each checked."""
    if not isinstance(tables, list) or len(tables) != 4 or not all(isinstance(t, dict) for t in tables):
        count = len(tables) if isinstance(tables, list) else tables
        raise ConfigError(f"'plant.rotor' must be 4 [[plant.rotor]] tables (one per rotor, in the order of "
                          f"the C's u[]), got {count!r}")
    out = []
    for i, t in enumerate(tables):
        path = f"plant.rotor[{i}]"
        keys = {"position", "direction", "k_F", "k_M"}
        if set(t) != keys:
            raise ConfigError(f"'{path}' must have exactly the keys {', '.join(sorted(keys))}; got "
                              f"{', '.join(sorted(t))}")
        if t["direction"] not in SPINS:
            raise ConfigError(f"'{path}.direction' = {t['direction']!r}; allowed: 'cw', 'ccw' (seen from above)")
        position = _vector(t, "position", path, 2)
        if not all(math.isfinite(c) for c in position):
            raise ConfigError(f"'{path}.position' = {list(position)!r} must be finite")
        out.append(Rotor(position, SPINS[t["direction"]], _number(t, "k_F", path, lo=0.0, lo_open=True),
                         _number(t, "k_M", path, lo=0.0, lo_open=True)))
    return tuple(out)


def _true_inertia(p: dict, inertia: tuple) -> tuple:
    """[plant] true_inertia as (3, 3) rows, kg m^2: [] (the design's inertia), 3 products of inertia
    [Ixy, Ixz, Iyz] (the off-diagonal entries of the tensor) beside the diagonal `inertia`, or the
    full 3x3 matrix; checked symmetric positive definite."""
    value = p["true_inertia"]
    if value == []:
        return ()
    if isinstance(value, list) and len(value) == 3 and all(isinstance(r, list) for r in value):
        if not all(len(r) == 3 and all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in r)
                   for r in value):
            raise ConfigError(f"'plant.true_inertia' must be 3 rows of 3 numbers, got {value!r}")
        J = np.array(value, dtype=float)
    else:
        xy, xz, yz = _vector(p, "true_inertia", "plant", 3)
        J = np.diag(inertia) + np.array([[0.0, xy, xz], [xy, 0.0, yz], [xz, yz, 0.0]])
    if not np.all(np.isfinite(J)) or not np.array_equal(J, J.T):
        raise ConfigError(f"'plant.true_inertia' = {J.tolist()!r} must be finite and symmetric")
    smallest = float(np.linalg.eigvalsh(J).min())
    if smallest <= 0:
        raise ConfigError(f"'plant.true_inertia' = {J.tolist()!r} must be positive definite (smallest "
                          f"eigenvalue {smallest:.6g} <= 0)")
    return tuple(map(tuple, J.tolist()))


def _check_vehicle(plant: PlantConfig) -> None:
    """The rotors make every force and moment (G invertible, well conditioned) and hover lies inside
    the command range, else a ConfigError naming the key."""
    keys = "'plant.rotor'" if plant.rotors else "'plant.k_F/k_M/arm'"
    cond = condition(mixing_matrix(plant))
    if not cond <= MAX_CONDITION:
        raise ConfigError(f"{keys}: the rotors' mixing matrix G = [F; M_roll; M_pitch; M_yaw] is singular or "
                          f"too ill-conditioned (condition number {cond:.3g} with its rows scaled, > "
                          f"{MAX_CONDITION:.0e}): four rotors must make thrust, roll, pitch and yaw moments "
                          "independently (not all on a line, not all spinning one way)")
    us = hover_input(plant)
    if not np.all((plant.u_min < us) & (us < plant.u_max)):
        raise ConfigError(f"'plant.u_min/u_max' = [{plant.u_min}, {plant.u_max}] must contain the hover "
                          f"command of every rotor ({', '.join(f'{u:.6g}' for u in us)}: m g over the rotors "
                          "with no moment) strictly inside")


def _build(tree: dict) -> Config:
    p = tree["plant"]
    inertia = _vector(p, "inertia", "plant", 3)
    if min(inertia) <= 0:
        raise ConfigError("'plant.inertia' entries must be > 0")
    tables = p["rotor"]
    rotors = _rotor_tables(tables) if tables != [] else ()
    shorthand = {k: None if rotors else _number(p, k, "plant", lo=0.0, lo_open=True) for k in SHORTHAND}
    plant = PlantConfig(
        mass=_number(p, "mass", "plant", lo=0.0, lo_open=True),
        gravity=_number(p, "gravity", "plant", lo=0.0, lo_open=True),
        inertia=inertia,
        **shorthand,
        u_min=_number(p, "u_min", "plant"),
        u_max=_number(p, "u_max", "plant"),
        rotors=rotors,
        true_inertia=_true_inertia(p, inertia),
        **_flown_plant(p),
    )
    _check_vehicle(plant)
    d = tree["design"]
    Ts = _number(d, "Ts", "design", lo=0.0, hi=10.0, lo_open=True)
    if d["input_box"] not in ("handout", "lp"):
        raise ConfigError(f"'design.input_box' = {d['input_box']!r}; allowed: 'handout', 'lp'")
    round_digits = _number(d, "round_digits", "design", lo=6, hi=17, integer=True)
    unknown = set(tree["axes"]) - set(AXES)
    if unknown:
        raise ConfigError(f"unknown axis {sorted(unknown)}; allowed: {', '.join(AXES)}")
    axes = {name: _axis(name, tree["axes"][name]) for name in AXES}
    o = tree["observer"]
    poles = o["poles"]
    if (not isinstance(poles, list) or len(poles) != 3
            or not all(isinstance(v, (int, float)) and not isinstance(v, bool) and abs(v) < 1 for v in poles)):
        raise ConfigError(f"'observer.poles' must be 3 real numbers inside the unit circle, got {poles!r}")
    if len(set(poles)) != 3:
        raise ConfigError("'observer.poles' must be distinct")
    observer = ObserverConfig(tuple(float(v) for v in poles))
    se = tree["sensors"]
    sensors = SensorsConfig(**{k: _number(se, k, "sensors", lo=0.0, lo_open=True)
                               for k in ("rate", "angle", "velocity", "position")})
    es = tree["estimator"]
    if es["kind"] not in ("kalman", "observer"):
        raise ConfigError(f"'estimator.kind' = {es['kind']!r}; allowed: 'kalman', 'observer'")
    estimator = EstimatorConfig(es["kind"], _number(es, "input_sigma", "estimator", lo=0.0, lo_open=True),
                                _number(es, "disturbance_sigma", "estimator", lo=0.0, lo_open=True),
                                _number(es, "angle_margin_sigmas", "estimator", lo=0.0, hi=10.0),
                                _number(es, "gate_sigmas", "estimator", lo=1.0, lo_open=True),
                                _number(es, "reinit_after", "estimator", lo=1, hi=1000, integer=True),
                                _number(es, "rate_levels", "estimator", lo=0, hi=10, integer=True),
                                _number(es, "rate_forgetting", "estimator", lo=0.0, hi=1.0, lo_open=True),
                                _number(es, "noise_levels", "estimator", lo=0, hi=10, integer=True))
    delay_steps = _number(d, "delay_steps", "design", lo=0, hi=1, integer=True)
    if d["xy_frame"] not in XY_FRAMES:
        raise ConfigError(f"'design.xy_frame' = {d['xy_frame']!r}; allowed: {', '.join(map(repr, XY_FRAMES))}")
    s = tree["osqp"]
    osqp = OsqpConfig(
        rho=_number(s, "rho", "osqp", lo=0.0, lo_open=True),
        sigma=_number(s, "sigma", "osqp", lo=0.0, lo_open=True),
        alpha=_number(s, "alpha", "osqp", lo=0.0, hi=2.0, lo_open=True),
        eps_abs=_number(s, "eps_abs", "osqp", lo=0.0),
        eps_rel=_number(s, "eps_rel", "osqp", lo=0.0),
        check_termination=_number(s, "check_termination", "osqp", lo=1, hi=100000, integer=True),
        check_dualgap=_flag(s, "check_dualgap", "osqp"),
        scaling=_number(s, "scaling", "osqp", lo=0, hi=100, integer=True),
        angle_margin=_number(s, "angle_margin", "osqp", lo=0.0, hi=0.01),
    )
    sc = tree["soft_constraints"]
    soft = SoftConfig(_flag(sc, "enabled", "soft_constraints"), _number(sc, "l1_weight", "soft_constraints", lo=0.0, lo_open=True),
                      _number(sc, "l2_weight", "soft_constraints", lo=0.0, lo_open=True))
    qp_solver = tree["qp"]["solver"]
    if qp_solver not in QP_SOLVERS:
        raise ConfigError(f"'qp.solver' = {qp_solver!r}; allowed: {', '.join(map(repr, QP_SOLVERS))}")
    active_set = _active_set(tree["active_set"])
    dg = tree["degraded"]
    noise_level = _number(dg, "noise_level", "degraded", lo=0, hi=estimator.noise_levels, integer=True)
    degraded = DegradedConfig(noise_level, _number(dg, "max_abs_angle", "degraded", lo=0.0, hi=0.5, lo_open=True),
                              # on: from 1 up to the entry level (hysteresis); off: unused
                              _number(dg, "hold_level", "degraded", lo=1 if noise_level else 0,
                                      hi=noise_level or math.inf, integer=True))
    if degraded.noise_level and estimator.kind != "kalman":
        raise ConfigError(f"'degraded.noise_level' = {degraded.noise_level} needs 'estimator.kind' = 'kalman' "
                          f"(got {estimator.kind!r}): the noise levels are the Kalman filters'; 0 switches it off")
    lim = tree["limits"]
    limits = LimitsConfig(**{k: _number(lim, k, "limits", lo=0.0, lo_open=True) for k in lim})
    nm = tree["nmpc"]
    if nm["solver"] not in ("rti", "sqp"):
        raise ConfigError(f"'nmpc.solver' = {nm['solver']!r}; allowed: 'rti', 'sqp'")
    if nm["model"] not in ("seed", "rigid"):
        raise ConfigError(f"'nmpc.model' = {nm['model']!r}; allowed: 'seed', 'rigid'")
    h = Ts if nm["h"] == "Ts" else _number(nm, "h", "nmpc", lo=0.0, hi=10.0, lo_open=True)

    def positive(key, integer=False):
        return _number(nm, key, "nmpc", lo=1 if integer else 0.0, lo_open=not integer, integer=integer)

    nmpc = NmpcConfig(
        N=_number(nm, "N", "nmpc", lo=2, hi=500, integer=True),
        h=h,
        Q=_number(nm, "Q", "nmpc", lo=0.0),
        R=positive("R"),
        solver=nm["solver"],
        model=nm["model"],
        soft_angle_weight=_number(nm, "soft_angle_weight", "nmpc", lo=0.0),
        soft_angle_limit=positive("soft_angle_limit"),
        max_position_error=positive("max_position_error"),
        qp_rho=positive("qp_rho"),
        qp_alpha=_number(nm, "qp_alpha", "nmpc", lo=0.0, hi=2.0, lo_open=True),
        qp_tol=positive("qp_tol"),
        qp_tol_rel=_number(nm, "qp_tol_rel", "nmpc", lo=0.0),
        qp_max_iter=positive("qp_max_iter", integer=True),
        qp_rho_check=positive("qp_rho_check", integer=True),
        qp_rho_updates=_number(nm, "qp_rho_updates", "nmpc", lo=0, hi=100, integer=True),
        qp_rho_ratio=_number(nm, "qp_rho_ratio", "nmpc", lo=1.0, lo_open=True),
        qp_rho_min=positive("qp_rho_min"),
        qp_rho_max=positive("qp_rho_max"),
        qp_angle_rho_scale=positive("qp_angle_rho_scale"),
        handback_after=positive("handback_after", integer=True),
        sqp_tol=positive("sqp_tol"),
        sqp_max_iter=positive("sqp_max_iter", integer=True),
        ipopt_tol=positive("ipopt_tol"),
        ipopt_max_iter=positive("ipopt_max_iter", integer=True),
    )
    if not nmpc.qp_rho_min <= nmpc.qp_rho <= nmpc.qp_rho_max:
        raise ConfigError(f"'nmpc.qp_rho' = {nmpc.qp_rho!r} must lie in [nmpc.qp_rho_min, nmpc.qp_rho_max] = "
                          f"[{nmpc.qp_rho_min}, {nmpc.qp_rho_max}]")
    nmpc_ekf = _nmpc_ekf(nm)
    t = tree["target"]
    target = TargetConfig(
        cpu_hz=_number(t, "cpu_hz", "target", lo=0.0, lo_open=True),
        control_rate_hz=_number(t, "control_rate_hz", "target", lo=0.0, lo_open=True),
        budget_share=_number(t, "budget_share", "target", lo=0.0, hi=1.0, lo_open=True),
        ram_bytes=_number(t, "ram_bytes", "target", lo=1, integer=True),
    )
    return Config(plant, Ts, d["input_box"], round_digits, delay_steps, d["xy_frame"], axes, observer, sensors, estimator, osqp,
                  soft, degraded, qp_solver, active_set, limits, nmpc, nmpc_ekf, target, tree)


def _nmpc_ekf(nm: dict) -> NmpcEkfConfig | None:
    """[nmpc] estimator and [nmpc.ekf]: the EKF's settings, None when the estimator is "none" (its
    settings are checked either way, so a bad value is found before it is switched on)."""
    if nm["estimator"] not in NMPC_ESTIMATORS:
        raise ConfigError(f"'nmpc.estimator' = {nm['estimator']!r}; allowed: {', '.join(map(repr, NMPC_ESTIMATORS))}")
    ek = nm["ekf"]
    sigma = {k: _number(ek, k, "nmpc.ekf", lo=0.0, hi=1e3, lo_open=True)
             for k in ("rate_sigma", "angle_sigma", "velocity_sigma", "position_sigma", "input_sigma",
                       "disturbance_sigma", "initial_disturbance_sigma")}
    ekf = NmpcEkfConfig(**sigma, gate_sigmas=_number(ek, "gate_sigmas", "nmpc.ekf", lo=1.0, hi=1e6, lo_open=True),
                        reinit_after=_number(ek, "reinit_after", "nmpc.ekf", lo=1, hi=1000, integer=True),
                        noise_forgetting=_number(ek, "noise_forgetting", "nmpc.ekf", lo=0.0, hi=1.0, lo_open=True),
                        max_noise_scale=_number(ek, "max_noise_scale", "nmpc.ekf", lo=1.0, hi=1e6))
    return ekf if nm["estimator"] == "ekf" else None


def uniform_caps(cap: int) -> dict:
    """Overrides giving every axis the same ADMM iteration cap (for worst-case measurements)."""
    return {"axes": {a: {"max_iter": cap} for a in AXES}}


def config_path(name: str | Path) -> Path:
    """The file of a config: a path, or the name of a built-in config (configs/NAME.toml: default,
    flight, ...)."""
    return resolve(CONFIGS, name, "config", ConfigError)


def override(config: Config, overrides: dict) -> Config:
    """`config` with `overrides` (a dict tree, checked like a config file) on top."""
    return _build(_merge_user(config.effective, overrides))


def _user_trees(path: Path, seen: tuple) -> list:
    """The trees of the config file at `path`, after those of the config it `extends` (a built-in's
    name, or a path relative to it), in the order they apply."""
    if path.resolve() in seen:
        raise ConfigError(f"{path}: 'extends' comes back to itself ({' -> '.join(map(str, seen + (path,)))})")
    try:
        with open(path, "rb") as f:
            user = tomllib.load(f)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{path}: not valid TOML ({exc})") from exc
    mjcf = user.get("plant", {}).get("mjcf") if isinstance(user.get("plant"), dict) else None
    if isinstance(mjcf, str) and mjcf:
        # a user's MJCF sits beside the config that names it
        user["plant"]["mjcf"] = str((path.parent / mjcf).resolve())
    base = user.pop("extends", None)
    if base is None:
        return [user]
    if not isinstance(base, str) or not base:
        raise ConfigError(f"{path}: 'extends' must name a config (a built-in's name or a file), got {base!r}")
    near = path.parent / base
    return _user_trees(near if near.is_file() else config_path(base), seen + (path.resolve(),)) + [user]


def load_config(path: str | Path | None = None, overrides: dict | None = None) -> Config:
    """Effective config: defaults, then the TOML file at `path` (or a built-in config's name) after
    the config it `extends`, if any, then `overrides` (a dict tree)."""
    with open(DEFAULT_CONFIG, "rb") as f:
        tree = tomllib.load(f)
    if path is not None:
        for user in _user_trees(config_path(path), ()):
            tree = _merge_user(tree, user)
    if overrides:
        tree = _merge_user(tree, overrides)
    return _build(tree)


def dump_toml(tree: dict, prefix: str = "") -> str:
    """The effective config as TOML text (for `quadmpc config --show`)."""
    def fmt(v):
        if isinstance(v, bool):
            return "true" if v else "false"
        if isinstance(v, float):
            return "inf" if v == math.inf else "-inf" if v == -math.inf else repr(v)
        if isinstance(v, list):
            return "[" + ", ".join(fmt(x) for x in v) + "]"
        if isinstance(v, dict):     # a table inside a list ([[plant.rotor]]): inline
            return "{" + ", ".join(f"{k} = {fmt(x)}" for k, x in v.items()) + "}"
        if isinstance(v, str):
            return json.dumps(v)
        return str(v)
    lines, tables = [], []
    for key, value in tree.items():
        if isinstance(value, dict):
            tables.append((key, value))
        else:
            lines.append(f"{key} = {fmt(value)}")
    out = "\n".join(lines) + ("\n" if lines else "")
    for key, value in tables:
        name = f"{prefix}.{key}" if prefix else key
        if any(not isinstance(v, dict) for v in value.values()):
            out += f"\n[{name}]\n"
        out += dump_toml(value, name)
    return out
