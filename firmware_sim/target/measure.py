"""What `quadmpc target` measures on the emulated Cortex-M4F: the default design's linear MPC (the
dual active-set solver: linear; its 10 Hz profile, linear_active_set_10hz; another config,
linear_active_set_STEM) and with OSQP (linear_osqp, configs/osqp.toml: also per axis and per ADMM
iteration, the worst case with every axis at its cap, the OSQP flight profile), and the rti NMPC
(per horizon N and the largest N that fits the RAM): footprint, instructions per step, PIL parity
with the host float build, and the SysTick cross-check of the instruction count.
Budgets come from the config's [target] table. `measure()` writes results/target.json."""
from __future__ import annotations

import json
import math
from functools import partial
from pathlib import Path

import numpy as np
from quadmpc.codegen.config import AXES, config_path, load_config, uniform_caps
from quadmpc.codegen.design import design
from quadmpc.codegen.emit_nmpc import generate_nmpc, real_cflags
from quadmpc.codegen.resources import CONFIGS
from quadmpc.firmware_sim.host.linear import CController, generated_dir
from quadmpc.firmware_sim.host.nmpc import NmpcC
from quadmpc.firmware_sim.loop.metrics import compute_metrics, stats
from quadmpc.firmware_sim.loop.plant import Plant
from quadmpc.firmware_sim.loop.runner import run_scenario
from quadmpc.firmware_sim.loop.scenario import NMPC_SCENARIOS, load_scenario
from quadmpc.firmware_sim.paths import cache_dir, results_dir
from quadmpc.firmware_sim.target.build import Firmware, LinkOverflow, build_firmware
from quadmpc.firmware_sim.target.footprint import footprint
from quadmpc.firmware_sim.target.qemu import PILController
from quadmpc.firmware_sim.target.toolchain import CC, LDFLAGS, MACHINE, QEMU, ensure_toolchain, version


def lockstep(pil: PILController, host, d, scenario: str) -> dict:
    """Fly `scenario` with the host controller `host` on the nonlinear plant and feed the PIL
    controller the same state and reference at every sample. Arrays per sample k: u_host, u_pil
    (K, 4), status_/iterations_ host and pil (K, 4), instructions (K,) and axis_instructions
    (K, 4) when the PIL counts them, systick (K,); the states x (K, 12) and references ref (K, 4)."""
    sc = load_scenario(scenario)
    plant = Plant(d.config.plant, d.config.Ts, rotor_bias=sc.rotor_bias)
    for ctl in (host, pil):
        ctl.reset()
        ctl.set_estimator(sc.estimator_enabled)
    rows = {k: [] for k in ("x", "ref", "u_host", "u_pil", "status_host", "status_pil", "iterations_host",
                            "iterations_pil", "instructions", "axis_instructions", "systick")}
    x = sc.x0_vector()
    for k in range(round(sc.duration_s / d.config.Ts)):
        ref = sc.reference(k * d.config.Ts)
        rh, rp = host.step(x, ref), pil.step(x, ref)
        for name, value in (("x", x), ("ref", ref), ("u_host", rh.u), ("u_pil", rp.u), ("status_host", rh.status),
                            ("status_pil", rp.status), ("iterations_host", rh.iterations),
                            ("iterations_pil", rp.iterations), ("instructions", pil.instructions),
                            ("axis_instructions", pil.axis_instructions), ("systick", pil.systick)):
            rows[name].append(value)
        x = plant.step(x, rh.u)
    return {k: np.array(v) for k, v in rows.items() if v[0] is not None}


def parity(run: dict) -> dict:
    """How far the PIL run is from the host float build in one lockstep run."""
    du = np.abs(run["u_pil"] - run["u_host"])
    return {"steps": len(du), "max_abs_du": float(du.max()),
            "steps_with_other_status": int((run["status_pil"] != run["status_host"]).any(axis=1).sum()),
            "steps_with_other_iterations": int((run["iterations_pil"] != run["iterations_host"]).any(axis=1).sum())}


def stack_probe(pil: PILController) -> tuple[int, int]:
    """Drive the paths a closed loop may not reach (non-finite input, unreachable target, every
    axis far from its target) after the runs so far; returns pil.stack()."""
    x = np.zeros(12)
    pil.step(np.full(12, np.nan), np.zeros(4))
    pil.step(x, np.array([0.0, 0.0, 50.0, 0.0]))
    pil.step(x, np.array([5.0, -5.0, 3.0, 3.0]))
    return pil.stack()


def capped_config(cap, check_termination: int | None = None, profile: str = "osqp"):
    """An OSQP config (configs/osqp.toml, or another built-in `profile`) with tolerances no solve can
    reach, so every axis runs exactly its cap (`cap`: one for all axes, or axis -> cap) of ADMM iterations;
    termination checked as the config says unless told otherwise."""
    osqp = {"eps_abs": 1e-30, "eps_rel": 1e-30}
    if check_termination is not None:
        osqp["check_termination"] = check_termination
    caps = {"axes": {a: {"max_iter": c} for a, c in cap.items()}} if isinstance(cap, dict) else uniform_caps(cap)
    return load_config(profile, overrides={"osqp": osqp, **caps})


def counts_at_cap(fw: Firmware, caps, states: np.ndarray, refs: np.ndarray) -> tuple[np.ndarray, np.ndarray | None]:
    """(instructions per step (K,), per axis (K, 4) with a profiling image, else None) of the
    image of a capped variant stepped over the given states from one reset; checks that every
    step ran the iterations `caps` (4,: per axis; the NMPC's one count is on all four)."""
    steps, axes = [], []
    with PILController(fw, count_instructions=True) as pil:
        pil.reset(in_flight=True)           # the posed states whole
        for x, ref in zip(states, refs):
            r = pil.step(x, ref)
            if not (r.iterations == caps).all():
                raise RuntimeError(f"capped variant stopped before its cap: {r.iterations}")
            steps.append(pil.instructions)
            axes.append(pil.axis_instructions)
    return np.array(steps), (np.array(axes) if fw.profiling else None)


def capped_counts(config, states: np.ndarray, refs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(instructions per step (K,), per axis (K, 4)) of a capped variant of the linear controller
    (profiling image) stepped over the given states from one reset; checks that every axis ran to
    its cap."""
    fw = build_firmware(generated_dir(config, "float"), profiling=True)
    return counts_at_cap(fw, [config.axes[a].max_iter for a in AXES], states, refs)


def iteration_cost(states: np.ndarray, refs: np.ndarray, caps=(10, 20),
                   check_termination: int | None = None) -> dict:
    """Instructions per ADMM iteration per axis (x, y, z, yaw), from two capped variants stepped
    over the same states: per state the difference over the difference in iterations, then the
    largest over the states (the cost varies by a few percent with the data); `fixed` is the
    largest rest of an axis step (targets, QP vectors, warm start, fallback). The worst case of an
    axis at cap K is then at most fixed + K * per_iteration."""
    lo, hi = caps
    a_lo = capped_counts(capped_config(lo, check_termination), states, refs)[1]
    a_hi = capped_counts(capped_config(hi, check_termination), states, refs)[1]
    slope = (a_hi - a_lo) / (hi - lo)
    fixed = a_lo - lo * slope
    return {"caps": list(caps), "per_iteration": slope.max(axis=0).tolist(),
            "fixed": fixed.max(axis=0).tolist()}


def uniform_cap(cost: dict, budget: float) -> int:
    """The largest iteration cap, the same on every axis, whose bound sum(fixed + cap *
    per_iteration) stays within `budget` instructions per step."""
    return int((budget - sum(cost["fixed"])) // sum(cost["per_iteration"]))


def hardest(iterations: np.ndarray, count: int = 20) -> np.ndarray:
    """Indices, in time order, of the `count` steps of a run whose solves took the most ADMM
    iterations (iterations (K, 4) per axis, summed over the axes)."""
    return np.sort(np.argsort(-iterations.sum(axis=1), kind="stable")[:count])


def flight_profile(p1: dict) -> dict:
    """configs/flight_osqp.toml (the OSQP flight profile) on the target: the worst case with every
    axis at its cap (measured over the 20 hardest P1 states), and P1 flown in the loop with it."""
    cfg = load_config("flight_osqp")
    caps = {a: cfg.axes[a].max_iter for a in AXES}
    head = hardest(p1["iterations_host"])
    worst = capped_counts(capped_config(caps, profile="flight_osqp"), p1["x"][head], p1["ref"][head])[0]
    d = design(cfg)
    sc = load_scenario("p1_path")
    with PILController(build_firmware(generated_dir(cfg, "float")), count_instructions=True,
                       cpu_hz=cfg.target.cpu_hz) as pil:
        run = run_scenario(sc, pil, d.config.plant, d.config.Ts)
    m = compute_metrics(run)
    return {"config": "configs/flight_osqp.toml", "caps": caps, "budget": cfg.target.budget_instructions,
            "every_axis_at_its_cap_max": float(worst.max()),
            "p1_instructions_per_step": dict(zip(("median", "p99", "max"),
                                                 (m["solve_time_c_us"][k] * cfg.target.cpu_hz / 1e6 for k in ("median", "p99", "max")))),
            "p1_steps_all_solved": float((run.status == 0).all(axis=1).mean()),
            "p1_axis_solves_solved": float((run.status == 0).mean()),
            "p1_max_abs_tilt_rad": max(m["max_abs_roll_rad"], m["max_abs_pitch_rad"]),
            "p1_rotor_range": [m["rotor_min"], m["rotor_max"]]}


def measure_linear_osqp() -> dict:
    """What `make target` reports of the linear controller with OSQP (see the module docstring)."""
    ensure_toolchain()
    cfg = load_config("osqp")
    cpu_hz, budget = cfg.target.cpu_hz, cfg.target.budget_instructions
    d = design(cfg)
    gen = generated_dir(cfg, "float")
    host = CController(gen)
    fw = build_firmware(gen)
    result = {"machine": f"{QEMU} -M {MACHINE} (STM32F405: Cortex-M4F, 1 MB flash, 128 kB SRAM), "
                         f"{version([QEMU, '--version'])}",
              "compiler": version([CC, "--version"]), "cflags": list(fw.cflags),
              "ldflags": list(LDFLAGS), "cpu_hz": cpu_hz, "budget": budget,
              "ram_budget_bytes": cfg.target.ram_bytes}

    runs, par = {}, {}
    with PILController(fw, count_instructions=True) as pil:
        for name in ("p1_path", "d1_path"):
            runs[name] = lockstep(pil, host, d, name)
            par[name] = parity(runs[name])
        stack_used, _ = stack_probe(pil)
    p1 = runs["p1_path"]
    with PILController(build_firmware(gen, profiling=True), count_instructions=True) as pil:
        axes = lockstep(pil, host, d, "p1_path")
    with PILController(fw, count_instructions=True, icount=True) as pil:
        ticked = lockstep(pil, host, d, "p1_path")
    ratio = ticked["systick"] * 1e9 / cpu_hz / ticked["instructions"]

    result.update(footprint(fw, stack_used))
    ins = stats(p1["instructions"])
    result["instructions_per_step"] = dict(ins, scenario="p1_path", steps=len(p1["instructions"]),
                                          samples=[int(v) for v in p1["instructions"]])
    result["time_per_step_us"] = {k: ins[k] / cpu_hz * 1e6 for k in ("median", "p99", "max")}
    result["time_assumption"] = "one cycle per instruction at 168 MHz (a lower bound on the M4)"
    result["axes"] = {a: {"instructions": stats(axes["axis_instructions"][:, i]),
                          "iterations": stats(axes["iterations_pil"][:, i])}
                      for i, a in enumerate(AXES)}
    result["systick_cross_check"] = {"icount": "shift=0", "steps": len(ratio),
                                     "ticks_as_instructions_over_plugin_min": float(ratio.min()),
                                     "ticks_as_instructions_over_plugin_max": float(ratio.max())}
    result["parity_vs_host_float"] = par

    head = hardest(p1["iterations_host"])
    cost = iteration_cost(p1["x"][head], p1["ref"][head])
    unchecked = iteration_cost(p1["x"][head], p1["ref"][head], check_termination=1000)
    cap = uniform_cap(cost, budget)
    at_cap = capped_counts(capped_config(cap), p1["x"][head], p1["ref"][head])[0]
    caps = {a: cfg.axes[a].max_iter for a in AXES}
    at_default = capped_counts(capped_config(caps), p1["x"][:5], p1["ref"][:5])[0]
    result["iterations"] = {
        "per_iteration": dict(zip(AXES, cost["per_iteration"])),
        "fixed_per_axis_step": dict(zip(AXES, cost["fixed"])),
        "per_iteration_without_termination_check": dict(zip(AXES, unchecked["per_iteration"])),
        "caps": caps,
        "every_axis_at_default_cap_max": float(at_default.max()),
        "budget": budget, "uniform_cap_within_budget": cap,
        "every_axis_at_that_cap_max": float(at_cap.max()),
    }

    result["flight_profile"] = flight_profile(p1)

    study = {}
    for opt in ("-Os", "-O2", "-O3"):
        variant = build_firmware(gen, opt=opt)
        with PILController(variant, count_instructions=True) as pil:
            counts = lockstep(pil, host, d, "p1_path")["instructions"]
        study[opt] = dict(stats(counts), flash_bytes=footprint(variant, 0)["flash_bytes"])
    result["optimization_study"] = study
    return result


NMPC_N = 20                         # the target's horizon (issue 5: fits 128 kB RAM at N = 20)
NMPC_FOOTPRINT_N = (20, 50)         # horizons reported, with the largest that fits and the next
NMPC_CAPS = (10, 20)                # ADMM caps of the two variants the per-iteration cost comes from


def nmpc_source(config, N: int) -> Path:
    """The rti float NMPC of `config` at horizon N, generated into
    target/nmpc/<config hash>_N<N> in the build cache (the folder is regenerated on every call)."""
    folder = cache_dir("target", "nmpc") / f"{config.hash}_N{N}"
    generate_nmpc(config, folder, solver="rti", real="float", N=N)
    return folder


def nmpc_links(config, N: int) -> bool:
    """Whether the NMPC image at horizon N links: its .data, .bss and the reserved stack within
    the 128 kB SRAM, its code within the flash."""
    try:
        build_firmware(nmpc_source(config, N))
    except LinkOverflow:
        return False
    return True


def largest_linking_n(config, links: int) -> int:
    """The largest horizon whose NMPC image links, by bisection from a horizon that does (`links`):
    doubled until one does not, then halved. RAM grows with N, so linking is monotone in N."""
    if not nmpc_links(config, links):
        raise ValueError(f"the NMPC image at N = {links} does not link: no start for the bisection")
    lo, hi = links, 2 * links
    while nmpc_links(config, hi):
        lo, hi = hi, 2 * hi
    while hi - lo > 1:
        mid = (lo + hi) // 2
        if nmpc_links(config, mid):
            lo = mid
        else:
            hi = mid
    return lo


def nmpc_footprint(config, N: int) -> dict:
    """Footprint of the NMPC at horizon N (footprint()'s numbers), the stack high-water mark
    measured over n1_x in closed loop and stack_probe; or, when the image does not link, the
    linker's overflow per region."""
    try:
        fw = build_firmware(nmpc_source(config, N))
    except LinkOverflow as e:
        return {"N": N, "links": False, "overflow_bytes": e.overflow}
    with PILController(fw) as pil:
        run_scenario(load_scenario("n1_x"), pil, config.plant, config.Ts)
        used, _ = stack_probe(pil)
    fp = footprint(fw, used)
    keys = ("flash_bytes", "ram_bytes", "data_bss_bytes", "stack_bytes", "stack_reserved_bytes")
    return dict({"N": N, "links": True}, **{k: fp[k] for k in keys}, image_ram_bytes=fp["image"]["ram_bytes"])


def nmpc_capped_config(cap: int, rho_updates: int | None = 0, base: str | None = None):
    """The default config (or `base`) with ADMM tolerances no QP reaches, so that every rti step
    runs exactly `cap` ADMM iterations; rho updates (refactorizations) off unless told otherwise
    (None: the config's own)."""
    nmpc = {"qp_tol": 1e-30, "qp_tol_rel": 0.0, "qp_max_iter": cap}
    if rho_updates is not None:
        nmpc["qp_rho_updates"] = rho_updates
    return load_config(base, overrides={"nmpc": nmpc})


def nmpc_capped_counts(config, N: int, states: np.ndarray, refs: np.ndarray) -> np.ndarray:
    """Instructions per step (K,) of a capped NMPC variant at horizon N over the given states."""
    fw = build_firmware(nmpc_source(config, N))
    return counts_at_cap(fw, [config.nmpc.qp_max_iter] * 4, states, refs)[0]


def nmpc_iteration_cost(N: int, states: np.ndarray, refs: np.ndarray) -> dict:
    """Instructions per ADMM iteration at horizon N, from two capped variants (NMPC_CAPS, no rho
    update) stepped over the same states: per state the difference over the difference in
    iterations, the largest over the states; `fixed`, the largest rest of a step (linearization,
    KKT residual, one factorization, warm start). Then the largest cap within the [target] budget by that bound
    (measured), the share of solved steps when n1_x is flown in closed loop with that cap (and the
    default tolerances), and every step at the default cap with the default rho updates
    (measured)."""
    lo, hi = NMPC_CAPS
    c_lo = nmpc_capped_counts(nmpc_capped_config(lo), N, states, refs)
    c_hi = nmpc_capped_counts(nmpc_capped_config(hi), N, states, refs)
    slope = (c_hi - c_lo) / (hi - lo)
    per_iteration, fixed = float(slope.max()), float((c_lo - lo * slope).max())
    default = load_config()
    budget = default.target.budget_instructions
    cap = int((budget - fixed) // per_iteration)
    default = default.nmpc
    at_default = nmpc_capped_counts(nmpc_capped_config(default.qp_max_iter, None), N, states, refs)
    flown = load_config(overrides={"nmpc": {"qp_max_iter": cap}})
    with PILController(build_firmware(nmpc_source(flown, N))) as pil:
        run = run_scenario(load_scenario("n1_x"), pil, flown.plant, flown.Ts)
    return {"N": N, "caps": list(NMPC_CAPS), "per_iteration": per_iteration, "fixed": fixed,
            "default_cap": default.qp_max_iter, "default_rho_updates": default.qp_rho_updates,
            "every_step_at_default_cap_max": float(at_default.max()),
            "budget": budget, "cap_within_budget": cap,
            "every_step_at_that_cap_max": float(nmpc_capped_counts(nmpc_capped_config(cap), N, states, refs).max()),
            "n1_x_steps_solved_at_that_cap": float((run.status[:, 0] == 0).mean())}


def nmpc_lockstep(config, d, N: int, scenarios) -> dict:
    """The NMPC at horizon N on the target in lockstep with the host float rti build
    (firmware_sim.nmpc_sil.NmpcC, gcc -O2 -ffp-contract=off) on each scenario: {scenario: lockstep
    run}, with the stack (used, size) after the runs and stack_probe under "stack", the image
    under "firmware"."""
    host = NmpcC(config, "rti", "float", N, handover=False)
    fw = build_firmware(host.folder)
    runs = {}
    with PILController(fw, count_instructions=True) as pil:
        for name in scenarios:
            runs[name] = lockstep(pil, host, d, name)
        runs["stack"] = stack_probe(pil)
    runs["firmware"] = fw
    return runs


def _nmpc_costs(runs: dict, scenarios, budget: float) -> dict:
    """Instructions and ADMM iterations per step, and parity, per scenario and over all of them."""
    every = np.concatenate([runs[n]["instructions"] for n in scenarios])
    per = {}
    for name in scenarios:
        run = runs[name]
        per[name] = {"instructions_per_step": stats(run["instructions"]),
                     "iterations": stats(run["iterations_pil"][:, 0]),
                     "steps_over_budget": int((run["instructions"] > budget).sum()),
                     "parity_vs_host_float": dict(parity(run),
                                                  bit_identical=bool((run["u_pil"] == run["u_host"]).all()))}
    return {"instructions_per_step": dict(stats(every), scenarios=list(scenarios), steps=len(every)),
            "steps_over_budget": int((every > budget).sum()), "scenarios": per}


def measure_nmpc() -> dict:
    """What `make target` reports of the rti NMPC (float): at NMPC_N, footprint and, in lockstep
    with the host float build on NMPC_SCENARIOS, instructions per step and parity; the cost per
    ADMM iteration and the cap within the [target] budget; the footprint per horizon (NMPC_FOOTPRINT_N, the
    largest N whose image links and the next one); the instructions per step at N = 50 and at
    that largest N on n1_x."""
    ensure_toolchain()
    cfg = load_config()
    d = design(cfg)
    runs = nmpc_lockstep(cfg, d, NMPC_N, NMPC_SCENARIOS)
    fw = runs["firmware"]
    result = {"machine": f"{QEMU} -M {MACHINE} (STM32F405: Cortex-M4F, 1 MB flash, 128 kB SRAM), "
                         f"{version([QEMU, '--version'])}",
              "compiler": version([CC, "--version"]), "cflags": list(fw.cflags),
              "real_cflags": real_cflags("float"), "ldflags": list(LDFLAGS), "cpu_hz": cfg.target.cpu_hz,
              "solver": "rti", "real": "float", "N": NMPC_N}
    result.update(footprint(fw, runs["stack"][0]))
    result.update(_nmpc_costs(runs, NMPC_SCENARIOS, cfg.target.budget_instructions))
    result["time_per_step_us"] = {k: result["instructions_per_step"][k] / cfg.target.cpu_hz * 1e6
                                  for k in ("median", "p99", "max")}
    result["time_assumption"] = "one cycle per instruction at 168 MHz (a lower bound on the M4)"
    result["budget"] = cfg.target.budget_instructions
    n1_x = runs["n1_x"]
    result["iteration_cost"] = nmpc_iteration_cost(NMPC_N, n1_x["x"], n1_x["ref"])

    largest = largest_linking_n(cfg, NMPC_N)
    horizons = sorted(set(NMPC_FOOTPRINT_N) | {largest, largest + 1})
    result["footprint_per_N"] = [nmpc_footprint(cfg, N) for N in horizons]
    result["largest_N_fitting_ram"] = largest
    result["horizons"] = {}
    for N in sorted({50, largest}):
        if nmpc_links(cfg, N):
            other = nmpc_lockstep(cfg, d, N, ("n1_x",))
            result["horizons"][str(N)] = _nmpc_costs(other, ("n1_x",), cfg.target.budget_instructions)
    return result


NMPC_TARGET = "nmpc_target"         # the config of the NMPC at N = 50 within the budget


def measure_nmpc_50() -> dict:
    """The default's NMPC at N = 50 as configs/nmpc_target.toml caps it, in lockstep with the host
    float build on NMPC_SCENARIOS: instructions per step, steps over the [target] budget, steps
    solved, parity, footprint; every one of those steps forced to the caps (tolerances no QP
    reaches), at the NMPC's optimization level and at the others'."""
    ensure_toolchain()
    cfg = load_config(NMPC_TARGET)
    d = design(cfg)
    N, budget = cfg.nmpc.N, cfg.target.budget_instructions
    runs = nmpc_lockstep(cfg, d, N, NMPC_SCENARIOS)
    result = {"config": _config_label(NMPC_TARGET), "N": N, "budget": budget, "solver": "rti", "real": "float",
              "cflags": list(runs["firmware"].cflags),
              "caps": {"qp_max_iter": cfg.nmpc.qp_max_iter, "qp_rho_updates": cfg.nmpc.qp_rho_updates}}
    result.update(footprint(runs["firmware"], runs["stack"][0]))
    result.update(_nmpc_costs(runs, NMPC_SCENARIOS, budget))
    status = np.concatenate([runs[n]["status_pil"][:, 0] for n in NMPC_SCENARIOS])
    result["steps_solved"] = float((status == 0).mean())
    x = np.concatenate([runs[n]["x"] for n in NMPC_SCENARIOS])
    ref = np.concatenate([runs[n]["ref"] for n in NMPC_SCENARIOS])
    capped = nmpc_capped_config(cfg.nmpc.qp_max_iter, cfg.nmpc.qp_rho_updates, NMPC_TARGET)
    study = {}
    for opt in ("-O2", "-O3"):
        fw = build_firmware(nmpc_source(capped, N), opt=opt)
        study[opt] = dict(stats(counts_at_cap(fw, [capped.nmpc.qp_max_iter] * 4, x, ref)[0]),
                          flash_bytes=footprint(fw, 0)["flash_bytes"])
    result["every_step_at_cap"] = study[runs["firmware"].cflags[0]]     # cflags[0]: the level it flew at
    result["optimization_study"] = study
    return result


RECORDED = ("p1_path", "r1_x_pos", "r1_x_neg", "r1_y_pos", "r1_y_neg", "r1_z_pos", "r1_z_neg", "r1_yaw_pos",
            "r1_yaw_neg", "t1_x", "t1_y", "t1_z", "t1_yaw", "t1_all")
HARD_SAMPLES = 4000             # feasible parameters per axis searched for the hardest cold QP
LAST_ITERATIONS = 6             # its last iterations whose cost is measured one by one


def pil_state(d, thetas: dict) -> tuple[np.ndarray, np.ndarray]:
    """(x (12,), ref (4,)) whose first step after a reset poses axis a the QP of thetas[a] =
    [x0, xs, us] (us = 0: no disturbance estimate yet; xs = Mr ref puts ref at the output)."""
    x, ref = np.zeros(12), np.zeros(4)
    for a, theta in thetas.items():
        ax = d.axes[a]
        x[list(ax.sub.index)] = theta[:ax.qp.n]
        ref[ax.ref_index] = theta[ax.qp.n + ax.sub.output]
    return x, ref


def hardest_qps(d_uncapped, count: int = HARD_SAMPLES) -> dict:
    """{axis: (theta, iterations)}: the sampled feasible QP (no disturbance) whose cold solve takes
    the most iterations, by the host float build (the target's, step for step) with its caps lifted."""
    from quadmpc.firmware_sim.bench.qp_samples import FeasibleSampler
    from quadmpc.firmware_sim.host.qp import ActiveSetC
    c = ActiveSetC(generated_dir(d_uncapped.config, "float"))
    out = {}
    for a in AXES:
        theta, _, _ = FeasibleSampler(d_uncapped, a, seed=11, disturbance=False).sample(count)
        it = c.solve(a, theta)["iterations"]
        out[a] = (theta[int(np.argmax(it))], int(it.max()))
    return out


def axis_counts(cfg, d, thetas: dict) -> tuple[np.ndarray, np.ndarray]:
    """(instructions per axis (4,), iterations (4,)) of the first step after a reset in flight (the
    state whole, its rates included) posing axis a the QP of thetas[a] (pil_state), on the
    profiling image of config cfg. x, y and z are posed with the yaw at rest, since the turn a yaw
    plan makes shrinks the x and y QPs' tilt box in the heading frame (a QP other than the posed
    one), and the yaw in a second step: an axis' count is its own solve's."""
    with PILController(build_firmware(generated_dir(cfg, "float"), profiling=True), count_instructions=True) as pil:
        instructions, iterations = np.zeros(4), np.zeros(4, dtype=int)
        at_rest = dict(thetas, yaw=np.zeros_like(thetas["yaw"]))
        for posed, axes in ((at_rest, ("x", "y", "z")), (thetas, ("yaw",))):
            pil.reset(in_flight=True)
            r = pil.step(*pil_state(d, posed))
            for a in axes:
                i = AXES.index(a)
                instructions[i], iterations[i] = pil.axis_instructions[i], r.iterations[i]
        return instructions, iterations


def active_set_worst_case(cfg, d) -> dict:
    """Every axis at its cap: one step posing each axis its hardest sampled cold QP (the sampled QP
    whose solve takes the most iterations, by the host). An axis whose QP needs more than its cap
    runs exactly to it: measured. An axis that finishes earlier (c iterations, I(c) instructions,
    its final check included) is extended to its cap at the largest cost of one of its last
    LAST_ITERATIONS iterations (variants capped at c - j, at its largest working sets):
    I(c) + (cap - c) * per_iteration. Not in that extension: an iteration whose final check fails
    (refinement and recheck; rare, in float) costs final_iteration more."""
    from quadmpc.firmware_sim.bench.qp import active_set_config, uncapped_config
    hard = hardest_qps(design(uncapped_config(cfg.effective)))
    thetas = {a: th for a, (th, _) in hard.items()}
    full = np.array([hard[a][1] for a in AXES])
    caps = np.array([cfg.active_set.max_iter[a] for a in AXES])
    uncapped = active_set_config({"active_set": {"max_iter": {a: int(c) for a, c in zip(AXES, np.maximum(full, caps))}}},
                                 base=cfg.effective)
    steps, its = axis_counts(uncapped, d, thetas)
    if not (its == full).all():
        raise RuntimeError(f"the target's iterations {its} differ from the host's {full}")
    short = full <= caps                          # axes that finish before their cap
    at_cap, _ = axis_counts(cfg, d, thetas)
    counts = [steps]
    for j in range(1, LAST_ITERATIONS + 1):
        capped = {a: int(c - j) if s_ else int(cap) for a, c, cap, s_ in zip(AXES, full, caps, short)}
        counts.append(axis_counts(active_set_config({"active_set": {"max_iter": capped}}, base=cfg.effective), d, thetas)[0])
    counts = np.array(counts)
    per_iteration = (counts[1:-1] - counts[2:]).max(axis=0)
    final = counts[0] - counts[1]
    per_axis = np.where(short, steps + (caps - full) * per_iteration, at_cap)
    return {"every_axis_at_cap": float(per_axis.sum()), "caps": dict(zip(AXES, caps.tolist())),
            "hardest_cold_iterations": dict(zip(AXES, full.tolist())),
            "hardest_cold_instructions": dict(zip(AXES, steps.tolist())),
            "measured_at_cap": dict(zip(AXES, (~short).tolist())),
            "per_axis_at_cap": dict(zip(AXES, per_axis.tolist())),
            "per_iteration_max": dict(zip(AXES, np.where(short, per_iteration, 0).tolist())),
            "final_iteration": dict(zip(AXES, np.where(short, final, 0).tolist()))}


def measure_linear_active_set(config: str = "default") -> dict:
    """The linear MPC with the dual active-set solver: the default design (default tuning, no
    reference governor, caps within the budget), or another config (configs/flight_10hz.toml, a
    preset): instructions per step over every step of
    P1, R1 and T1 (lockstep with the host float build, parity), the worst case with every axis at
    its cap (active_set_worst_case), footprint."""
    ensure_toolchain()
    cfg = load_config(config)
    d = design(cfg)
    gen = generated_dir(cfg, "float")
    host = CController(gen)
    label = _config_label(config)
    try:
        fw = build_firmware(gen)
    except LinkOverflow as e:       # an image the flight controller cannot hold: say by how much
        return {"config": label, "links": False, "overflow_bytes": e.overflow,
                "qp_rows": {a: d.axes[a].active_set.nc for a in AXES},
                "budget": cfg.target.budget_instructions, "ram_budget_bytes": cfg.target.ram_bytes}
    steps, iters, par = [], [], {}
    with PILController(fw, count_instructions=True) as pil:
        for name in RECORDED:
            run = lockstep(pil, host, d, name)
            steps.append(run["instructions"])
            iters.append(run["iterations_pil"])
            par[name] = parity(run)
        stack_used, _ = stack_probe(pil)
    fp = footprint(fw, stack_used)
    every = np.concatenate(steps)
    result = {"config": label, "links": True,
              "machine": f"{QEMU} -M {MACHINE} (STM32F405: Cortex-M4F, 1 MB flash, 128 kB SRAM), "
                         f"{version([QEMU, '--version'])}", "cflags": list(fw.cflags),
              "budget": cfg.target.budget_instructions, "ram_budget_bytes": cfg.target.ram_bytes,
              "instructions_per_step": dict(stats(every), scenarios=list(RECORDED), steps=len(every)),
              "iterations_max": dict(zip(AXES, np.concatenate(iters).max(axis=0).tolist())),
              "ram_bytes": fp["ram_bytes"], "flash_bytes": fp["flash_bytes"],
              "footprint": {k: fp[k] for k in ("data_bss_bytes", "stack_bytes", "stack_reserved_bytes", "linked")},
              "parity_vs_host_float": {"max_abs_du": max(p["max_abs_du"] for p in par.values()),
                                       "steps_with_other_status": sum(p["steps_with_other_status"] for p in par.values()),
                                       "steps_with_other_iterations": sum(p["steps_with_other_iterations"]
                                                                          for p in par.values())}}
    # a reference governor moves the reference, not the QPs: the worst case is the same QPs' without it
    # (with it the first step after a reset would not pose the sampled QP)
    ungoverned = load_config(config, overrides={"axes": {a: {"reference_rate": math.inf} for a in AXES}})
    result.update(active_set_worst_case(ungoverned, design(ungoverned)))
    return result


def _config_label(config: str) -> str:
    """configs/NAME.toml for a built-in config, else the file as given."""
    path = config_path(config)
    return str(path.relative_to(CONFIGS.parent)) if path.is_relative_to(CONFIGS) else str(config)


def config_part(config: str) -> str:
    """The key of `config`'s measurement in results/target.json: linear_active_set_STEM."""
    return f"linear_active_set_{config_path(config).stem}"


def measure_config(config: str) -> tuple[str, dict]:
    """measure_linear_active_set of another config (a built-in's name or a file), kept in
    results/target.json as linear_active_set_STEM: (that key, its result)."""
    name = config_part(config)
    return name, _keep({name: measure_linear_active_set(config)})[name]


def _keep(parts: dict, out: Path | None = None) -> dict:
    """results/target.json (or `out`) with `parts` replaced, the others as they were; written back."""
    out = out or results_dir() / "target.json"
    results = json.loads(out.read_text()) if out.exists() else {}
    results.update(parts)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(results, indent=1) + "\n")
    return results


MEASUREMENTS = {"linear": measure_linear_active_set, "linear_osqp": measure_linear_osqp, "nmpc": measure_nmpc,
                "nmpc_50": measure_nmpc_50,
                "linear_active_set_10hz": partial(measure_linear_active_set, "flight_10hz")}


def measure(out: Path | None = None, parts=tuple(MEASUREMENTS)) -> dict:
    """Everything `make target` reports (see the module docstring), {"linear": ..., "nmpc": ...};
    writes `out`, where the parts not measured this time keep their previous values."""
    return _keep({part: MEASUREMENTS[part]() for part in parts}, out)
