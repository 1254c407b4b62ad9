"""The `quadmpc` command: one verb per user job. It parses, calls the stage that does the job, and
prints; nothing imports it.

    quadmpc config | design | noise-budget | generate | sil | demo | campaign | campaign-table | plot | report | bench | target | fuzz | mutate

--config takes a TOML file or a built-in config's name (default, flight, osqp, flight_osqp, ...); a scenario is a TOML file
or a built-in scenario's name (t1_all, p1_path, ...). Outputs go where --out says, or under the
current folder; builds go to the build cache (quadmpc.firmware_sim.paths).
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np
from quadmpc.codegen.config import PLANT_MODELS, ConfigError, dump_toml, load_config
from quadmpc.codegen.design import design, to_json
from quadmpc.firmware_sim.controllers import CONTROLLERS, controller_label, make_controller
from quadmpc.firmware_sim.loop.runner import fly, pin_to_one_core, write_outputs
from quadmpc.firmware_sim.loop.scenario import DEMO_SCENARIOS, ScenarioError
from quadmpc.firmware_sim.paths import results_dir
from quadmpc.firmware_sim.report.tables import bench_tables, campaign_table, read_json, read_runs, sil_table, target_table
from tqdm import tqdm


def cmd_config(args) -> int:
    cfg = load_config(args.config)
    if args.show:
        print(f"# effective config, hash {cfg.hash}")
        print(dump_toml(cfg.effective), end="")
    else:
        print(f"config ok, hash {cfg.hash}")
    return 0


def cmd_design(args) -> int:
    d = design(load_config(args.config))
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "design.json").write_text(json.dumps(to_json(d), indent=1) + "\n")
    for a, ax in d.axes.items():
        s = ax.Xf.stats
        print(f"{a:>3}: N={ax.N} K={ax.K[0].round(4).tolist()} Xf rows {s['rows_after']} "
              f"(of {s['rows_before']}, {s['iterations']} iterations, {s['lp_count']} LPs), "
              f"QP {ax.qp.nz} vars x {ax.qp.nc} constraints")
    print(f"input box ({d.box.source}): rotors in [{d.box.rotor_min:.5f}, {d.box.rotor_max:.5f}]")
    print(f"wrote {out / 'design.json'}")
    return 0


UNITS = {"w": "rad/s", "v": "m/s", "p": "m"}


def cmd_noise_budget(args) -> int:
    from quadmpc.codegen.noise_budget import noise_budget, sensor_shares
    cfg = load_config(args.config)
    d = design(cfg)
    try:
        multiples = [float(m) for m in args.multiples.split(",")]
    except ValueError:
        multiples = [-1.0]
    if not all(0.0 <= m < np.inf for m in multiples):
        print(f"quadmpc noise-budget: --multiples {args.multiples!r}: a comma-separated list of numbers >= 0",
              file=sys.stderr)
        return 2
    print(f"noise budget of config {args.config or 'default'}: the linear loop of each axis (its LQR law, its estimator) "
          f"with every sensor at a multiple of [sensors], no constraint active; sigma of the true state "
          f"about its target, (of the estimate's error), of the axis input")
    for a, ax in d.axes.items():
        sigma = [cfg.sensors.sigma(s) for s in ax.sub.states]
        for m in multiples:
            b = noise_budget(ax, sigma, m)
            k = ax.estimator.rate_levels if ax.estimator is not None else 0
            gain = ("nominal gain" if b.level == 0 else f"rate level {b.level}'s gain" if b.level <= k
                    else f"noise level {b.level - k}'s gain ({2 ** (b.level - k)}x)")
            states = []
            for j, s in enumerate(ax.sub.states):
                unit = "rad" if s in ("roll", "pitch", "yaw") else UNITS[s[0]]
                bound = max(-ax.state_min[j], ax.state_max[j])
                box = f" [bound {bound:g}, in the QP {bound - ax.state_margin[j]:.4f}]" if np.isfinite(bound) else ""
                states.append(f"{s} {b.state_sigma[j]:.4f} ({b.estimate_sigma[j]:.4f}) {unit}{box}")
            print(f"{a:>3} {m:g}x, {gain}: {', '.join(states)}; v {b.input_sigma:.4f} "
                  f"[box {ax.input_lo:g}, {ax.input_hi:g}]")
            out = ax.sub.output
            if m > 0 and np.isfinite(b.state_sigma[out]):
                shares = sensor_shares(ax, sigma, m)[:, out]
                print(f"      {ax.sub.states[out]}'s variance by sensor: "
                      + ", ".join(f"{s} {100 * f:.0f} %" for s, f in zip(ax.sub.states, shares)))
    return 0


def cmd_generate(args) -> int:
    from quadmpc.codegen.emit_linear import generate, tool_mismatches
    from quadmpc.codegen.output import file_hashes
    cfg = load_config(args.config)
    for warning in tool_mismatches():
        print(f"quadmpc generate: warning: {warning}", file=sys.stderr)
    manifest = generate(cfg, args.out, args.real, with_nmpc=True)
    local = file_hashes(Path(args.out))
    qp = ", ".join(f"{a} {q['variables']}x{q['constraints']}" for a, q in manifest["qp"].items())
    print(f"generated {args.out}/ ({args.real}, config {cfg.hash}): {len(local)} files, "
          f"{sum(f['bytes'] for f in local.values())} bytes; QPs (variables x constraints): {qp}")
    if "nmpc_not_generated" in manifest:
        print(f"quadmpc generate: the NMPC is not generated: {manifest['nmpc_not_generated']}", file=sys.stderr)
    moved = sorted(rel for rel, f in manifest["files"].items() if local[rel]["sha256"] != f["sha256"])
    if moved:
        print(f"manifest.json pins the tree; {len(moved)} files differ from the pin's bytes in the last digits "
              f"of their numbers only (another BLAS kernel): {', '.join(moved)}")
    return 0


def cmd_sil(args) -> int:
    print(pin_to_one_core())
    d = design(load_config(args.config))
    run, metrics = fly(args.scenario, make_controller(args.controller, d, args.real), d, args.plant)
    metrics["controller"] = controller_label(args.controller, args.real)
    write_outputs(run, metrics, Path(args.out))
    print(f"plant: {run.plant}")
    print(sil_table([(run.scenario, metrics)]))
    print(f"wrote {args.out}/metrics.json and trajectory.csv")
    return 0


def cmd_demo(args) -> int:
    out = Path(args.out)
    if args.table:
        print(sil_table(read_runs(out, DEMO_SCENARIOS)))
        return 0
    print(pin_to_one_core())
    cfg = load_config(args.config)
    print(f"design (config hash {cfg.hash}) ...")
    d = design(cfg)
    controller = make_controller(args.controller, d, args.real)
    rows = []
    for name in tqdm(DEMO_SCENARIOS, desc="flying", unit="scenario"):
        run, metrics = fly(name, controller, d)
        metrics["controller"] = controller_label(args.controller, args.real)
        write_outputs(run, metrics, out / name)
        rows.append((name, metrics))
    print(f"controller: {args.controller}; settling times in s (SPEC §5: within 8 s), angles in rad, "
          "step time in microseconds (C: clock inside C; python: wall time)")
    print(sil_table(rows))
    print(f"runs written under {out}/")
    return 0


def cmd_campaign(args) -> int:
    from quadmpc.firmware_sim.loop.campaign import first_runs, load_campaign, replay, run_campaign
    c = load_campaign(args.campaign)
    if args.runs is not None:
        c = first_runs(c, args.runs)
    out = Path(args.out)
    if args.only is not None:
        record = replay(c, args.only, out)
        print(json.dumps({k: record[k] for k in ("index", "params", "success", "why")}))
        print(f"wrote {out}/metrics.json, trajectory.csv and run.json")
        return 0
    # the histograms need matplotlib (the plots extra): imported before the runs, so a missing one
    # stops the campaign at once rather than after it has flown
    from quadmpc.firmware_sim.report.plots import plot_campaign
    s = run_campaign(c, out, workers=args.workers, scheduler=args.scheduler)
    paths = plot_campaign(out)
    print(f"{c.name} ({s['controller']} on {s['scenario']}, {s['execution']['mode']}, "
          f"{s['execution']['workers']} workers, {s['timing']['wall_s']:.0f} s): {s['succeeded']}/{s['runs']} "
          f"held up; tilt p99 {s['tilt_rad']['p99']:.4f} rad, final error p99 {s['final_error_m']['p99']:.4f} m, "
          f"unsolved {100 * s['unsolved_fraction']:.2f} %")
    print(f"wrote {out}/runs.jsonl, summary.json, {', '.join(p.name for p in paths)}")
    return 0


def cmd_campaign_table(args) -> int:
    from quadmpc.firmware_sim.loop.campaign import read_summaries
    summaries = read_summaries(args.results)
    if args.kind:
        summaries = {name: s for name, s in summaries.items() if name.endswith("_" + args.kind)}
    print(campaign_table(summaries, args.results))
    return 0


def cmd_plot(args) -> int:
    from quadmpc.firmware_sim.report.plots import plot_run, plot_terminal_sets, tilt_bound
    cfg = load_config(args.config)
    paths = []
    for folder in args.runs:
        paths += plot_run(folder, tilt=tilt_bound(cfg))
    if args.design:
        paths += plot_terminal_sets(design(cfg), args.design)
    if not paths:
        print("quadmpc plot: give run directories and/or --design OUT", file=sys.stderr)
        return 2
    for p in paths:
        print(f"wrote {p}")
    return 0


def cmd_report(args) -> int:
    from quadmpc.firmware_sim.report.page import build
    print(f"wrote {build(Path(args.out))}")
    return 0


def cmd_bench(args) -> int:
    parts = args.parts.split(",")
    if args.table:
        print(bench_tables(results_dir(), parts))
        return 0
    from quadmpc.firmware_sim.bench import certify, linear, nmpc, osqp_study, qp
    from quadmpc.firmware_sim.bench.peers import run as peers
    if "certify" in parts:
        certify.run()
    if "linear" in parts:
        linear.run()
    if "nmpc" in parts:
        nmpc.run()
    if "osqp" in parts:
        osqp_study.run()
    if "qp" in parts:
        qp.run(**({"count": args.samples} if args.samples else {}))
    if "peers" in parts:
        return peers.main([])
    return 0


def cmd_target(args) -> int:
    from quadmpc.firmware_sim.target.measure import MEASUREMENTS, measure
    from quadmpc.firmware_sim.target.summary import print_report
    parts = tuple(args.parts.split(",")) if args.parts else tuple(MEASUREMENTS)
    unknown = [p for p in parts if p not in MEASUREMENTS]
    if unknown:
        print(f"quadmpc target: --parts {args.parts!r}: unknown {', '.join(unknown)}; allowed: "
              f"{', '.join(MEASUREMENTS)}", file=sys.stderr)
        return 2
    if args.config is not None:
        from quadmpc.firmware_sim.target.measure import config_part, measure_config
        parts = (config_part(args.config),)
    if args.table:
        print(target_table(read_json(results_dir() / "target.json") or {}, parts))
        return 0
    if args.config is not None:
        name, result = measure_config(args.config)
        print_report({name: result})
        return 0
    results = measure(parts=parts)
    print_report({p: results[p] for p in parts})     # results/target.json keeps the other parts' last runs
    return 0


def cmd_mutate(args) -> int:
    from quadmpc.firmware_sim.mutation import main as mutate
    mutate(parts=tuple(args.parts.split(",")), names=args.only)
    return 0


def cmd_toolchain(args) -> int:
    from quadmpc.firmware_sim.target.toolchain import ensure_toolchain
    ensure_toolchain()
    print("cross toolchain and QEMU present")
    return 0


def cmd_fuzz(args) -> int:
    from quadmpc.firmware_sim.fuzz.run import fuzz, merge
    from quadmpc.firmware_sim.fuzz.targets import by_name
    targets = by_name(args.targets.split(",") if args.targets else [])
    corpus = Path(args.corpus) if args.corpus else None
    if args.merge and corpus is None:
        print("quadmpc fuzz: --merge needs --corpus", file=sys.stderr)
        return 2
    failed = fuzz(args.seconds, targets, corpus)
    if args.merge:
        for t in targets:
            print(f"{t.name}: {merge(t, corpus)} inputs in {corpus / t.name}")
    print(f"fuzz: {failed} of {len(targets)} targets with findings")
    return 1 if failed else 0


def main(argv=None) -> int:
    from quadmpc.firmware_sim.loop.campaign import CAMPAIGN_KINDS
    parser = argparse.ArgumentParser(prog="quadmpc", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True)
    config_help = "a config file, or a built-in config's name (default, flight, osqp, flight_osqp, ...)"

    def verb(name, func, help, config=True):
        p = sub.add_parser(name, help=help)
        if config:
            p.add_argument("--config", help=config_help)
        p.set_defaults(func=func)
        return p

    p = verb("config", cmd_config, "check a config; --show prints the effective config")
    p.add_argument("--show", action="store_true")
    p = verb("design", cmd_design, "run the offline design, write DIR/design.json")
    p.add_argument("--out", required=True)
    p = verb("noise-budget", cmd_noise_budget, "the spread sensor noise causes in each axis' linear loop (LQG "
                                               "covariance)")
    p.add_argument("--multiples", default="1,10", help="comma-separated multiples of [sensors] (default 1,10)")
    p = verb("generate", cmd_generate, "design and emit the C controllers (linear and NMPC)")
    p.add_argument("--out", default="generated")
    p.add_argument("--real", default="float", choices=("float", "double"))
    p = verb("sil", cmd_sil, "fly one scenario in the loop")
    p.add_argument("scenario", help="a scenario file, or a built-in scenario's name (t1_all, p1_path, ...)")
    p.add_argument("--controller", default="python", choices=CONTROLLERS)
    p.add_argument("--real", default="float", choices=("float", "double"))
    p.add_argument("--plant", choices=PLANT_MODELS,
                   help="the plant to fly (default: the config's [plant] model): seed (SPEC §1's model), rigid "
                        "(the rigid body), mujoco (MuJoCo, [plant] mjcf)")
    p.add_argument("--out", default="results/sil")
    p = verb("demo", cmd_demo, "design, generate, build, fly the reference scenarios, print the table")
    p.add_argument("--controller", default="c", choices=CONTROLLERS)
    p.add_argument("--real", default="float", choices=("float", "double"))
    p.add_argument("--out", default="results/demo")
    p.add_argument("--table", action="store_true", help="print the table of the runs in --out, flying nothing")
    p = verb("campaign", cmd_campaign, "a Monte-Carlo campaign: runs.jsonl, summary.json, histograms",
             config=False)
    p.add_argument("campaign", help="a campaign file, or a built-in campaign's name (t1_nominal_c, ...)")
    p.add_argument("--out", required=True, metavar="DIR")
    p.add_argument("--workers", type=int, metavar="N",
                   help="local processes (default: every core); with --scheduler, wait for N Dask workers")
    p.add_argument("--scheduler", metavar="ADDRESS", help="a Dask scheduler, tcp://HOST:PORT")
    p.add_argument("--only", type=int, metavar="K", help="replay run K alone, writing its trajectory and metrics")
    p.add_argument("--runs", type=int, metavar="N",
                   help="fly runs 0..N-1 only (the same runs as in the full campaign: a quicker look)")
    p = verb("campaign-table", cmd_campaign_table, "the built-in campaigns' results as a Markdown table",
             config=False)
    p.add_argument("--results", default="results/campaigns", metavar="DIR")
    p.add_argument("--kind", choices=CAMPAIGN_KINDS, help="only the campaigns of this controller kind (c: the flight "
                                                          "profile, c10hz: at 10 Hz, osqp: with OSQP, osqp_host: OSQP "
                                                          "without a governor, nmpc (with mujoco_nmpc), mujoco: c "
                                                          "against MuJoCo, mujoco_nmpc: the NMPC against it, "
                                                          "crazyflie, x500: the presets)")
    p = verb("plot", cmd_plot, "figures of SIL run directories; --design OUT: the terminal sets")
    p.add_argument("runs", nargs="*", help="run directories (trajectory.csv + metrics.json)")
    p.add_argument("--design", metavar="OUT")
    p = verb("report", cmd_report, "fly the report's scenarios, draw its figures, write OUT/index.html",
             config=False)
    p.add_argument("--out", default="report")
    p = verb("bench", cmd_bench, "timing, instruction counts and the peers (results/bench_*.json)", config=False)
    p.add_argument("--parts", default="linear,nmpc,qp,osqp,peers",
                   help="comma-separated subset of linear,nmpc,qp,osqp,peers,certify (certify: not by default)")
    p.add_argument("--samples", type=int, metavar="N",
                   help="qp: feasible parameters sampled per axis (default 1e5, as issue 12 asks)")
    p.add_argument("--table", action="store_true", help="print the parts' Markdown tables from results/bench_*.json, "
                                                        "measuring nothing")
    p = verb("target", cmd_target, "the Cortex-M4F build in QEMU: footprint, instructions, PIL parity "
                                   "(results/target.json)", config=False)
    p.add_argument("--parts", default="", help="comma-separated subset of linear,linear_osqp,nmpc,nmpc_50,"
                                               "linear_active_set_10hz (default: all)")
    p.add_argument("--table", action="store_true", help="print the parts' Markdown table from results/target.json, "
                                                        "measuring nothing")
    p.add_argument("--config", help="measure this config's linear MPC with the active-set solver instead of the "
                                    "parts (a built-in's name, e.g. crazyflie, or a file); kept in "
                                    "results/target.json as linear_active_set_NAME")
    p = verb("fuzz", cmd_fuzz, "libFuzzer on the generated C (clang from Debian, needs root to install)",
             config=False)
    p.add_argument("--seconds", type=float, default=300, help="fuzzing time of all targets together")
    p.add_argument("--targets", default="", help="comma-separated target names (default: all)")
    p.add_argument("--corpus", help="committed inputs, one folder per target (read; written with --merge)")
    p.add_argument("--merge", action="store_true", help="merge the inputs found into --corpus")
    p = verb("mutate", cmd_mutate, "mutation testing: C template mutants and cosmic-ray on the design's safety-"
                                   "relevant code, each on a copy of the tree (results/mutation.json)", config=False)
    p.add_argument("--parts", default="c,python", help="comma-separated subset of c,python")
    p.add_argument("--only", default="", help="only the C mutants whose name contains this")
    verb("toolchain", cmd_toolchain, "install the cross toolchain and QEMU (Debian, needs root)", config=False)
    args = parser.parse_args(argv)
    try:
        return args.func(args)
    except (ConfigError, ScenarioError) as exc:
        print(f"quadmpc: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
