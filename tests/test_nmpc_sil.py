"""The NMPC in the loop (SPEC §4, §5 N1, §6): generated C (rti, sqp) against the IPOPT reference.

Horizons: N = 50 (the SPEC's) wherever the property is about the flown controller (the rti closed
loop against IPOPT, settling against the linear MPC, rotor limits); N = 20 where it is about
solver agreement or bad input handling, which do not depend on N (sqp C vs IPOPT, fallbacks).
"""
import dataclasses
import math

import numpy as np
import pytest
from quadmpc.codegen import status as st
from quadmpc.codegen.config import ConfigError, load_config
from quadmpc.codegen.design import design
from quadmpc.codegen.model import IDX
from quadmpc.codegen.nmpc_problem import nmpc_problem, rk4
from quadmpc.codegen.resources import SCENARIOS
from quadmpc.firmware_sim.controllers import make_controller
from quadmpc.firmware_sim.host.nmpc import NmpcC
from quadmpc.firmware_sim.loop.metrics import compute_metrics
from quadmpc.firmware_sim.loop.plant import Plant
from quadmpc.firmware_sim.loop.runner import fly, run_scenario
from quadmpc.firmware_sim.loop.scenario import load_scenario
from quadmpc.firmware_sim.reference.ipopt import IpoptController
from quadmpc.firmware_sim.reference.linear import ReferenceController

MOVING = {"n1_x": ("x",), "n1_diag": ("x", "y")}


@pytest.fixture(scope="module")
def cfg():
    return load_config()


@pytest.fixture(scope="module")
def flights(cfg):
    """flights(kind, scenario) -> (run, metrics), flown once per module.

    kind: 'linear' (firmware_sim.reference.linear.ReferenceController on the default design), 'rti-float',
    'rti-double', 'ipopt' (all N = 50) or 'ipopt-20' (N = 20, the sqp parity reference).
    """
    cache, ctls = {}, {}

    def make(kind):
        if kind == "linear":
            return ReferenceController(design(cfg))
        if kind.startswith("rti-"):
            real = kind.split("-")[1]
            return NmpcC(cfg, "rti", real, 50, handover=False)
        return IpoptController(nmpc_problem(cfg, 20 if kind == "ipopt-20" else 50))

    def fly(kind, name):
        if (kind, name) not in cache:
            if kind not in ctls:
                ctls[kind] = make(kind)
            run = run_scenario(load_scenario(SCENARIOS / f"{name}.toml"), ctls[kind], cfg.plant, cfg.Ts)
            cache[kind, name] = run, compute_metrics(run)
        return cache[kind, name]

    return fly


@pytest.fixture(scope="module")
def sqp20(cfg):
    return NmpcC(cfg, "sqp", "double", 20, handover=False)


def test_sqp_c_matches_ipopt_from_every_10th_state_of_the_p1_closed_loop(flights, sqp20):
    """Both at KKT tolerance <= 1e-8 on the same NLP: the first inputs agree to 1e-5. The sqp C
    starts cold (hover at the state) from each state; IPOPT's input is the closed loop's own."""
    run, _ = flights("ipopt-20", "n1_path")
    assert np.all(run.status == st.SOLVED)
    worst = 0.0
    for k in range(0, len(run.t), 10):
        sqp20.reset()
        u, info, _ = sqp20.step_raw(run.x[k], run.ref[k])
        assert info["status"] == st.SOLVED and info["kkt"] <= 1e-8, (k, info)
        worst = max(worst, float(np.abs(u - run.u[k]).max()))
    assert worst <= 1e-5, worst


# RMS distance of the rti closed loop's position from IPOPT's, measured (make bench's N1 runs,
# float and double alike): n1_diag 2.6 mm, n1_path 6.2 mm, n1_x 9.2 mm. The bound leaves 30 %.
RMS_BOUND = 0.012


@pytest.mark.parametrize("kind", ["rti-float", "rti-double"])
@pytest.mark.parametrize("name", ["n1_x", "n1_diag", "n1_path"])
def test_rti_closed_loop_stays_close_to_ipopt(flights, kind, name):
    """docs/nmpc.md: the rti closed loop stays within RMS_BOUND (measured 2.6-9.2 mm) of IPOPT's on
    every N1 scenario, and every rti step solves."""
    ref, _ = flights("ipopt", name)
    run, m = flights(kind, name)
    err = run.x[:, 9:12] - ref.x[:, 9:12]
    rms = math.sqrt(float(np.mean(np.sum(err ** 2, axis=1))))
    assert rms <= RMS_BOUND, rms
    assert m["status_counts"]["solved"] == 4 * m["steps"]


@pytest.mark.parametrize("kind", ["rti-float", "rti-double", "ipopt"])
@pytest.mark.parametrize("name", ["n1_x", "n1_diag", "n1_path"])
def test_rotor_limits_hold(flights, kind, name):
    run, m = flights(kind, name)
    assert np.all(np.isfinite(run.u))
    assert m["rotor_min"] >= 0.0 and m["rotor_max"] <= 1.5


@pytest.mark.parametrize("name", ["n1_x", "n1_diag"])
def test_nmpc_settles_faster_than_the_linear_mpc_in_every_moving_axis(flights, name):
    """The seed's finding, measured in this run: the rti C (float, as flown) against the four
    linear MPCs; both settle, the NMPC strictly earlier."""
    _, lin = flights("linear", name)
    _, nmpc = flights("rti-float", name)
    for axis in MOVING[name]:
        t_lin, t_nmpc = lin["settling_time_s"][axis], nmpc["settling_time_s"][axis]
        assert t_lin is not None and t_nmpc is not None, (axis, t_lin, t_nmpc)
        assert t_nmpc < t_lin, (axis, t_nmpc, t_lin)


BAD_INPUTS = [
    ("nan state", lambda x, r: (np.where(np.arange(12) == 4, np.nan, x), r)),
    ("inf reference", lambda x, r: (x, np.array([np.inf, 0.0, 0.0, 0.0]))),
    ("state beyond the limits", lambda x, r: (np.where(np.arange(12) == 9, 1e3, x), r)),
    ("reference beyond the limits", lambda x, r: (x, np.array([0.0, -1e3, 0.0, 0.0]))),
]


@pytest.fixture(scope="module", params=["rti", "sqp", "ipopt"])
def controller20(request, cfg, sqp20):
    if request.param == "rti":
        return NmpcC(cfg, "rti", "float", 20, handover=False)
    if request.param == "sqp":
        return sqp20
    return IpoptController(nmpc_problem(cfg, 20))


def _safe(u):
    return bool(np.all(np.isfinite(u)) and np.all(u >= 0.0) and np.all(u <= 1.5))


def test_bad_input_falls_back_to_the_shifted_plan_then_hover_and_recovers(controller20):
    """After one solve of a 2 m step, N - 1 rejected steps apply the previous plan, shifted one
    stage per step (not hover: the plan still accelerates), then hover; good input solves again at
    once. Every command is finite and inside the rotor limits."""
    c, N = controller20, 20
    hover = np.full(4, nmpc_problem(load_config(), N).us)
    c.reset()
    x, ref = np.zeros(12), np.array([-2.0, 0.0, 0.0, 0.0])
    first = c.step(x, ref)
    assert np.all(first.status == st.SOLVED) and _safe(first.u)
    applied = []
    for j in range(1, N + 3):
        label, corrupt = BAD_INPUTS[j % len(BAD_INPUTS)]
        r = c.step(*corrupt(x, ref))
        assert np.all(r.status == st.BAD_INPUT) and _safe(r.u), (j, label, r)
        applied.append(r.u)
        if j == 1:
            assert np.abs(r.u - hover).max() > 0.05, r.u
        if j >= N:
            assert np.allclose(r.u, hover, atol=1e-6), (j, r.u)
    # the plan moves on with time: each rejected step applies the plan's next input, and the
    # first inputs of a 2 m move differ from one stage to the next
    assert (np.abs(np.diff(applied[:5], axis=0)).max(axis=1) > 1e-6).all()
    back = c.step(x, ref)
    assert np.all(back.status == st.SOLVED) and _safe(back.u)


def test_far_away_plausible_state_is_solved_and_flown_back(controller20, cfg):
    """90 m away (inside the plausibility limits): the reference governor keeps the NLP a 3 m step per
    axis, so every step solves, the commands stay inside the limits and the quad heads home."""
    c = controller20
    c.reset()
    plant = Plant(cfg.plant, cfg.Ts)
    x = np.zeros(12)
    x[9:12] = [90.0, -50.0, 30.0]
    start = np.linalg.norm(x[9:12])
    for _ in range(25):
        r = c.step(x, np.zeros(4))
        assert np.all(r.status == st.SOLVED) and _safe(r.u)
        x = plant.step(x, r.u)
    assert np.linalg.norm(x[9:12]) < start - 5.0


def _fast_start(vx: float = 15.0):
    """n1_x (a 2 m step in x) from a state moving at vx m/s: inside the plausibility limits, but
    far from what the NMPC's first real-time iterations solve (they hit their cap)."""
    sc = load_scenario("n1_x")
    x0 = list(sc.x0)
    x0[IDX["vx"]] = vx
    return dataclasses.replace(sc, x0=tuple(x0), duration_s=60.0)


@pytest.mark.parametrize("solver", ["osqp", "active_set"])
def test_flight_controller_hands_over_to_the_linear_mpcs_and_recovers(cfg, solver):
    """Scenario: n1_x from vx = 15 m/s, the flight controller (quad_flight_step: the rti NMPC, the
    linear MPCs taking over on every step it does not solve, handing back after handback_after
    solves in a row), float C, with either QP solver of the linear MPCs (the flight profile's is the
    active set).
    Property: the handover happens (the linear MPCs are in control on at least one step, at the
    start, where the NMPC does not solve), the NMPC takes control back and the run ends at the
    reference: every output within 2 cm and at rest."""
    if solver != "osqp":
        cfg = load_config(overrides={"qp": {"solver": solver}})
    ctl = NmpcC(cfg, "rti", "float")
    plant = Plant(cfg.plant, cfg.Ts)
    sc = _fast_start()
    ctl.reset()
    x = sc.x0_vector()
    linear = []
    for k in range(round(sc.duration_s / cfg.Ts)):
        r = ctl.step(x, sc.reference(k * cfg.Ts))
        linear.append(ctl.info["linear_in_control"])
        x = plant.step(x, r.u)
    assert linear[0] and any(linear[:10]) and not all(linear)
    assert not any(linear[-50:])
    ref = sc.reference(sc.duration_s)
    assert np.abs(x[[IDX["px"], IDX["py"], IDX["pz"]]] - ref[:3]).max() < 0.02
    assert np.abs(x[[IDX["vx"], IDX["vy"], IDX["vz"]]]).max() < 0.02


def test_ipopt_twin_hands_over_like_the_c(cfg):
    """The Python twin of the flight controller: IPOPT capped at one iteration cannot solve a 2 m
    step, so on that step u is exactly the linear reference's command from the same state
    (restarted on the takeover, as the C's linear MPCs are), and the status is IPOPT's."""
    d = design(cfg)
    twin = IpoptController(nmpc_problem(cfg, 20), max_iter=1, linear=ReferenceController(d))
    twin.reset()
    x, ref = np.zeros(12), np.array([-2.0, 0.0, 0.0, 0.0])
    r = twin.step(x, ref)
    alone = ReferenceController(d).step(x, ref)
    assert r.status[0] == st.MAX_ITER and twin.linear_in_control
    assert np.array_equal(r.u, alone.u)


# A tumbling state (rates of rad/s, 1.3 rad of roll, 10 m/s): 100 ADMM iterations do not converge.
TUMBLING = np.array([0.63, -0.66, 3.2, -1.35, 0.88, 0.0, 2.89, 10.43, 7.58, 0.0, 0.0, 0.0])


def test_rti_never_applies_an_unconverged_qp(cfg):
    """After one converged step of a 2 m move, an unconverged QP (MAX_ITER) applies the previous
    plan shifted one stage: exactly the command a rejected input gets at that step (the same
    plan), not hover and not the new iterate. The iterate is kept as the next warm start: the same
    state at the next step converges (measured: from the converged plan it does not in one step)."""
    c, N = NmpcC(cfg, "rti", "float", 20, handover=False), 20
    hover = np.full(4, nmpc_problem(cfg, N).us)
    x, ref = np.zeros(12), np.array([-2.0, 0.0, 0.0, 0.0])
    c.reset()
    assert c.step_raw(x, ref)[1]["status"] == st.SOLVED
    u_bad, info, _ = c.step_raw(np.full(12, np.nan), ref)
    assert info["status"] == st.BAD_INPUT and info["fallback"] == 1
    c.reset()
    c.step_raw(x, ref)
    u, info, _ = c.step_raw(TUMBLING, ref)
    assert info["status"] == st.MAX_ITER and info["fallback"] == 1, info
    assert np.array_equal(u, u_bad) and np.abs(u - hover).max() > 0.05
    u, info, _ = c.step_raw(TUMBLING, ref)
    assert info["status"] == st.SOLVED and info["fallback"] == 0 and _safe(u), info


def test_yaw_reference_is_taken_modulo_2pi(controller20, cfg):
    """SPEC's thrust direction does not depend on yaw, so a turn is the same whatever the heading:
    from 179° to a reference of -179° the first command equals that of 0° to 2° (to 1e-5: float
    rounding of the rti build), a small turn, not the 358° one (which saturates the yaw torque)."""
    c = controller20
    deg = np.pi / 180.0
    x = np.zeros(12)
    x[5] = 179.0 * deg
    c.reset()
    u_wrap = c.step(x, np.array([0.0, 0.0, 0.0, -179.0 * deg])).u
    c.reset()
    u_small = c.step(np.zeros(12), np.array([0.0, 0.0, 0.0, 2.0 * deg])).u
    hover = nmpc_problem(cfg, 20).us
    assert np.abs(u_wrap - u_small).max() <= 1e-5, (u_wrap, u_small)
    assert 1e-4 < np.abs(u_small - hover).max() < 0.2


@pytest.mark.parametrize("handover", [False, True], ids=["nmpc", "flight"])
def test_one_sample_of_delay_is_predicted(handover):
    """Scenario: t1_all_delay (the rotors get each command a sample late) on the seed plant, the NMPC's
    own model, the rti C (float) alone and as the flight controller (the linear MPCs predicting the
    delay too).
    Property: with [design] delay_steps = 1 the NMPC plans from the state the command in flight reaches
    and settles every axis within 8 s (measured 5.0 / 5.2 / 4.4 / 4.6 s; 4.8 / 5.0 / 4.2 / 4.4 s for
    t1_all without a delay); the same C planning from the measured state does not (measured: 50 m
    off, 1 rad of tilt)."""
    sc = load_scenario(SCENARIOS / "t1_all_delay.toml")
    assert sc.mismatch.delay_steps == 1
    for delay in (1, 0):
        c = load_config("delay", {"design": {"delay_steps": delay}})
        run = run_scenario(sc, NmpcC(c, "rti", "float", handover=handover),
                           dataclasses.replace(c.plant, model="seed"), c.Ts)
        m = compute_metrics(run)
        settled = all(s is not None and s <= 8.0 for s in m["settling_time_s"].values())
        assert settled == bool(delay), (delay, m["settling_time_s"])
        if delay:
            assert max(m["final_error"].values()) < 0.01 and m["status_counts"]["solved"] == 4 * len(run.t)


def test_a_delay_the_nmpc_cannot_predict_is_a_config_error():
    with pytest.raises(ConfigError, match=r"'design.delay_steps' = 1 with 'nmpc.solver' = 'sqp'"):
        NmpcC(load_config("delay"), "sqp", "double", 20, handover=False)
    with pytest.raises(ConfigError, match=r"'design.delay_steps' = 1 with 'nmpc.h' = 0.1 s"):
        nmpc_problem(load_config("delay", {"nmpc": {"h": 0.1}}))


def test_the_rigid_body_nmpc_flies_t1_all_on_mujoco():
    """Scenario: t1_all (2 m in x, y, z and 45 degrees at once) against MuJoCo's rigid body, the rti C
    (float), soft roll/pitch limits of 0.035 rad (weight 1000).
    Property: with [nmpc] model = "rigid" (R = Rz Ry Rx, the Euler-rate map) every axis settles within
    8 s and the tilt stays within the soft limit + 0.01 rad (measured 5.4 / 5.2 / 4.2 / 4.8 s, 0.0367
    rad); the seed model's NMPC, whose yaw never turns the thrust, settles no axis but z and yaw."""
    settled = {}
    for model in ("rigid", "seed"):
        c = load_config(overrides={"nmpc": {"model": model, "soft_angle_weight": 1000.0}})
        ctl = make_controller("nmpc", design(c), "float")
        m = fly("t1_all", ctl, design(c), "mujoco")[1]
        settled[model] = {a: s is not None and s <= 8.0 for a, s in m["settling_time_s"].items()}
        if model == "rigid":
            assert max(m["max_abs_roll_rad"], m["max_abs_pitch_rad"]) <= 0.035 + 0.01
            assert 0.0 <= m["rotor_min"] and m["rotor_max"] <= c.plant.u_max
    assert all(settled["rigid"].values()) and not (settled["seed"]["x"] or settled["seed"]["y"]), settled



@pytest.mark.parametrize("name, plant", [("t1_all", "mujoco"), ("d1_t1_all", "rigid")])
def test_the_nmpc_profile_settles_within_its_soft_limit_and_without_offset(name, plant):
    """configs/nmpc.toml (the rigid-body model, the EKF, soft roll/pitch limits of 0.03 rad, a 1 m
    reference governor; N = 50), the rti C (float). Scenarios: t1_all against MuJoCo's rigid body
    (issue 27's acceptance), and d1_t1_all (every rotor biased by -0.1) on the rigid body.
    Property: every axis settles within 8 s, roll and pitch stay within the soft limit + 0.01 rad,
    the rotors within their limits, every step solves, and every final position error is below
    1 cm (the EKF's disturbance estimate: without it the bias leaves 0.34 m, tests/test_nmpc_ekf.py).
    Measured: t1_all on MuJoCo 6.6 / 6.4 / 4.6 / 4.2 s, 0.0300 rad, at most 1.8 mm off; d1_t1_all
    6.6 / 6.4 / 4.4 / 4.4 s, 0.0303 rad, 1.8 mm."""
    c = load_config("nmpc")
    d = design(c)
    run, m = fly(name, make_controller("nmpc", d, "float"), d, plant)
    assert all(s is not None and s <= 8.0 for s in m["settling_time_s"].values()), m["settling_time_s"]
    assert max(m["max_abs_roll_rad"], m["max_abs_pitch_rad"]) <= c.nmpc.soft_angle_limit + 0.01
    assert 0.0 <= m["rotor_min"] and m["rotor_max"] <= c.plant.u_max
    assert m["status_counts"]["solved"] == 4 * len(run.t)
    assert max(m["final_error"][a] for a in ("x", "y", "z")) < 0.01, m["final_error"]

def test_the_command_in_flight_is_the_one_named_applied():
    """With one sample of delay, quad_nmpc_applied names the command in flight (what the flight
    controller calls after its linear MPCs flew a sample): the next step plans from the state that
    command takes the vehicle to, exactly as an NMPC without the delay handed that state (double
    builds, cold starts, to 1e-9); without the call the NMPC assumes hover and plans otherwise."""
    delayed = NmpcC(load_config("delay"), "rti", "double", 20, handover=False)
    plain = NmpcC(load_config("delay", {"design": {"delay_steps": 0}}), "rti", "double", 20, handover=False)
    x = np.zeros(12)
    x[IDX["px"]], x[IDX["vx"]], x[IDX["roll"]] = 0.5, 0.3, 0.02
    ref = np.array([0.0, 0.0, 0.0, 0.0])
    v = np.array([0.8, 0.6, 0.75, 0.65])                  # what another controller sent
    ahead = np.array(rk4(delayed.prob.plant, delayed.prob.h, delayed.prob.model)(x, v)).ravel()
    delayed.reset()
    delayed.lib.quad_nmpc_applied(delayed.ffi.new("quad_real[4]", list(v)))
    u = delayed.step(x, ref).u
    plain.reset()
    assert np.abs(u - plain.step(ahead, ref).u).max() < 1e-9
    delayed.reset()
    assert np.abs(u - delayed.step(x, ref).u).max() > 1e-3
