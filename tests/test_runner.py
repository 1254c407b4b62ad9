"""The closed-loop harness: protocol calls, recorded arrays and output files (not a controller test)."""
import csv
import json

import numpy as np
import pytest
import scipy.linalg
from quadmpc.codegen.config import load_config
from quadmpc.codegen.model import IDX, decompose, merge
from quadmpc.codegen.resources import SCENARIOS
from quadmpc.firmware_sim.loop.metrics import compute_metrics
from quadmpc.firmware_sim.loop.runner import CSV_HEADER, run_scenario, write_outputs
from quadmpc.firmware_sim.loop.scenario import load_scenario
from quadmpc.firmware_sim.protocol import StepResult

HEADER = ("t,wx,wy,wz,roll,pitch,yaw,vx,vy,vz,px,py,pz,ref_px,ref_py,ref_pz,ref_yaw,"
          "u1,u2,u3,u4,status_x,status_y,status_z,status_yaw,"
          "meas_wx,meas_wy,meas_wz,meas_roll,meas_pitch,meas_yaw,meas_vx,meas_vy,meas_vz,meas_px,meas_py,meas_pz,"
          "d_hat")


class ZLqr:
    """Saturated LQR on the z subsystem only (Q = I, R = 5); the other axes get no input."""

    def __init__(self, plant, Ts):
        z = decompose(plant, Ts)["z"]
        P = scipy.linalg.solve_discrete_are(z.A, z.B, np.eye(2), 5.0 * np.eye(1))
        self.K = -np.linalg.solve(5.0 + z.B.T @ P @ z.B, z.B.T @ P @ z.A)   # v = K (x - x_ref)
        self.plant = plant
        self.calls = []

    def reset(self):
        self.calls.append("reset")

    def set_estimator(self, enabled):
        self.calls.append(("estimator", enabled))

    def step(self, x, ref):
        self.calls.append("step")
        err = np.array([x[IDX["vz"]], x[IDX["pz"]] - ref[2]])
        v = float(np.clip(self.K @ err, -0.2, 0.3)[0])
        u = merge(self.plant, {"x": 0.0, "y": 0.0, "z": v, "yaw": 0.0})
        return StepResult(u=u, status=np.zeros(4, dtype=int), iterations=np.full(4, 7),
                          d_hat=0.0, solve_time_c_us=None)


@pytest.fixture(scope="module")
def flown(tmp_path_factory):
    config = load_config()
    scenario = load_scenario(SCENARIOS / "r1_z_pos.toml")
    controller = ZLqr(config.plant, config.Ts)
    run = run_scenario(scenario, controller, config.plant, config.Ts)
    metrics = compute_metrics(run)
    outdir = tmp_path_factory.mktemp("r1_z_pos")
    write_outputs(run, metrics, outdir)
    return scenario, controller, run, outdir


def test_runner_resets_then_sets_the_estimator_then_steps_once_per_sample(flown):
    _, controller, _, _ = flown
    assert controller.calls[:2] == ["reset", ("estimator", True)]     # the scenario says nothing: on
    assert controller.calls[2:] == ["step"] * 50             # 10 s at Ts = 0.2


def test_run_records_the_state_before_each_step(flown):
    scenario, _, run, _ = flown
    assert run.x.shape == (50, 12) and run.u.shape == (50, 4) and run.status.shape == (50, 4)
    np.testing.assert_array_equal(run.t, np.arange(50) * 0.2)
    np.testing.assert_array_equal(run.x[0], scenario.x0_vector())
    np.testing.assert_array_equal(run.ref, np.zeros((50, 4)))
    assert np.all(np.isnan(run.solve_time_c_us)) and np.all(run.solve_time_us > 0)
    # the harness closes the loop: the descent from 2 m has started after one second
    assert run.x[5, IDX["pz"]] < 1.9


def test_trajectory_csv_has_the_agreed_header_and_one_row_per_step(flown):
    _, _, run, outdir = flown
    assert CSV_HEADER == HEADER
    with open(outdir / "trajectory.csv", newline="") as f:
        rows = list(csv.reader(f))
    assert ",".join(rows[0]) == HEADER
    assert len(rows) == 1 + 50
    data = np.array(rows[1:], dtype=float)
    # floats written at repr precision: the file reproduces the arrays bit for bit
    np.testing.assert_array_equal(data[:, 0], run.t)
    np.testing.assert_array_equal(data[:, 1:13], run.x)
    np.testing.assert_array_equal(data[:, 17:21], run.u)
    assert all(r[24] == "0" for r in rows[1:])
    # a perfect loop: the measured columns are the true state, to the bit
    np.testing.assert_array_equal(data[:, 25:37], run.x)
    np.testing.assert_array_equal(data[:, 37], run.d_hat)


def test_metrics_json_has_every_agreed_key(flown):
    _, _, _, outdir = flown
    m = json.loads((outdir / "metrics.json").read_text())
    for key in ("settling_time_s", "final_error", "max_abs_roll_rad", "max_abs_pitch_rad",
                "rotor_min", "rotor_max", "solve_time_us", "status_counts",
                "status_counts_per_axis", "steps", "iterations", "unsolved_fraction",
                "fallback_count", "glitches_rejected", "finite"):
        assert key in m, key
    for key in ("settling_time_s", "final_error", "iterations", "status_counts_per_axis"):
        assert set(m[key]) == {"x", "y", "z", "yaw"}, key
    assert set(m["solve_time_us"]) == {"median", "p99", "max"}
    assert m["steps"] == 50 and m["status_counts"]["solved"] == 200
    assert m["iterations"]["z"] == {"median": 7.0, "p99": 7.0, "max": 7.0}
    assert m["solve_time_c_us"] is None
    assert (m["unsolved_fraction"], m["fallback_count"], m["glitches_rejected"], m["finite"]) == (0.0, 0, 0, True)
