"""MuJoCo as an independent plant: its state in the project's conventions, open-loop rollouts that
agree with the Python rigid body (SPEC §1: 1e-6; issue 25: 1e-5), the disturbances, the lag, a
user's own MJCF, and the same runner, metrics and trajectory files."""
import dataclasses
import json

import numpy as np
import pytest
from quadmpc.codegen.config import ConfigError, load_config
from quadmpc.codegen.model import IDX, dynamics_numpy, hover_input, trim
from quadmpc.codegen.resources import CAMPAIGNS
from quadmpc.firmware_sim.cli import main
from quadmpc.firmware_sim.controllers import make_controller
from quadmpc.firmware_sim.loop.campaign import CampaignError, load_campaign, run_campaign
from quadmpc.firmware_sim.loop.disturbances import Gust, Mismatch, RotorFault
from quadmpc.firmware_sim.loop.mujoco_plant import MujocoPlant, mjcf_for
from quadmpc.firmware_sim.loop.plant import Plant, make_plant
from quadmpc.firmware_sim.loop.runner import CSV_HEADER, fly
from scipy.integrate import solve_ivp

TS = 0.2
SAMPLES = 25        # 5 s


def plant_config(model, **changes):
    return dataclasses.replace(load_config().plant, model=model, **changes)


def rollout(plant, x0, commands):
    """States (len(commands) + 1, state_size) of `plant` from x0 (12,), commands (K, 4) held per sample."""
    x = plant.initial_state(x0)
    xs = [x]
    for k, u in enumerate(commands):
        x = plant.step(x, u, k * plant.Ts)
        xs.append(x)
    return np.array(xs)


def perturbations(seed=3):
    """Hover plus uniform draws within 3 % of the rotor range [0, 1.5] on each rotor, per sample (K, 4)."""
    p = load_config().plant
    return hover_input(p) + np.random.default_rng(seed).uniform(-0.045, 0.045, (SAMPLES, 4))


# yawing at 0.6 rad/s from 2 rad: the heading passes pi (the yaw is reported unwrapped) and turns
# by 3 rad in all, so the order of the rotations shows
X0 = np.zeros(12)
X0[IDX["yaw"]], X0[IDX["wz"]] = 2.0, 0.6


def differences(a, b):
    """(largest position difference m, largest angle difference rad) of two rollouts."""
    return np.abs(a[:, 9:12] - b[:, 9:12]).max(), np.abs(a[:, 3:6] - b[:, 3:6]).max()


def test_the_state_is_in_the_project_conventions():
    # Rotors off, 0.2 s of free fall from yaw 90 deg with a roll rate and a world-x velocity. The
    # free joint's angular velocity is in the body frame: a body-x rate at yaw 90 deg rolls the
    # vehicle (it would pitch it, were it the world's). Its linear velocity is in the world frame.
    p = plant_config("mujoco")
    x0 = np.zeros(12)
    x0[IDX["yaw"]], x0[IDX["wx"]], x0[IDX["vx"]] = np.pi / 2, 0.1, 1.0
    x = MujocoPlant(p, TS).step(x0, np.zeros(4))
    expected = x0.copy()
    expected[IDX["roll"]] = 0.1 * TS              # about one principal axis: no gyroscopic coupling
    expected[IDX["vz"]] = -p.gravity * TS
    expected[IDX["px"]] = 1.0 * TS
    expected[IDX["pz"]] = -p.gravity * TS ** 2 / 2
    np.testing.assert_allclose(x, expected, rtol=0, atol=1e-12)


def test_hover_stays_hover():
    p = plant_config("mujoco")
    xs, us = trim(p)
    xs[IDX["yaw"]] = 0.7
    np.testing.assert_allclose(rollout(MujocoPlant(p, TS), xs, [us] * 5)[-1], xs, rtol=0, atol=1e-13)


def test_open_loop_rollouts_agree_with_the_rigid_body():
    """Issue 25's cross-check: random rotor perturbations around hover, 5 s, no drag, no lag."""
    commands = perturbations()
    ours = rollout(Plant(plant_config("rigid"), TS), X0, commands)
    engine = rollout(MujocoPlant(plant_config("mujoco"), TS), X0, commands)
    # the flight moved: it yawed past pi and tilted, drifted metres
    assert ours[:, IDX["yaw"]].max() > np.pi + 1 and np.abs(ours[:, 3:5]).max() > 0.03
    assert np.abs(ours[-1, 9:11]).max() > 1.0
    position, angle = differences(ours, engine)
    print(f"MuJoCo vs the rigid body over 5 s: {position:.2e} m, {angle:.2e} rad")
    assert position < 1e-8 and angle < 1e-8          # SPEC §1: 1e-6
    # Both are RK4; an adaptive high-order solution of the rigid body's ODE tells whose error that
    # is: MuJoCo's 1 ms steps are far closer to it than the plant's 10 ms substeps.
    f = dynamics_numpy(plant_config("rigid"), "rigid")
    x, exact = X0, [X0]
    for u in commands:
        x = solve_ivp(lambda t, x: f(x, u), (0.0, TS), x, method="DOP853", rtol=1e-12, atol=1e-13).y[:, -1]
        exact.append(x)
    exact = np.array(exact)
    assert max(differences(engine, exact)) < 1e-12
    # and the check discriminates: the seed model, whose thrust ignores the yaw, is far off
    seed = rollout(Plant(plant_config("seed"), TS), X0, commands)
    assert min(differences(seed, engine)) > 1e-2


def test_disturbances_act_alike():
    # Mismatch of mass, inertia and rotor gains, a rotor bias (clipped), a gust, a rotor fault:
    # evaluated at each integration step's midpoint by both, switching on control samples.
    kwargs = dict(rotor_bias=-0.02,
                  mismatch=Mismatch(mass=1.1, inertia=(1.1, 0.9, 1.05), rotor_gain=(1.03, 1.0, 0.97, 1.0)),
                  gusts=(Gust(t_s=1.0, duration_s=1.0, force=(3.0, -2.0, 1.0)),),
                  rotor_faults=(RotorFault(t_s=3.0, rotor=2, efficiency=0.8),))
    commands = perturbations(seed=4)
    commands[0, 0] = 0.0        # clipped to u_min after the bias
    ours = rollout(Plant(plant_config("rigid"), TS, **kwargs), X0, commands)
    engine = rollout(MujocoPlant(plant_config("mujoco"), TS, **kwargs), X0, commands)
    assert max(differences(ours, engine)) < 1e-8
    undisturbed = rollout(MujocoPlant(plant_config("mujoco"), TS), X0, commands)
    assert min(differences(undisturbed, engine)) > 1e-2


def test_motor_lag_is_the_engine_s_filter_actuator():
    # The plant's exact rotor lag against MuJoCo's first-order filter actuators (their activations).
    # The plant's RK4 now sees rotor outputs that move within each 10 ms substep (a fifth of tau),
    # so it is the less accurate of the two here, yet well within SPEC §1's 1e-6.
    commands = perturbations(seed=5)
    ours = rollout(Plant(plant_config("rigid", motor_time_constant_s=0.05), TS), X0, commands)
    plant = MujocoPlant(plant_config("mujoco", motor_time_constant_s=0.05), TS)
    assert plant.state_size == 16 and 'dyntype="filter" dynprm="0.05"' in mjcf_for(plant.config)
    engine = rollout(plant, X0, commands)
    assert max(differences(ours, engine)) < 1e-6
    np.testing.assert_allclose(engine[:, 12:], ours[:, 12:], rtol=0, atol=1e-10)
    instant = rollout(MujocoPlant(plant_config("mujoco"), TS), X0, commands)
    assert differences(instant, engine)[0] > 1e-3


USER_MJCF = """<mujoco model="my quad">
  <option timestep="0.0007" gravity="0 0 -9.81" integrator="RK4"/>
  <worldbody>
    <body name="frame" pos="0 0 0">
      <freejoint/>
      <inertial pos="0 0 0" mass="8" diaginertia="10 10 15"/>
      <geom type="box" size="0.25 0.25 0.05" contype="0" conaffinity="0"/>
      <site name="back" pos="-0.2 0 0"/>
      <site name="right" pos="0 -0.2 0"/>
      <site name="front" pos="0.2 0 0"/>
      <site name="left" pos="0 0.2 0"/>
    </body>
  </worldbody>
  <actuator>
    <motor name="m_right" site="right" gear="0 0 28 0 0 -11"/>
    <motor name="m_back" site="back" gear="0 0 28 0 0 11"/>
    <motor name="m_left" site="left" gear="0 0 28 0 0 -11"/>
    <motor name="m_front" site="front" gear="0 0 28 0 0 11"/>
  </actuator>
</mujoco>
"""


def test_a_user_s_own_mjcf_flies_by_its_actuator_names(tmp_path):
    # the same vehicle written by hand: other names, actuators in another order, a collision-free
    # geom, a timestep that does not divide Ts (shrunk to one that does)
    (tmp_path / "my_quad.xml").write_text(USER_MJCF)
    (tmp_path / "my.toml").write_text('[plant]\nmodel = "mujoco"\nmjcf = "my_quad.xml"\n'
                                      'mjcf_actuators = ["m_front", "m_left", "m_back", "m_right"]\n')
    p = load_config(tmp_path / "my.toml").plant
    assert p.mjcf == str(tmp_path / "my_quad.xml")      # beside the config that names it
    plant = make_plant(p, TS)
    assert isinstance(plant, MujocoPlant) and plant.substeps == 286 and plant.model.opt.timestep == TS / 286
    commands = perturbations()
    ours = rollout(Plant(plant_config("rigid"), TS), X0, commands)
    assert max(differences(ours, rollout(plant, X0, commands))) < 1e-8
    wrong = dataclasses.replace(p, mjcf_actuators=("m_front", "m_left", "m_back", "m_top"))
    with pytest.raises(ConfigError, match="no actuator 'm_top'.*m_right"):
        MujocoPlant(wrong, TS)


def test_what_the_engine_cannot_fly_is_refused(tmp_path):
    with pytest.raises(ConfigError, match="drag_linear/drag_quadratic.*Python plants"):
        MujocoPlant(plant_config("mujoco", drag_linear=(0.1, 0.0, 0.0)), TS)
    two = USER_MJCF.replace('<worldbody>', '<worldbody><body name="ball"><freejoint/><geom size="0.1"/></body>')
    (tmp_path / "two.xml").write_text(two)
    with pytest.raises(ConfigError, match="one free body.*2 free joints"):
        MujocoPlant(plant_config("mujoco", mjcf=str(tmp_path / "two.xml")), TS)


def test_an_unusable_state_becomes_nan(tmp_path, monkeypatch, capfd):
    # MuJoCo resets a simulation whose velocity is beyond use; the plant reports NaN instead of
    # a vehicle teleported home, and MuJoCo's warning leaves no log file behind
    monkeypatch.chdir(tmp_path)
    x0 = np.zeros(12)
    x0[IDX["vx"]] = 1e11
    x = MujocoPlant(plant_config("mujoco"), TS).step(x0, np.full(4, 0.7))
    assert x.shape == (12,) and np.isnan(x).all()
    assert not list(tmp_path.iterdir()) and "WARNING" not in capfd.readouterr().out


def test_sil_flies_mujoco_through_the_same_runner(tmp_path, default_design):
    # the CLI's --plant mujoco against the rigid body in the same loop: the same files, the
    # same flight to within the plants' agreement
    out = tmp_path / "sil"
    assert main(["sil", "t1_x", "--controller", "python", "--plant", "mujoco", "--out", str(out)]) == 0
    m = json.loads((out / "metrics.json").read_text())
    assert m["plant"] == "mujoco"
    lines = (out / "trajectory.csv").read_text().splitlines()
    assert lines[0] == CSV_HEADER and len(lines) == 1 + m["steps"]
    data = np.loadtxt(out / "trajectory.csv", delimiter=",", skiprows=1)
    run, rigid = fly("t1_x", make_controller("python", default_design), default_design, "rigid")
    assert rigid["plant"] == "rigid" and m["settling_time_s"] == rigid["settling_time_s"]
    np.testing.assert_allclose(data[:, 1:13], run.x, rtol=0, atol=1e-7)


def test_a_campaign_flies_mujoco(tmp_path):
    text = (CAMPAIGNS / "t1_nominal_c.toml").read_text()
    path = tmp_path / "mj.toml"
    path.write_text(text.replace("runs = 1000", "runs = 2").replace('controller = "c"', 'controller = "python"')
                    .replace("[dispersion]", 'plant = "mujoco"\nduration_s = 2.0\n[dispersion]'))
    c = load_campaign(path)
    assert c.plant == "mujoco" and c.controller == "python"
    summary = run_campaign(c, tmp_path / "out", workers=1, progress=False)
    assert summary["plant"] == "mujoco" and summary["runs"] == 2
    records = [json.loads(line) for line in (tmp_path / "out" / "runs.jsonl").read_text().splitlines()]
    assert [r["metrics"]["plant"] for r in records] == ["mujoco", "mujoco"]
    path.write_text(path.read_text().replace('plant = "mujoco"', 'plant = "mujuco"'))
    with pytest.raises(CampaignError, match="'plant' = 'mujuco'; allowed: seed, rigid, mujoco"):
        load_campaign(path)
