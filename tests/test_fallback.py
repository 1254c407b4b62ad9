"""The fallback is safe, not just defined: with an iteration cap so tight that many solves fail,
the governed LQR fallback keeps the tilt and rotor limits and the scenarios still settle."""
import numpy as np
import pytest
from conftest import SCENARIOS, limits_held_by_the_controller
from quadmpc.codegen import status as st
from quadmpc.codegen.config import load_config, uniform_caps
from quadmpc.codegen.design import design
from quadmpc.codegen.model import wrap_angle
from quadmpc.firmware_sim.host.linear import CController, generated_dir
from quadmpc.firmware_sim.loop.metrics import compute_metrics
from quadmpc.firmware_sim.loop.runner import run_scenario
from quadmpc.firmware_sim.loop.scenario import load_scenario
from quadmpc.firmware_sim.reference.linear import ReferenceController, fallback, governed_error

CAP = 5          # ADMM iterations per axis (configs/osqp.toml): x/y transients need up to ~130, so these fail often
ANGLE_BOUND = 0.035 + 1e-4


@pytest.fixture(scope="module")
def tight():
    return design(load_config("osqp", overrides=uniform_caps(CAP)))


@pytest.fixture(scope="module")
def tight_flights(tight):
    """tight_flights(kind, name) -> (run, metrics) with the cap-5 design, flown once per module."""
    cache, controllers = {}, {}

    def fly(kind, name):
        if (kind, name) not in cache:
            if kind not in controllers:
                controllers[kind] = (ReferenceController(tight) if kind == "python"
                                     else CController(generated_dir(tight.config, "float")))
            sc = load_scenario(SCENARIOS / f"{name}.toml")
            run = run_scenario(sc, controllers[kind], tight.config.plant, tight.config.Ts)
            cache[kind, name] = run, compute_metrics(run)
        return cache[kind, name]

    return fly


@pytest.mark.parametrize("kind", ["python", "c-float"])
@pytest.mark.parametrize("name", ["r1_x_pos", "t1_all", "p1_path"])
def test_constraints_hold_through_fallbacks(tight, tight_flights, kind, name):
    """Cap 5: at least some axis solves fail (so the fallback is exercised), yet roll/pitch stay
    within 0.035 + 1e-4 rad, the axis inputs inside their boxes and the rotors inside [0, 1.5]
    without any clipping, and step scenarios settle within 8 s."""
    run, m = tight_flights(kind, name)
    assert m["status_counts"]["max_iter"] > 0
    assert m["max_abs_roll_rad"] <= ANGLE_BOUND and m["max_abs_pitch_rad"] <= ANGLE_BOUND
    limits_held_by_the_controller(tight, run, 1e-6)
    if name != "p1_path":
        assert all(t is not None and t <= 8.0 for t in m["settling_time_s"].values())


@pytest.mark.parametrize("kind", ["python", "c-float"])
def test_iteration_caps_are_respected(tight_flights, fly, kind):
    """No solve runs past its axis' cap: with the cap of 5 every step stays within 5 iterations and
    every MAX_ITER step ran exactly 5; with the default caps (200) no P1 or T1 solve exceeds them."""
    for name in ("r1_x_pos", "t1_all", "p1_path"):
        run, _ = tight_flights(kind, name)
        assert run.iterations.max() <= CAP
        assert (run.iterations[run.status == st.MAX_ITER] == CAP).all()
        assert (run.iterations[run.status == st.SOLVED] >= 1).all()
    for name in ("t1_all", "p1_path"):
        run, _ = fly(kind, name)
        assert 1 <= run.iterations.min() and run.iterations.max() <= 200


def test_fallback_keeps_the_state_in_the_terminal_set(default_design):
    """From a state in Xf but with a target 30 m away, the governed error the LQR law acts on is
    in Xf at every step of 100 (linear model), so the law is admissible (input inside the box) and
    the tilt bound holds; and it closes in on the target."""
    ax = default_design.axes["x"]
    A, B = ax.sub.A, ax.sub.B
    x = np.zeros(4)
    xs = np.array([0.0, 0.0, 0.0, 30.0])
    clamped = 0
    for _ in range(100):
        e = governed_error(default_design, ax, x, xs)
        assert ax.Xf.Xf.contains(e, tol=1e-9), e
        clamped += e[3] != x[3] - xs[3]
        v = fallback(default_design, ax, x, xs, 0.0)
        assert v == pytest.approx(float(ax.K[0] @ e), abs=1e-15)      # no clip needed inside Xf
        assert ax.input_lo <= v <= ax.input_hi
        x = A @ x + B[:, 0] * v
        assert abs(x[1]) <= 0.035 + 1e-9
    assert clamped == 100          # the target stayed out of reach: every step was governed
    assert x[3] > 1.0              # and it does move towards the target


def _random_states(ax, rng, count):
    """States of one axis around hover: within Xf's reach, and (every third) with velocities and
    angles beyond Xf's projection, where the governed slice is empty."""
    scale = {"x": [0.3, 0.03, 1.0, 2.0], "y": [0.3, 0.03, 1.0, 2.0], "z": [1.5, 2.0], "yaw": [1.0, 2.0]}[ax.name]
    out = rng.normal(size=(count, ax.qp.n)) * np.array(scale)
    out[::3] *= 4.0
    return out


def test_c_fallback_equals_python(default_design):
    """The fallback of the generated C (double) against the Python twin, axis inputs compared
    before the merge: from 120 random states per axis with the reference 60 units away (60 rad is
    a 2.8 rad turn for yaw), the same status and the same v to 1e-9 on every axis. Most QPs are
    infeasible, so the axis falls back; those fallbacks reach every branch: a governed output
    error, an empty slice (error clamped to +-fallback_max_error only) and the final clip of the
    law to the input box."""
    d = default_design
    c = CController(generated_dir(d.config, "double"))
    py = ReferenceController(d)
    rng = np.random.default_rng(7)
    reached = {"governed": 0, "empty slice": 0, "clipped": 0}
    fell_back = []
    for i, a in enumerate(("x", "y", "z", "yaw")):
        ax = d.axes[a]
        ref = np.zeros(4)
        ref[ax.ref_index] = 60.0
        for xa in _random_states(ax, rng, 120):
            x = np.zeros(12)
            x[list(ax.sub.index)] = xa
            py.reset(in_flight=True)        # a vehicle flying at xa: its rates believed
            c.reset(in_flight=True)
            rp, rc = py.step(x, ref), c.step(x, ref)
            assert list(rp.status) == list(rc.status)
            assert np.abs(rp.v - rc.v).max() <= 1e-9, (a, xa, rp.v, rc.v)
            if rp.status[i] == st.SOLVED:
                continue
            fell_back.append(a)
            r = ref[ax.ref_index] if not ax.wraps else xa[ax.sub.output] + float(wrap_angle(60.0 - xa[ax.sub.output]))
            xs, us, _ = ax.target(r, 0.0)
            e = governed_error(d, ax, xa, xs)
            reached["governed"] += ax.Xf.Xf.contains(e, tol=1e-9)
            reached["empty slice"] += not ax.Xf.Xf.contains(e, tol=1e-9)
            reached["clipped"] += not ax.input_lo <= us + float(ax.K[0] @ e) <= ax.input_hi
    assert min(reached.values()) >= 20, reached
    assert min(fell_back.count(a) for a in ("x", "y", "z", "yaw")) >= 40, fell_back


@pytest.mark.parametrize("kind", ["python", "c-double"])
def test_reference_governor_moves_at_its_rate_and_respects_the_yaw_wrap(kind):
    """With the flight profile's governor, a 2 m x step is tracked as a reference moving 0.5 m/s
    (0.1 m per 0.2 s step), and a yaw reference across ±π stays a small turn even when the measured
    yaw wraps from +π to -π between two steps (a sensor's wrap must not unwind the governor). In
    the world frame, so that the x reference stays the x axis' at a yaw of 179°."""
    from pathlib import Path

    from quadmpc.codegen.model import IDX

    d = design(load_config(Path(__file__).resolve().parent.parent / "configs" / "flight_osqp.toml",
                           overrides={"design": {"xy_frame": "world"}}))
    ctl = ReferenceController(d) if kind == "python" else CController(generated_dir(d.config, "double"))
    ctl.reset()
    x = np.zeros(12)
    x[IDX["yaw"]] = np.radians(179.0)
    r = ctl.step(x, np.array([2.0, 0.0, 0.0, np.radians(179.0)]))
    if kind == "python":
        assert ctl.ref_gov["x"] == pytest.approx(0.1) and np.degrees(ctl.ref_gov["yaw"]) == pytest.approx(179.0)
    v = []
    for yaw in (179.0, -179.5):          # the second measurement has wrapped
        x[IDX["yaw"]] = np.radians(yaw)
        r = ctl.step(x, np.array([0.0, 0.0, 0.0, np.radians(-178.0)]))
        v.append((r.u[1] + r.u[3] - r.u[0] - r.u[2]) / 4)    # the yaw input from the rotor pattern
        assert r.status[3] == 0
    # a 3° turn in the positive direction, then 1.5° more: small inputs of one sign
    assert all(abs(x_) < 0.05 for x_ in v) and np.sign(v[0]) == np.sign(v[1])
