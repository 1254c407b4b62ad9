"""Issue 25 item 4: the disturbance estimates run unless a scenario or the C API asks them off (a
real controller cannot know the plant's bias), and with them the linear MPCs are offset-free under
rotor-gain mismatch on real physics: the generated C (float; the default config with x/y in the
heading frame, which a rigid body needs once the yaw moves) on the rigid body and on MuJoCo, from
hover and after T1 all, every axis to within 1 mm (1e-3 rad in yaw)."""
import dataclasses

import numpy as np
import pytest
from quadmpc.codegen.config import AXES, load_config
from quadmpc.codegen.design import design
from quadmpc.firmware_sim.controllers import make_controller
from quadmpc.firmware_sim.loop.disturbances import Mismatch
from quadmpc.firmware_sim.loop.runner import fly
from quadmpc.firmware_sim.loop.scenario import ConstantReference, load_scenario

FINAL_ERROR_MAX = 1e-3      # m, rad
# Without the estimate every pattern below ends 5 mm or more off on some axis (measured: 7.8 mm to
# 0.11 m), so the flights tell an offset from none.
OFFSET_WITHOUT_MIN = 5e-3

# SPEC §7's rotor-gain mismatch, +-5 %, on any rotors. Rotors 1..4 sit at front, left, back, right
# and spin alternately, so each pattern loads the axes differently.
GAINS = {
    "rotor 1 +5 %": (1.05, 1.0, 1.0, 1.0),          # thrust, pitch and yaw torque at once
    "rotors 1, 2 -5 %": (0.95, 0.95, 1.0, 1.0),     # adjacent: thrust, roll and pitch, no yaw torque
    "rotors 1, 3 -5 %": (0.95, 1.0, 0.95, 1.0),     # opposite: thrust and yaw torque, no tilt
    "alternating": (1.05, 0.95, 1.05, 0.95),        # a yaw torque alone
    "issue 25": (1.05, 1.0, 0.96, 1.0),             # the flight "auto" left 0.107 m off in x
    "random": tuple(np.random.default_rng(25).uniform(0.95, 1.05, 4)),
}

# The slowest filter pole is 0.87 per sample (a time constant of 1.5 s), but the loop removes the
# offset no faster than it settles (x and y: 5.4 s). Measured, the last sample outside 1 mm is at
# 9.8 s from hover and at 13.0 s after T1 all (the worst patterns); 5 s and more beyond those, the
# final errors are 4e-5 or less.
STARTS = {"hover": 15.0, "t1_all": 20.0}     # s


@pytest.fixture(scope="module")
def flown():
    """flown(start, plant, pattern, estimator=True) -> metrics of the float C, each flown once."""
    d = design(load_config(overrides={"design": {"xy_frame": "heading"}}))
    controller = make_controller("c", d, "float")
    t1_all = load_scenario("t1_all")     # says nothing of the estimator: what it flies is the default
    base = {"t1_all": t1_all,
            "hover": dataclasses.replace(t1_all, name="hover", ref_signal=ConstantReference((0.0,) * 4))}
    cache = {}

    def get(start, plant, pattern, estimator=True):
        key = (start, plant, pattern, estimator)
        if key not in cache:
            sc = dataclasses.replace(base[start], duration_s=STARTS[start],
                                     mismatch=Mismatch(rotor_gain=GAINS[pattern]))
            if not estimator:       # switched off through the C API, quad_mpc_set_estimator
                sc = dataclasses.replace(sc, estimator="off")
            cache[key] = fly(sc, controller, d, plant)[1]
        return cache[key]
    return get


@pytest.mark.parametrize("pattern", GAINS)
@pytest.mark.parametrize("start", STARTS)
@pytest.mark.parametrize("plant", ("rigid", "mujoco"))
def test_offset_free_under_rotor_gain_mismatch(flown, plant, start, pattern):
    m = flown(start, plant, pattern)
    error = m["final_error"]
    print(f"{plant} {start} {pattern}: final error " + ", ".join(f"{a} {error[a]:.1e}" for a in AXES))
    assert max(error.values()) < FINAL_ERROR_MAX, error
    assert max(flown(start, plant, pattern, estimator=False)["final_error"].values()) > OFFSET_WITHOUT_MIN
