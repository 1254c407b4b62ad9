"""The Cortex-M4F target: build hygiene and footprint (static, from the objects and the image), and
the firmware on qemu-system-arm: stack high-water mark, instruction counting, parity with the host
float build and SPEC §5 in the loop. The hygiene and memory map tests run on both images: the
linear controller with OSQP and the rti NMPC at N = 20 (float); the NMPC also in lockstep with its host
float build.

The cross toolchain and QEMU are installed from Debian when missing (quadmpc.firmware_sim.target.toolchain
.ensure_toolchain, the same step as `make target`), so nothing here is skipped.
Budgets: the linear controller's RAM (.data + .bss + measured stack) within 64 kB, the NMPC's
within the 128 kB SRAM; the stack high-water mark of a control step within STACK_BUDGET (the
linker script reserves twice that for the linear controller; the NMPC needs more, still inside
the reservation).
"""
import os
import re
import shutil
import subprocess

import numpy as np
import pytest
from conftest import SCENARIOS
from quadmpc.codegen.config import load_config
from quadmpc.codegen.design import design
from quadmpc.codegen.emit_nmpc import real_cflags
from quadmpc.codegen.model import IDX
from quadmpc.firmware_sim.host.linear import CController, generated_dir
from quadmpc.firmware_sim.host.nmpc import NmpcC
from quadmpc.firmware_sim.loop.metrics import compute_metrics
from quadmpc.firmware_sim.loop.plant import Plant
from quadmpc.firmware_sim.loop.runner import run_scenario
from quadmpc.firmware_sim.loop.scenario import MPC_PATH_CORNERS, load_scenario
from quadmpc.firmware_sim.target import build, footprint, measure, qemu
from quadmpc.firmware_sim.target import toolchain as tools

pytestmark = pytest.mark.target

# bytes per image: the whole controller's RAM, and the high-water mark of main + one step
RAM_BUDGET = {"linear": load_config().target.ram_bytes, "nmpc": tools.RAM[1]}
STACK_BUDGET = {"linear": 1024, "nmpc": 1536}
ANGLE_BOUND = 0.035 + 1e-4      # rad, as tests/test_scenarios.py
UNSOLVED = 2                    # axis steps of a scenario that may fall back, as tests/test_scenarios.py
# What the controller's objects may take from outside themselves: float libm calls (linear: yaw
# modulo 2 pi, the heading frame's square root; NMPC: the model's trigonometry, the Cholesky's square
# root, the yaw wrap) and the compiler's block helpers.
ALLOWED_EXTERNALS = {"linear": {"fmodf", "sqrtf", "memset", "memcpy"},
                     "nmpc": {"sinf", "cosf", "sqrtf", "ceilf", "memset", "memcpy", "memmove"}}
# Largest |du| of the NMPC on the target against the host float build, same states in: measured
# 3.6e-7 on n1_x and n1_path (make target), i.e. a few float ulps.
NMPC_PARITY = 1e-6


@pytest.fixture(scope="module")
def toolchain():
    tools.ensure_toolchain()


@pytest.fixture(scope="module")
def osqp_design():
    """The default design with OSQP (configs/osqp.toml): its OSQP workspaces, PIL and SysTick; the
    default's active set on the target is tests/test_active_set_target.py."""
    return design(load_config("osqp"))


@pytest.fixture(scope="module")
def gen_dir(osqp_design):
    return generated_dir(osqp_design.config, "float")


@pytest.fixture(scope="module")
def firmware(toolchain, gen_dir):
    return build.build_firmware(gen_dir)


@pytest.fixture(scope="module")
def nmpc_host(osqp_design):
    """The host float rti build at N = 20 (gcc -O2 -ffp-contract=off), generated into build/."""
    return NmpcC(osqp_design.config, "rti", "float", measure.NMPC_N, handover=False)


@pytest.fixture(scope="module")
def nmpc_firmware(toolchain, nmpc_host):
    """The target image of the very sources the host build was made from."""
    return build.build_firmware(nmpc_host.folder)


@pytest.fixture(params=("linear", "nmpc"))
def image(request):
    """Each target image in turn: the linear controller, the rti NMPC at N = 20."""
    return request.getfixturevalue("firmware" if request.param == "linear" else "nmpc_firmware")


@pytest.fixture(scope="module")
def nmpc_lockstep(nmpc_firmware, nmpc_host, osqp_design):
    """n1_x flown by the host float rti build, the PIL fed the same states; then stack_probe."""
    with qemu.PILController(nmpc_firmware) as target:
        run = measure.lockstep(target, nmpc_host, osqp_design, "n1_x")
        stack = measure.stack_probe(target)
    return run, stack


@pytest.fixture(scope="module")
def lockstep_runs(firmware, gen_dir, osqp_design):
    """P1 and D1 flown by the host float build, the PIL fed the same states; then the paths a
    closed loop may not reach, and the stack high-water mark after all of them."""
    host = CController(gen_dir)
    with qemu.PILController(firmware) as target:
        runs = {name: measure.lockstep(target, host, osqp_design, name) for name in ("p1_path", "d1_path")}
        stack = measure.stack_probe(target)
    return runs, stack


@pytest.fixture(scope="module")
def pil_fly(firmware, osqp_design):
    """pil_fly(scenario) -> (run, metrics): the scenario flown in closed loop by the PIL."""
    cache = {}
    with qemu.PILController(firmware) as target:
        def _fly(name):
            if name not in cache:
                sc = load_scenario(SCENARIOS / f"{name}.toml")
                run = run_scenario(sc, target, osqp_design.config.plant, osqp_design.config.Ts)
                cache[name] = run, compute_metrics(run)
            return cache[name]
        yield _fly


def _tool(*cmd) -> str:
    return subprocess.run(cmd, capture_output=True, text=True, check=True).stdout


def test_build_is_warning_free(image):
    """Everything compiles without a diagnostic, -Wdouble-promotion included (our own C with
    -Werror): no float silently computed in double. The NMPC's own flags are among them."""
    assert "-Wdouble-promotion" in image.cflags
    assert set(real_cflags("float")) <= set(image.cflags)
    assert image.warnings == ""


def test_controller_objects_reference_no_heap_stdio_or_soft_double(image):
    """The generated library (linear: OSQP, workspaces, glue; NMPC: glue, CasADi model)
    references no malloc/free/printf, no soft-double routine and nothing outside itself but
    ALLOWED_EXTERNALS."""
    undefined = set(_tool(tools.NM, "-u", str(image.library)).split()) - {"U"}
    undefined = {s for s in undefined if not s.endswith(":")}
    defined = {line.split()[-1] for line in _tool(tools.NM, "--defined-only", str(image.library)).splitlines()
               if len(line.split()) == 3}
    external = undefined - defined
    assert not {"malloc", "calloc", "realloc", "free", "printf", "puts", "sprintf"} & external
    assert not [s for s in external if s.startswith("__aeabi_d")]
    assert external <= ALLOWED_EXTERNALS[image.controller], external


def test_controller_objects_make_no_system_calls(image):
    """No semihosting (bkpt) or supervisor call (svc) in the controller's code: only the firmware
    main talks to the host."""
    code = _tool(tools.OBJDUMP, "-d", str(image.library))
    assert not re.search(r"\t(bkpt|svc)\b", code)


def test_image_links_no_soft_double_and_no_heap(image):
    symbols = {line.split()[-1] for line in _tool(tools.NM, str(image.elf)).splitlines()}
    assert not [s for s in symbols if s.startswith("__aeabi_d")]
    assert not {"malloc", "free", "_sbrk", "printf"} & symbols


def test_image_fits_the_memory_map(image):
    """Vector table at the start of flash, every section inside flash or main SRAM (the CCM is not
    used), and the controller's static RAM leaves room for its stack within RAM_BUDGET."""
    sections = footprint.section_extents(image.elf)
    assert sections[".isr_vector"][0] == tools.FLASH[0]
    for name, (address, size) in sections.items():
        region = tools.FLASH if address < tools.RAM[0] else tools.RAM
        assert region[0] <= address and address + size <= region[0] + region[1], name
    # .data is stored in flash too, right after the other flash sections
    flash_end = max(a + n for a, n in sections.values() if a < tools.RAM[0]) + sections[".data"][1]
    assert flash_end <= tools.FLASH[0] + tools.FLASH[1]
    fp = footprint.footprint(image, STACK_BUDGET[image.controller])
    assert fp["ram_bytes"] <= RAM_BUDGET[image.controller]
    components = {"linear": {"osqp", "glue", "workspace_x", "workspace_y", "workspace_z", "workspace_yaw"},
                  "nmpc": {"glue", "model"}}
    assert set(fp["objects"]) == components[image.controller]


@pytest.mark.parametrize("formulation, limit_kb", [("hard", 24), ("soft", 28)])
def test_an_integrators_build_keeps_ram_small(toolchain, formulation, limit_kb, tmp_path):
    """A generated folder built as docs/target.md tells an integrator (its own Makefile, the cross
    compiler, no linker script of ours): the objects' .data + .bss stay small, since every
    read-only array is const (OSQP's workspace matrices, KKT factor, rho and scaling included: 89 kB
    of RAM while they were not). Bounds from the measurement: the hard formulation's QPs hold
    20.0 kB; the default soft angle bounds add 19 slacks and 57 rows to the x and y QPs (26.7 kB).
    const is right only while OSQP is generated in embedded mode 1 (vectors updated, matrices
    fixed)."""
    cfg = load_config("osqp", overrides={"soft_constraints": {"enabled": formulation == "soft"}})
    gen_dir = generated_dir(cfg, "float")
    configure = (gen_dir / "osqp" / "osqp_configure.h").read_text()
    assert re.search(r"^#define OSQP_EMBEDDED_MODE 1$", configure, re.M)
    copy = tmp_path / "generated"
    shutil.copytree(gen_dir, copy)
    flags = "-O2 -mcpu=cortex-m4 -mthumb -mfloat-abi=hard -mfpu=fpv4-sp-d16 -fsingle-precision-constant"
    subprocess.run(["make", "-s", "-C", str(copy), "CC=arm-none-eabi-gcc", "AR=arm-none-eabi-ar",
                    f"CFLAGS={flags}"], check=True, capture_output=True)
    sizes = _tool(tools.SIZE, "-t", str(copy / "build" / "libquad_mpc.a")).splitlines()[-1].split()
    data, bss = int(sizes[1]), int(sizes[2])
    assert data + bss <= limit_kb * 1024, (data, bss)


def test_stack_high_water_mark_within_budget(lockstep_runs, firmware):
    _, (used, size) = lockstep_runs
    assert 0 < used <= STACK_BUDGET["linear"] <= size // 2
    assert footprint.footprint(firmware, used)["ram_bytes"] <= RAM_BUDGET["linear"]


def test_nmpc_stack_high_water_mark_within_budget(nmpc_lockstep, nmpc_firmware):
    _, (used, size) = nmpc_lockstep
    assert 0 < used <= STACK_BUDGET["nmpc"] <= size
    assert footprint.footprint(nmpc_firmware, used)["ram_bytes"] <= RAM_BUDGET["nmpc"]


def test_nmpc_pil_matches_the_host_float_build(nmpc_lockstep):
    """Same states in, on n1_x the NMPC on the target agrees with the host float rti build to
    NMPC_PARITY in every rotor command, with the same status and ADMM iterations at every step
    (the target's libm is newlib's, not glibc's: not bit-identical)."""
    run, _ = nmpc_lockstep
    assert len(run["u_pil"]) == 50
    assert np.abs(run["u_pil"] - run["u_host"]).max() <= NMPC_PARITY
    assert (run["status_pil"] == run["status_host"]).all()
    assert (run["iterations_pil"] == run["iterations_host"]).all()


def test_nmpc_too_long_a_horizon_is_a_ram_overflow(toolchain, osqp_design):
    """An NMPC whose static memory cannot fit the 128 kB SRAM (N = 200: about 1.1 kB per stage,
    A_k stored as its varying nonzeros) fails to link with LinkOverflow, the overflow in bytes per
    region (what `make target` reports for the largest N + 1)."""
    with pytest.raises(build.LinkOverflow) as failed:
        build.build_firmware(measure.nmpc_source(osqp_design.config, 200))
    assert set(failed.value.overflow) == {"RAM"} and failed.value.overflow["RAM"] > 64 * 1024


@pytest.mark.parametrize("name", ("p1_path", "d1_path"))
def test_pil_matches_the_host_float_build(lockstep_runs, name):
    """Same states in, the target gives the host float build's (gcc -O2 -ffp-contract=off) rotor
    commands bit for bit, the same statuses and iterations and disturbance estimate at every step
    (docs/target.md: identical; the linear step calls no libm function whose bits could differ)."""
    run = lockstep_runs[0][name]
    assert len(run["u_pil"]) == 200
    assert np.abs(run["u_pil"] - run["u_host"]).max() == 0.0
    assert (run["status_pil"] == run["status_host"]).all()
    assert (run["iterations_pil"] == run["iterations_host"]).all()


def test_pil_reports_glitches_and_axis_inputs_like_the_host(firmware, gen_dir):
    """The target's step reports what the host build's does beyond the commands: the axis inputs v
    before the merge (bit for bit) and the glitches it rejected. Hovering, one sample of z off by
    +5 m (about 10 times the z gate) is rejected once, on both."""
    host = CController(gen_dir)
    glitches = {"host": 0, "pil": 0}
    with qemu.PILController(firmware) as target:
        for ctl in (host, target):
            ctl.reset()
        for k in range(16):
            x = np.zeros(12)
            x[IDX["pz"]] = 5.0 if k == 10 else 0.0
            rh, rp = host.step(x, np.zeros(4)), target.step(x, np.zeros(4))
            assert rp.glitches_rejected == rh.glitches_rejected, k
            assert np.abs(rp.v - rh.v).max() == 0.0, k
            glitches["host"] += rh.glitches_rejected
            glitches["pil"] += rp.glitches_rejected
    assert glitches == {"host": 1, "pil": 1}


def test_instruction_counts_agree_with_systick(toolchain, gen_dir, osqp_design):
    """On P1 the plugin's count per step (profiling image) splits into the four axes plus the
    merge and observer, and agrees with the SysTick ticks at 168 MHz under -icount shift=0 (one
    instruction per virtual ns: a tick is about 6 instructions)."""
    fw = build.build_firmware(gen_dir, profiling=True)
    with qemu.PILController(fw, count_instructions=True, icount=True) as target:
        run = measure.lockstep(target, CController(gen_dir), osqp_design, "p1_path")
    total, axes = run["instructions"], run["axis_instructions"].sum(axis=1)
    assert (0 < axes).all() and (axes < total).all() and (total < axes + 2000).all()
    # docs/target.md: the two agree to within 3e-5 of the count, step by step
    ticks = run["systick"] * 1e9 / osqp_design.config.target.cpu_hz
    assert (np.abs(ticks - total) <= 3e-5 * total).all(), np.abs(ticks / total - 1).max()
    assert target.returncode == 0


def test_qemu_stops_cleanly(firmware):
    """close() ends QEMU through the firmware (exit status 0) and removes the pipes' folder."""
    target = qemu.PILController(firmware)
    target.reset()
    workdir = target._workdir
    target.close()
    assert target.returncode == 0
    assert not os.path.exists(workdir)


def _constraints_hold(m):
    """Roll/pitch bound; rotors strictly inside [0, 1.5]: a rotor the merge clipped would sit on a
    limit (the PIL reports no axis inputs; the host build it equals bit for bit is checked on them
    in tests/test_scenarios.py)."""
    return (m["rotor_min"] > 0.0 and m["rotor_max"] < 1.5
            and m["max_abs_roll_rad"] <= ANGLE_BOUND and m["max_abs_pitch_rad"] <= ANGLE_BOUND)


def test_pil_flies_the_path(pil_fly):
    """SPEC §5 P1 in the loop on the target, with the checks of tests/test_scenarios.py."""
    run, m = pil_fly("p1_path")
    xy = run.x[:, [IDX["px"], IDX["py"]]]
    dist = np.array([np.min(np.linalg.norm(xy - c, axis=1)) for c in MPC_PATH_CORNERS[1:-1]])
    assert dist.max() < 0.2, dist
    assert np.linalg.norm(xy[-1] - MPC_PATH_CORNERS[-1]) < 0.25
    assert _constraints_hold(m)
    assert 4 * m["steps"] - m["status_counts"]["solved"] <= UNSOLVED


def test_pil_removes_the_rotor_bias_on_the_path(pil_fly):
    """SPEC §5 D1 in the loop on the target: with a -0.1 rotor bias and the estimator the z error
    stays within 1 mm of the unbiased run once the estimator has converged (as in the SIL,
    tests/test_scenarios.py: 1.04e-3 at t = 8 s, within 1 mm from 10 s on)."""
    biased, mb = pil_fly("d1_path")
    clean, _ = pil_fly("p1_path")
    z, r = IDX["pz"], 2
    after = biased.t >= 10.0
    e_biased = biased.x[:, z] - biased.ref[:, r]
    e_clean = clean.x[:, z] - clean.ref[:, r]
    assert np.abs(e_biased - e_clean)[after].max() < 1e-3
    assert _constraints_hold(mb)


def test_flight_profile_fits_the_budget(toolchain, osqp_design):
    """configs/flight_osqp.toml: with every axis forced to run to its cap (unreachable tolerances), a
    step costs at most 1.68 M instructions on the target (half a 50 Hz period at 168 MHz), counted
    by the plugin over the 20 hardest P1 states (those whose solves took the default controller the
    most iterations); instruction counts are repeatable, so asserted."""
    from quadmpc.codegen.config import load_config
    from quadmpc.firmware_sim.bench.linear import record

    cfg = load_config("flight_osqp")
    caps = {a: cfg.axes[a].max_iter for a in ("x", "y", "z", "yaw")}
    p1 = record(osqp_design, "p1_path")
    head = measure.hardest(p1["iterations"])
    total = p1["iterations"].sum(axis=1)
    assert len(head) == 20 and total[head].min() >= np.delete(total, head).max()
    worst, _ = measure.capped_counts(measure.capped_config(caps, profile="flight_osqp"), p1["x"][head],
                                    p1["ref"][head])
    assert worst.max() <= cfg.target.budget_instructions


@pytest.mark.parametrize("profile", ["flight", "flight_osqp"])
def test_flight_profile_keeps_the_constraints_in_the_loop(toolchain, profile):
    """The flight profiles flown on the target (P1; the active-set solver, or OSQP with its tight
    caps and its reference governor): at most UNSOLVED axis steps fall back, roll/pitch stay within
    0.035 + 1e-4 rad, the rotors strictly inside [0, 1.5] (never clipped), and no step exceeds the
    instruction budget."""
    cfg = load_config(profile)
    d = design(cfg)
    with qemu.PILController(build.build_firmware(generated_dir(cfg, "float")), count_instructions=True) as ctl:
        run = run_scenario(load_scenario(SCENARIOS / "p1_path.toml"), ctl, d.config.plant, d.config.Ts)
    m = compute_metrics(run)
    assert (run.status != 0).sum() <= UNSOLVED
    assert max(m["max_abs_roll_rad"], m["max_abs_pitch_rad"]) <= ANGLE_BOUND
    assert 0.0 < m["rotor_min"] and m["rotor_max"] < 1.5
    assert m["solve_time_c_us"]["max"] * cfg.target.cpu_hz / 1e6 <= cfg.target.budget_instructions


def test_flight_controller_hands_over_on_the_target(toolchain, osqp_design):
    """The flight controller (the rti NMPC at N = 20 handing over to the linear MPCs, float) on
    the target, in lockstep with the host float build from vx = 15 m/s on n1_x: the linear MPCs
    take over on the same steps on both (the NMPC does not solve at first), with the same NMPC
    statuses; newlib's sinf is not glibc's, and on these hard first QPs (200-300 ADMM iterations)
    that can move the last ADMM iteration by one, so iterations agree to 2 and the commands to
    1e-3 (ten times the ADMM tolerance); the host run ends at the reference."""
    import dataclasses

    host = NmpcC(osqp_design.config, "rti", "float", measure.NMPC_N)
    fw = build.build_firmware(host.tree, flight=True)
    sc = load_scenario("n1_x")
    x0 = list(sc.x0)
    x0[IDX["vx"]] = 15.0
    sc = dataclasses.replace(sc, x0=tuple(x0), duration_s=60.0)
    plant = Plant(osqp_design.config.plant, osqp_design.config.Ts)
    with qemu.PILController(fw) as target:
        for ctl in (host, target):
            ctl.reset()
        x, linear = sc.x0_vector(), []
        for k in range(round(sc.duration_s / osqp_design.config.Ts)):
            ref = sc.reference(k * osqp_design.config.Ts)
            rh, rt = host.step(x, ref), target.step(x, ref)
            assert target.info["linear_in_control"] == host.info["linear_in_control"]
            assert rt.status[0] == rh.status[0] and abs(rt.iterations[0] - rh.iterations[0]) <= 2
            assert np.abs(rt.u - rh.u).max() <= 1e-3
            linear.append(host.info["linear_in_control"])
            x = plant.step(x, rh.u)
    assert linear[0] and not all(linear)
    assert np.abs(x[IDX["px"]] - sc.reference(sc.duration_s)[0]) < 0.02
