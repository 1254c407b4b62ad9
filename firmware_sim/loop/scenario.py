"""Closed-loop scenarios of SPEC §5, one TOML file each (see scenarios/).

    # R1: x regulation from px = 2 m
    name = "r1_x_pos"
    duration_s = 10.0
    rotor_bias = 0.0          # optional, added to every rotor command by the plant
    estimator = "on"          # optional: "on" (default: the design's disturbance estimate runs), "off"

    [x0]                      # optional, every state defaults to 0; angles in rad or with _deg
    px = 2.0
    yaw_deg = 45.0

    [reference]
    kind = "constant"         # px, py, pz (m), yaw_deg; each defaults to 0
    px = 0.0
    # or: kind = "mpc_path", tf_s = 40.0 (optional)
    # or: kind = "ramp", px, py, pz, yaw_deg as for "constant" and ramp_s: the reference moves at
    # constant speed from 0 (t = 0) to them (t = ramp_s), then holds (yaw_deg = 360: a full turn);
    # ramp_s = [px, py, pz, yaw] (s, each >= 0, 0 a step): a duration per reference

The reference is always [px, py, pz, yaw] with yaw in rad.

Realism (SPEC §7), every table optional; absent means the perfect loop (the controller is handed
the exact state of a plant that matches the design model, nothing pushes it, nothing is late):

    [noise]                   # white Gaussian noise on the state the controller is given
    seed = 1                  # the run's numpy Generator (default 0): a run is reproducible from it
    rate = 0.005              # sigma, rad/s (wx wy wz); every group defaults to 0
    angle = 0.003             # rad (roll pitch yaw)
    velocity = 0.02           # m/s (vx vy vz)
    position = 0.01           # m (px py pz)

    [mismatch]                # the flown plant, as factors on the design's plant parameters
    mass = 1.1                # default 1
    inertia = [1.1, 0.9, 1.0] # Ixx, Iyy, Izz; default ones
    rotor_gain = [1.05, 1.0, 1.0, 0.95]   # each rotor's thrust and moment; default ones
    delay_steps = 0           # the command computed at t_k reaches the rotors at t_{k+delay_steps};
                              # before the first one arrives the rotors get the design's hover input

    [[gust]]                  # a force on the body, world frame, N, held over [t_s, t_s + duration_s)
    t_s = 5.0
    duration_s = 1.0
    force = [4.0, 0.0, 0.0]

    [[rotor_fault]]           # from t_s on, rotor `rotor` (1..4) gives `efficiency` (0..1) of its
    t_s = 10.0                # thrust and moment
    rotor = 2
    efficiency = 0.8

    [[glitch]]                # the measured `state` (a state name) is off by `offset` (its units)
    t_s = 20.0                # from the first sample with t_k >= t_s, for duration_s
    state = "pz"              # (optional; default: that one sample)
    offset = 5.0

The noise and glitches act on what the controller measures only; the recorded state, and every
metric, stay the true plant state (quadmpc.firmware_sim.loop.sensors, .disturbances).

The "MPC" letter path (SPEC §5). A point moving at constant speed along the polyline of corners
c_0..c_n would reach corner k at t_k = Tf s_k / S, with s_k the arc length up to c_k and S = s_n.
The reference is the next corner not yet reached: c_k on [t_{k-1}, t_k) for k = 1..n, so at t = 0
it is already c_1; from t_{n-1} on (which includes every t >= Tf) it is the last corner. A
zero-length segment gives an empty interval, so a repeated corner is simply skipped.
"""
from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from quadmpc.codegen.model import STATE_NAMES
from quadmpc.codegen.resources import SCENARIOS, resolve
from quadmpc.firmware_sim.loop.disturbances import Gust, Mismatch, RotorFault
from quadmpc.firmware_sim.loop.sensors import NOISE_GROUPS, Glitch, Noise


class ScenarioError(ValueError):
    """A scenario file is unreadable or a field is missing, unknown or out of range."""


# The built-in scenarios (scenarios/*.toml) that the commands fly: SPEC §5 R1, T1, P1 and D1 for the
# linear MPC (`quadmpc demo`, the report), N1 for the NMPC.
DEMO_SCENARIOS = ("r1_x_pos", "r1_x_neg", "r1_y_pos", "r1_y_neg", "r1_z_pos", "r1_z_neg",
                  "r1_yaw_pos", "r1_yaw_neg", "t1_x", "t1_y", "t1_z", "t1_yaw", "t1_all", "p1_path",
                  "d1_t1_z", "d1_t1_z_noest", "d1_t1_all", "d1_path", "d1_path_noest")
NMPC_SCENARIOS = ("n1_x", "n1_diag", "n1_path")


def scenario_path(name: str | Path) -> Path:
    """The file of a scenario: a path, or a built-in scenario's name (scenarios/NAME.toml)."""
    return resolve(SCENARIOS, name, "scenario", ScenarioError)


# SPEC §5 corners (x, y) of the letters M, P, C in metres, before halving.
_MPC_LETTERS = [
    (0, 0), (0, 2), (1, 1), (2, 2), (2, 0),            # M
    (3, 0), (3, 2), (4, 2), (4, 1), (3, 1), (3, 0),    # P
    (7, 0), (5, 0), (5, 2), (7, 2),                    # C
]
MPC_PATH_CORNERS = 0.5 * np.array(_MPC_LETTERS, dtype=float)   # (15, 2), m

ANGLE_STATES = ("roll", "pitch", "yaw")
ESTIMATOR_MODES = ("on", "off")
REFERENCE_KINDS = ("constant", "mpc_path", "ramp")
_TOP_KEYS = ("name", "duration_s", "x0", "reference", "rotor_bias", "estimator", "noise", "mismatch",
             "gust", "rotor_fault", "glitch")


def path_switch_times(corners: np.ndarray, tf: float) -> np.ndarray:
    """Times t_k = tf s_k / S at which corner k (k = 0..n) is reached, (n + 1,), s; t_0 = 0, t_n = tf."""
    seg = np.linalg.norm(np.diff(corners, axis=0), axis=1)
    s = np.concatenate(([0.0], np.cumsum(seg)))
    return tf * s / s[-1]


def path_reference(t: float, corners: np.ndarray, tf: float) -> np.ndarray:
    """[px, py, pz, yaw] (4,) of the corner path at time t (s): the next corner not yet reached."""
    times = path_switch_times(corners, tf)
    # side="right": at t == t_k corner k counts as reached, and empty intervals are skipped
    k = min(int(np.searchsorted(times, t, side="right")), len(corners) - 1)
    px, py = corners[k]
    return np.array([px, py, min(t / tf, 1.0), 0.0])


@dataclass(frozen=True)
class ConstantReference:
    """A step to a fixed [px, py, pz, yaw] (m, m, m, rad), held from t = 0."""
    value: tuple

    def __call__(self, t: float) -> np.ndarray:
        return np.array(self.value)


@dataclass(frozen=True)
class RampReference:
    """From 0 at t = 0 to a fixed [px, py, pz, yaw] (m, m, m, rad) at constant speed, each reached
    at its ramp_s (s; 0: a step at t = 0), held from then on."""
    value: tuple
    ramp_s: tuple

    def __call__(self, t: float) -> np.ndarray:
        done = [1.0 if r == 0 else min(t / r, 1.0) for r in self.ramp_s]
        return np.array(done) * np.array(self.value)


@dataclass(frozen=True)
class MpcPathReference:
    """The "MPC" letter path of SPEC §5 with a climb z_ref = min(t / tf, 1)."""
    tf_s: float

    def __call__(self, t: float) -> np.ndarray:
        return path_reference(t, MPC_PATH_CORNERS, self.tf_s)


@dataclass(frozen=True)
class Scenario:
    name: str
    duration_s: float           # s
    x0: tuple                   # (12,) initial state in STATE_NAMES order (rad, rad/s, m, m/s)
    ref_signal: ConstantReference | RampReference | MpcPathReference
    rotor_bias: float           # added to every rotor command by the plant
    estimator: str              # "on" or "off"
    noise: Noise | None = None  # on the measured state; None: the controller gets the true state
    mismatch: Mismatch = Mismatch()
    gusts: tuple = ()           # Gust events
    rotor_faults: tuple = ()    # RotorFault events
    glitches: tuple = ()        # Glitch events on the measured state

    def reference(self, t: float) -> np.ndarray:
        """[px, py, pz, yaw] (4,) at time t (s), in m and rad."""
        return self.ref_signal(t)

    def x0_vector(self) -> np.ndarray:
        """Initial state (12,), in the order of codegen.model.STATE_NAMES."""
        return np.array(self.x0)

    @property
    def estimator_enabled(self) -> bool:
        return self.estimator == "on"


def check_keys(table: dict, allowed: tuple, where: str) -> None:
    for key in table:
        if key not in allowed:
            name = f"{where}.{key}" if where else key
            raise ScenarioError(f"unknown key '{name}'; allowed here: {', '.join(allowed)}")


def number(value, name: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise ScenarioError(f"'{name}' must be a finite number, got {value!r}")
    return float(value)


def nonnegative(value, name: str) -> float:
    v = number(value, name)
    if v < 0:
        raise ScenarioError(f"'{name}' must be >= 0, got {v!r}")
    return v


def positive(value, name: str) -> float:
    v = number(value, name)
    if v <= 0:
        raise ScenarioError(f"'{name}' must be > 0, got {v!r}")
    return v


def integer(value, name: str, lo: int, hi: int | None = None) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or value < lo or (hi is not None and value > hi):
        allowed = f"an integer in [{lo}, {hi}]" if hi is not None else f"an integer >= {lo}"
        raise ScenarioError(f"'{name}' must be {allowed}, got {value!r}")
    return value


def vector(value, name: str, n: int, check=number) -> tuple:
    if not isinstance(value, list) or len(value) != n:
        raise ScenarioError(f"'{name}' must be a list of {n} numbers, got {value!r}")
    return tuple(check(v, f"{name}[{i}]") for i, v in enumerate(value))


def subtable(tree: dict, key: str) -> dict:
    value = tree.get(key, {})
    if not isinstance(value, dict):
        raise ScenarioError(f"'{key}' must be a table, got {value!r}")
    return value


def _tables(tree: dict, key: str) -> list:
    """An array of tables ([[key]]), each a dict; [] when absent."""
    value = tree.get(key, [])
    if not isinstance(value, list) or not all(isinstance(v, dict) for v in value):
        raise ScenarioError(f"'{key}' must be an array of tables ([[{key}]]), got {value!r}")
    return value


def parse_noise(table: dict, where: str = "noise", seed: bool = True) -> Noise:
    """The [noise] table (with its seed unless `seed` is False: a campaign draws each run's)."""
    check_keys(table, (("seed",) if seed else ()) + tuple(NOISE_GROUPS), where)
    sigma = {g: nonnegative(table.get(g, 0.0), f"{where}.{g}") for g in NOISE_GROUPS}
    return Noise(seed=integer(table.get("seed", 0), f"{where}.seed", 0), **sigma)


def _mismatch(table: dict) -> Mismatch:
    check_keys(table, ("mass", "inertia", "rotor_gain", "delay_steps"), "mismatch")
    return Mismatch(
        mass=positive(table.get("mass", 1.0), "mismatch.mass"),
        inertia=vector(table.get("inertia", [1.0] * 3), "mismatch.inertia", 3, positive),
        rotor_gain=vector(table.get("rotor_gain", [1.0] * 4), "mismatch.rotor_gain", 4, nonnegative),
        delay_steps=integer(table.get("delay_steps", 0), "mismatch.delay_steps", 0))


def _required(table: dict, keys: tuple, where: str) -> None:
    for key in keys:
        if key not in table:
            raise ScenarioError(f"'{where}.{key}' is required")


def _gust(table: dict, where: str) -> Gust:
    check_keys(table, ("t_s", "duration_s", "force"), where)
    _required(table, ("t_s", "duration_s", "force"), where)
    return Gust(nonnegative(table["t_s"], f"{where}.t_s"), positive(table["duration_s"], f"{where}.duration_s"),
                vector(table["force"], f"{where}.force", 3))


def _rotor_fault(table: dict, where: str) -> RotorFault:
    check_keys(table, ("t_s", "rotor", "efficiency"), where)
    _required(table, ("t_s", "rotor", "efficiency"), where)
    efficiency = nonnegative(table["efficiency"], f"{where}.efficiency")
    if efficiency > 1:
        raise ScenarioError(f"'{where}.efficiency' must be in [0, 1], got {efficiency!r}")
    return RotorFault(nonnegative(table["t_s"], f"{where}.t_s"), integer(table["rotor"], f"{where}.rotor", 1, 4),
                      efficiency)


def _glitch(table: dict, where: str) -> Glitch:
    check_keys(table, ("t_s", "state", "offset", "duration_s"), where)
    _required(table, ("t_s", "state", "offset"), where)
    if table["state"] not in STATE_NAMES:
        raise ScenarioError(f"'{where}.state' = {table['state']!r}; allowed: {', '.join(STATE_NAMES)}")
    duration = table.get("duration_s")
    return Glitch(nonnegative(table["t_s"], f"{where}.t_s"), table["state"], number(table["offset"], f"{where}.offset"),
                  None if duration is None else positive(duration, f"{where}.duration_s"))


def _initial_state(table: dict) -> tuple:
    allowed = STATE_NAMES + tuple(f"{a}_deg" for a in ANGLE_STATES)
    check_keys(table, allowed, "x0")
    x0 = dict.fromkeys(STATE_NAMES, 0.0)
    for key, value in table.items():
        if key.endswith("_deg"):
            state = key[:-4]
            if state in table:
                raise ScenarioError(f"'x0.{state}' and 'x0.{key}' both given; use one of them")
            x0[state] = math.radians(number(value, f"x0.{key}"))
        else:
            x0[key] = number(value, f"x0.{key}")
    return tuple(x0[s] for s in STATE_NAMES)


def _ramp_durations(value) -> tuple:
    """ramp_s: one duration > 0 for all four references, or [px, py, pz, yaw], each >= 0."""
    if not isinstance(value, list):
        return (positive(value, "reference.ramp_s"),) * 4
    durations = tuple(number(v, "reference.ramp_s") for v in value)
    if len(durations) != 4 or min(durations) < 0 or max(durations) == 0:
        raise ScenarioError("'reference.ramp_s' must be a number > 0 or a list of 4 numbers >= 0 "
                            f"(px, py, pz, yaw; 0: a step), not all 0, got {value!r}")
    return durations


def _reference(table: dict) -> ConstantReference | RampReference | MpcPathReference:
    if "kind" not in table:
        raise ScenarioError(f"'reference.kind' is required; allowed: {', '.join(REFERENCE_KINDS)}")
    kind = table["kind"]
    if kind in ("constant", "ramp"):
        ramp = ("ramp_s",) if kind == "ramp" else ()
        check_keys(table, ("kind", "px", "py", "pz", "yaw_deg") + ramp, "reference")
        px, py, pz, yaw_deg = (number(table.get(k, 0.0), f"reference.{k}")
                               for k in ("px", "py", "pz", "yaw_deg"))
        value = (px, py, pz, math.radians(yaw_deg))
        if not ramp:
            return ConstantReference(value)
        _required(table, ramp, "reference")
        return RampReference(value, _ramp_durations(table["ramp_s"]))
    if kind == "mpc_path":
        check_keys(table, ("kind", "tf_s"), "reference")
        tf = number(table.get("tf_s", 40.0), "reference.tf_s")
        if tf <= 0:
            raise ScenarioError(f"'reference.tf_s' must be > 0, got {tf!r}")
        return MpcPathReference(tf)
    raise ScenarioError(f"'reference.kind' = {kind!r}; allowed: {', '.join(REFERENCE_KINDS)}")


def load_scenario(path: str | Path) -> Scenario:
    """Read and check one scenario TOML file (or a built-in scenario by name); raises ScenarioError
    naming the offending field."""
    path = scenario_path(path)
    try:
        with open(path, "rb") as f:
            tree = tomllib.load(f)
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError(f"{path}: not valid TOML ({exc})") from exc
    check_keys(tree, _TOP_KEYS, "")
    for key in ("name", "duration_s", "reference"):
        if key not in tree:
            raise ScenarioError(f"'{key}' is required")
    name = tree["name"]
    if not isinstance(name, str) or not name:
        raise ScenarioError(f"'name' must be a non-empty string, got {name!r}")
    duration = positive(tree["duration_s"], "duration_s")
    # on unless asked off: whether the plant has a bias is hidden from a real controller
    estimator = tree.get("estimator", "on")
    if estimator not in ESTIMATOR_MODES:
        gone = " (on only with a rotor_bias: gone, a controller cannot know the bias)" if estimator == "auto" else ""
        raise ScenarioError(f"'estimator' = {estimator!r}{gone}; allowed: {', '.join(ESTIMATOR_MODES)}")
    return Scenario(
        name=name,
        duration_s=duration,
        x0=_initial_state(subtable(tree, "x0")),
        ref_signal=_reference(subtable(tree, "reference")),
        rotor_bias=number(tree.get("rotor_bias", 0.0), "rotor_bias"),
        estimator=estimator,
        noise=parse_noise(subtable(tree, "noise")) if "noise" in tree else None,
        mismatch=_mismatch(subtable(tree, "mismatch")),
        gusts=tuple(_gust(t, f"gust[{i}]") for i, t in enumerate(_tables(tree, "gust"))),
        rotor_faults=tuple(_rotor_fault(t, f"rotor_fault[{i}]") for i, t in enumerate(_tables(tree, "rotor_fault"))),
        glitches=tuple(_glitch(t, f"glitch[{i}]") for i, t in enumerate(_tables(tree, "glitch"))),
    )
