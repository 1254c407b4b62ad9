"""The rti NMPC at SPEC §4's horizon N = 50 on the Cortex-M4F within the [target] budget (issue 27,
item 5): what `quadmpc target --parts nmpc_50` (the default's NMPC as configs/nmpc_target.toml caps
it) writes to results/target.json, against the budget. Instruction counts are repeatable, so they
are asserted."""
import pytest
from quadmpc.codegen.config import load_config
from quadmpc.firmware_sim.target import measure
from quadmpc.firmware_sim.target import toolchain as tools

pytestmark = pytest.mark.target

# Largest |du| against the host float build, same states in: newlib's and glibc's sinf differ in the
# last bits (measured 7.2e-7 on n1_path), as at N = 20 (tests/test_target.py).
NMPC_PARITY = 1e-6


@pytest.fixture(scope="module")
def result():
    tools.ensure_toolchain()
    return measure.measure_nmpc_50()


@pytest.fixture(scope="module")
def target():
    return load_config(measure.NMPC_TARGET).target


def test_it_is_the_default_nmpc_at_n_50(result):
    """The problem the acados comparison measures, at its own horizon, with only the ADMM's caps,
    penalty and tolerances changed."""
    assert result["N"] == 50 == load_config().nmpc.N
    assert load_config(measure.NMPC_TARGET).nmpc.model == load_config().nmpc.model
    assert result["caps"] == {"qp_max_iter": 16, "qp_rho_updates": 0}


def test_every_n1_step_fits_the_budget_and_solves(result, target):
    """n1_x, n1_diag and n1_path in closed loop on the target: every step within the budget, and
    every QP converged within the caps (no step falls back to the shifted plan)."""
    assert result["instructions_per_step"]["scenarios"] == ["n1_x", "n1_diag", "n1_path"]
    assert result["instructions_per_step"]["max"] <= target.budget_instructions
    assert result["steps_over_budget"] == 0
    assert result["steps_solved"] == 1.0


def test_a_step_forced_to_its_caps_fits_the_budget(result, target):
    """Every N1 state stepped with tolerances no QP reaches: 16 ADMM iterations each, the most a
    step can cost, at the optimization level the NMPC is built at (-O3, toolchain.py)."""
    assert result["every_step_at_cap"]["max"] <= target.budget_instructions
    assert result["cflags"][0] == tools.NMPC_OPT


def test_the_ram_fits(result, target):
    """.data + .bss + the measured stack within the [target] RAM (64 kB)."""
    assert result["ram_bytes"] <= target.ram_bytes


def test_the_pil_matches_the_host_float_build(result):
    """Same states in: the same status and ADMM iterations at every step, rotor commands within
    NMPC_PARITY."""
    for name, s in result["scenarios"].items():
        p = s["parity_vs_host_float"]
        assert p["steps_with_other_status"] == 0, name
        assert p["steps_with_other_iterations"] == 0, name
        assert p["max_abs_du"] <= NMPC_PARITY, name
