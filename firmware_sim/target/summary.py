"""The numbers of quadmpc.firmware_sim.target.measure as short tables (`quadmpc target`)."""
from __future__ import annotations


def print_report(results: dict) -> None:
    """The numbers of measure() as short tables."""
    for part in ["linear"] + sorted(p for p in results if p.startswith("linear_active_set")):   # profiles, presets
        if part in results:
            print_linear_active_set_report(results[part])
    if "linear_osqp" in results:
        print_linear_osqp_report(results["linear_osqp"])
    if "nmpc" in results:
        print_nmpc_report(results["nmpc"])
    if "nmpc_50" in results:
        print_nmpc_50_report(results["nmpc_50"])


def print_linear_active_set_report(r: dict) -> None:
    """The numbers of measure_linear_active_set() as a short table."""
    if not r.get("links", True):
        print(f"linear MPC, dual active-set solver ({r['config']}): does not link, overflow {r['overflow_bytes']} B "
              f"(QP rows {r['qp_rows']})")
        return
    ins = r["instructions_per_step"]
    print(f"linear MPC, dual active-set solver ({r['config']}): flash {r['flash_bytes']} B, RAM {r['ram_bytes']} B "
          f"(budget {r['ram_budget_bytes']} B)")
    print(f"  instructions per step over {ins['steps']} steps of P1, R1, T1: median {ins['median']:.0f}, "
          f"p99 {ins['p99']:.0f}, max {ins['max']:.0f}; iterations max {r['iterations_max']}")
    print(f"  every axis at its cap {r['caps']}: {r['every_axis_at_cap']:.0f} instructions (budget {r['budget']:.0f}); "
          f"per axis {r['per_axis_at_cap']}, measured at the cap {r['measured_at_cap']} (the hardest sampled cold "
          f"QPs take {r['hardest_cold_iterations']} iterations, {r['hardest_cold_instructions']} instructions)")
    p = r["parity_vs_host_float"]
    print(f"  PIL vs host float: max |du| {p['max_abs_du']:.1e}, steps with other status {p['steps_with_other_status']}, "
          f"other iterations {p['steps_with_other_iterations']}")


def _print_footprint(label: str, r: dict) -> None:
    """The controller's flash and RAM from footprint()'s numbers in r, then per component."""
    print(f"{label}: flash {r['flash_bytes']} B, RAM {r['ram_bytes']} B (.data+.bss "
          f"{r['data_bss_bytes']} B + stack high-water {r['stack_bytes']} B of {r['stack_reserved_bytes']} B reserved); "
          f"the objects as compiled: .data+.bss {r['objects_data_bss_bytes']} B"
          + (f"; RAM budget ([target] ram_bytes) {r['ram_budget_bytes']} B" if "ram_budget_bytes" in r else ""))
    for comp, v in sorted(r["linked"].items()):
        print(f"  {comp:<14} flash {v['flash']:>7} B  RAM {v['ram']:>6} B")


def print_linear_osqp_report(r: dict) -> None:
    """The numbers of measure_linear_osqp() as a short table."""
    ins, it = r["instructions_per_step"], r["iterations"]
    print(f"target: {r['machine']}\ncflags: {' '.join(r['cflags'])}")
    _print_footprint("controller", r)
    print(f"instructions per step on {ins['scenario']} ({ins['steps']} steps): median {ins['median']:.0f}, "
          f"p99 {ins['p99']:.0f}, max {ins['max']:.0f}; at 168 MHz and 1 cycle/instruction: median "
          f"{r['time_per_step_us']['median']:.0f} us, max {r['time_per_step_us']['max']:.0f} us")
    for a, v in r["axes"].items():
        print(f"  {a:<4} instructions median {v['instructions']['median']:>8.0f} max {v['instructions']['max']:>8.0f}"
              f"   iterations median {v['iterations']['median']:.0f} max {v['iterations']['max']:.0f}   "
              f"per ADMM iteration {it['per_iteration'][a]:.0f} ({it['per_iteration_without_termination_check'][a]:.0f}"
              f" without the termination check), fixed {it['fixed_per_axis_step'][a]:.0f}")
    print(f"every axis at its default cap {it['caps']}: {it['every_axis_at_default_cap_max']:.0f} instructions per step; "
          f"budget {it['budget']:.0f}: uniform cap {it['uniform_cap_within_budget']} "
          f"(measured {it['every_axis_at_that_cap_max']:.0f})")
    x = r["systick_cross_check"]
    print(f"SysTick ticks at 168 MHz under -icount shift=0, as instructions, over the plugin's count: "
          f"{x['ticks_as_instructions_over_plugin_min']:.6f} to {x['ticks_as_instructions_over_plugin_max']:.6f}")
    for name, p in r["parity_vs_host_float"].items():
        print(f"PIL vs host float SIL, {name}: max |du| {p['max_abs_du']:.2e}, steps with other status "
              f"{p['steps_with_other_status']}, other iterations {p['steps_with_other_iterations']}")
    f = r["flight_profile"]
    print(f"flight profile ({f['config']}, caps {f['caps']}): every axis at its cap {f['every_axis_at_its_cap_max']:.0f} "
          f"instructions per step (budget {f['budget']:.0f}); on P1 median {f['p1_instructions_per_step']['median']:.0f}, "
          f"max {f['p1_instructions_per_step']['max']:.0f}, steps with every axis solved {f['p1_steps_all_solved']:.3f}, "
          f"axis solves {f['p1_axis_solves_solved']:.3f}, max tilt {f['p1_max_abs_tilt_rad']:.5f} rad")
    for opt, v in r["optimization_study"].items():
        print(f"  {opt}: instructions per step median {v['median']:.0f} max {v['max']:.0f}, flash {v['flash_bytes']} B")


def _print_nmpc_steps(r: dict) -> None:
    """Instructions per step over the scenarios and per scenario, with iterations and parity."""
    ins = r["instructions_per_step"]
    print(f"instructions per step on {', '.join(ins['scenarios'])} ({ins['steps']} steps): median {ins['median']:.0f}, "
          f"p99 {ins['p99']:.0f}, max {ins['max']:.0f}; {r['steps_over_budget']} steps over the budget of "
          f"{r['budget']:.0f}")
    for name, v in r["scenarios"].items():
        p = v["parity_vs_host_float"]
        print(f"  {name:<8} instructions median {v['instructions_per_step']['median']:.0f} max "
              f"{v['instructions_per_step']['max']:.0f}, ADMM iterations median {v['iterations']['median']:.0f} max "
              f"{v['iterations']['max']:.0f}; PIL vs host float: max |du| {p['max_abs_du']:.2e}"
              f"{' (bit-identical)' if p['bit_identical'] else ''}, steps with other status "
              f"{p['steps_with_other_status']}, other iterations {p['steps_with_other_iterations']}")


def print_nmpc_report(r: dict) -> None:
    """The numbers of measure_nmpc() as a short table."""
    c = r["iteration_cost"]
    _print_footprint(f"NMPC {r['solver']} {r['real']}, N = {r['N']}", r)
    _print_nmpc_steps(r)
    print(f"per ADMM iteration {c['per_iteration']:.0f}, fixed {c['fixed']:.0f}; every step at the default cap "
          f"{c['default_cap']}: {c['every_step_at_default_cap_max']:.0f}; cap within the budget "
          f"{c['cap_within_budget']} (measured {c['every_step_at_that_cap_max']:.0f}; n1_x flown with it: "
          f"{c['n1_x_steps_solved_at_that_cap']:.0%} of the steps solved)")
    print(f"footprint per N (largest N that fits the RAM: {r['largest_N_fitting_ram']}):")
    for f in r["footprint_per_N"]:
        if f["links"]:
            print(f"  N = {f['N']:>3}: flash {f['flash_bytes']:>6} B, RAM {f['ram_bytes']:>6} B (.data+.bss "
                  f"{f['data_bss_bytes']} B + stack {f['stack_bytes']} B), image RAM {f['image_ram_bytes']} B")
        else:
            print(f"  N = {f['N']:>3}: does not link, overflow {f['overflow_bytes']}")
    for N, h in r["horizons"].items():
        v = h["instructions_per_step"]
        print(f"  N = {N:>3} on n1_x: instructions per step median {v['median']:.0f}, max {v['max']:.0f}")


def print_nmpc_50_report(r: dict) -> None:
    """The numbers of measure_nmpc_50() as a short table."""
    caps = r["caps"]
    _print_footprint(f"NMPC {r['solver']} {r['real']}, N = {r['N']} ({r['config']})", r)
    _print_nmpc_steps(r)
    print(f"steps solved {r['steps_solved']:.1%}; every step at the caps ({caps['qp_max_iter']} ADMM iterations, "
          f"{caps['qp_rho_updates']} rho updates): max {r['every_step_at_cap']['max']:.0f} of {r['budget']:.0f}")
    for opt, v in r["optimization_study"].items():
        print(f"  {opt}: every step at the caps max {v['max']:.0f}, flash {v['flash_bytes']} B")
