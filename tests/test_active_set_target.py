"""The linear MPC with the dual active-set solver on the Cortex-M4F target (issue 12, point 5): what
`quadmpc target --parts linear` (the default design, as configs/flight.toml flies it) and
`linear_active_set_10hz` (configs/flight_10hz.toml) write to results/target.json, against their targets. Instruction counts
are repeatable, so they are asserted."""
import subprocess
from pathlib import Path

import pytest
from quadmpc.codegen.config import load_config
from quadmpc.firmware_sim.host.linear import generated_dir
from quadmpc.firmware_sim.target import build, measure
from quadmpc.firmware_sim.target import toolchain as tools

pytestmark = pytest.mark.target

RAM_TARGET = 32 * 1024          # bytes: .data + .bss + measured stack (issue 12)
MEDIAN_TARGET = 100_000         # instructions per step at the median (issue 12; measured 93 k; the goal: 60 k)


@pytest.fixture(scope="module", params=["flight", "flight_10hz"])
def result(request):
    tools.ensure_toolchain()
    return measure.measure_linear_active_set(request.param)


def test_build_is_clean_and_needs_only_float_libm():
    tools.ensure_toolchain()
    fw = build.build_firmware(generated_dir(load_config(), "float"))      # the default's, degraded sensing on
    assert fw.warnings == ""
    out = subprocess.run([tools.NM, "-u", str(fw.library)], capture_output=True, text=True, check=True).stdout
    external = {line.split()[-1] for line in out.splitlines() if line.strip() and ":" not in line}
    own = {f"quad_qp_{a}" for a in ("x", "y", "z", "yaw")} | {f"quad_qp_{a}_degraded" for a in ("x", "y")}
    external -= own | {"quad_qp_solve"}   # its own objects
    assert external <= {"fmodf", "sqrtf", "memset", "memcpy"}, external


def test_steps_fit_the_targets(result):
    """Every step of P1, R1 and T1: median within 100 k instructions, max within the [target]
    budget, the PIL bit-identical to the host float build."""
    budget = load_config(Path(result["config"]).stem).target.budget_instructions
    ins = result["instructions_per_step"]
    assert ins["steps"] > 800
    assert ins["median"] <= MEDIAN_TARGET and ins["max"] <= budget
    p = result["parity_vs_host_float"]
    assert p["max_abs_du"] == 0.0 and p["steps_with_other_status"] == 0 and p["steps_with_other_iterations"] == 0


def test_every_axis_at_its_cap_fits_the_budget(result):
    """The profile's caps: a step posing every axis its hardest sampled QP runs x, y and z to their
    caps (measured), and yaw too at 10 Hz (cap 15; at 5 Hz it finishes below its 25 and is extended
    to it); within the budget, and the controller's RAM within 32 kB."""
    cfg = load_config(Path(result["config"]).stem)
    assert result["caps"] == cfg.active_set.max_iter
    assert result["measured_at_cap"] == {"x": True, "y": True, "z": True, "yaw": cfg.Ts == 0.1}
    assert result["every_axis_at_cap"] <= cfg.target.budget_instructions
    assert result["ram_bytes"] <= RAM_TARGET


@pytest.fixture(scope="module")
def crazyflie():
    tools.ensure_toolchain()
    return measure.measure_linear_active_set("crazyflie")


def test_the_crazyflie_fits_half_a_100_hz_period(crazyflie):
    """configs/crazyflie.toml on its STM32F405 (issue 26): every step of P1, R1 and T1 and every axis
    at its cap within half a 100 Hz period (840 k instructions; its 345-row x/y QPs fit through
    their factored terminal rows, codegen/active_set.py), RAM within 64 kB, the PIL bit-identical."""
    cfg = load_config("crazyflie")
    assert cfg.target.budget_instructions == 840e3
    assert crazyflie["caps"] == cfg.active_set.max_iter
    assert crazyflie["instructions_per_step"]["max"] <= cfg.target.budget_instructions
    assert crazyflie["every_axis_at_cap"] <= cfg.target.budget_instructions
    assert crazyflie["ram_bytes"] <= cfg.target.ram_bytes
    p = crazyflie["parity_vs_host_float"]
    assert p["max_abs_du"] == 0.0 and p["steps_with_other_status"] == 0 and p["steps_with_other_iterations"] == 0
