"""The `quadmpc` command: config, design, sil, demo."""
from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path

from codegen.config import ConfigError, dump_toml, load_config
from codegen.controller import ReferenceController
from codegen.design import design, to_json

from .metrics import compute_metrics
from .nmpc_sil import NMPC_CONTROLLERS, make_nmpc_controller
from .runner import run_scenario, write_outputs
from .scenario import ScenarioError, load_scenario

ROOT = Path(__file__).resolve().parent.parent
SCENARIOS = ROOT / "scenarios"
DEMO_SCENARIOS = ("r1_x_pos", "r1_x_neg", "r1_y_pos", "r1_y_neg", "r1_z_pos", "r1_z_neg",
                  "r1_yaw_pos", "r1_yaw_neg", "t1_x", "t1_y", "t1_z", "t1_yaw", "t1_all", "p1_path",
                  "d1_t1_z", "d1_t1_z_noest", "d1_t1_all", "d1_path", "d1_path_noest")
CONTROLLERS = ("python", "c", "pil") + NMPC_CONTROLLERS


def make_controller(kind: str, d, real: str = "float"):
    """The controller `kind` for design d: the Python reference, the generated linear C
    (float/double) on the host, the same C on the emulated Cortex-M4F (pil: its step time is the
    instruction count at 168 MHz), or an NMPC (rti C, sqp C, IPOPT; see firmware_sim.nmpc_sil)."""
    if kind == "python":
        return ReferenceController(d)
    if kind == "c":
        from .c_controller import CController, generated_dir
        return CController(generated_dir(d.config, real))
    if kind == "pil":
        if real != "float":
            raise ValueError("the PIL target runs the float build only")
        from .c_controller import generated_dir
        from .pil import PILController, build_firmware, ensure_toolchain
        ensure_toolchain()
        return PILController(build_firmware(generated_dir(d.config, "float")), count_instructions=True)
    if kind in NMPC_CONTROLLERS:
        return make_nmpc_controller(kind, d.config, real=real)
    raise ValueError(f"unknown controller {kind!r}; allowed: {', '.join(CONTROLLERS)}")


def fly(scenario_path: Path, controller, d) -> dict:
    sc = load_scenario(scenario_path)
    run = run_scenario(sc, controller, d.config.plant, d.config.Ts)
    return run, compute_metrics(run)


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


def cmd_generate(args) -> int:
    from codegen.emit import generate

    from .c_controller import GENERATED, refresh_generated
    cfg = load_config(args.config)
    if Path(args.out).resolve() == GENERATED:
        manifest = refresh_generated(cfg, args.real)
    else:
        manifest = generate(cfg, args.out, args.real, with_nmpc=True)
    total = sum(f["bytes"] for f in manifest["files"].values())
    qp = ", ".join(f"{a} {q['variables']}x{q['constraints']}" for a, q in manifest["qp"].items())
    print(f"generated {args.out}/ ({args.real}, config {cfg.hash}): {len(manifest['files'])} files, "
          f"{total} bytes; QPs (variables x constraints): {qp}")
    return 0


def pin_to_one_core() -> str:
    """Pin this process to the last CPU, as a flight controller has its processor to itself."""
    cpu = max(os.sched_getaffinity(0))
    os.sched_setaffinity(0, {cpu})
    return f"timed on cpu {cpu} (process pinned)"


def cmd_sil(args) -> int:
    print(pin_to_one_core())
    d = design(load_config(args.config))
    run, metrics = fly(Path(args.scenario), make_controller(args.controller, d, args.real), d)
    metrics["controller"] = f"{args.controller}-{args.real}" if args.controller in ("c", "nmpc", "pil") else args.controller
    write_outputs(run, metrics, Path(args.out))
    print(format_table([(run.scenario, metrics)]))
    print(f"wrote {args.out}/metrics.json and trajectory.csv")
    return 0


def _fmt(v, spec=".2f"):
    return "  -  " if v is None else format(v, spec)


def format_table(rows) -> str:
    head = (f"{'scenario':<15} {'settle x':>8} {'y':>6} {'z':>6} {'yaw':>6}  {'err z mm':>8} "
            f"{'|roll|':>7} {'|pitch|':>7} {'rotor min':>9} {'max':>6}  {'step us med':>11} "
            f"{'p99':>6} {'max':>7}  {'fallback':>8}")
    lines = [head, "-" * len(head)]
    for name, m in rows:
        st = m["settling_time_s"]
        # the C clock when there is one (no Python call overhead), else the wall time around the call
        solve = m["solve_time_c_us"] or m["solve_time_us"]
        fallbacks = sum(v for k, v in m["status_counts"].items() if k != "solved")
        lines.append(
            f"{name:<15} {_fmt(st['x']):>8} {_fmt(st['y']):>6} {_fmt(st['z']):>6} {_fmt(st['yaw']):>6}  "
            f"{m['final_error']['z'] * 1e3:>8.2f} {m['max_abs_roll_rad']:>7.4f} "
            f"{m['max_abs_pitch_rad']:>7.4f} {m['rotor_min']:>9.4f} {m['rotor_max']:>6.4f}  "
            f"{solve['median']:>11.1f} {solve['p99']:>6.0f} {solve['max']:>7.0f}  {fallbacks:>8d}")
    return "\n".join(lines)


def cmd_demo(args) -> int:
    print(pin_to_one_core())
    cfg = load_config(args.config)
    print(f"design (config hash {cfg.hash}) ...")
    d = design(cfg)
    controller = make_controller(args.controller, d, args.real)
    rows = []
    out = Path(args.out)
    for name in DEMO_SCENARIOS:
        run, metrics = fly(SCENARIOS / f"{name}.toml", controller, d)
        metrics["controller"] = args.controller
        write_outputs(run, metrics, out / name)
        rows.append((name, metrics))
        print(f"  flew {name}", file=sys.stderr)
    print(f"controller: {args.controller}; settling times in s (SPEC §5: within 8 s), angles in rad, "
          "step time in microseconds (C: clock inside C; python: wall time)")
    print(format_table(rows))
    print(f"runs written under {out}/")
    return 0


def cmd_plot(args) -> int:
    from .plots import plot_run, plot_terminal_sets
    paths = []
    for folder in args.runs:
        paths += plot_run(folder)
    if args.design:
        paths += plot_terminal_sets(design(load_config(args.config)), args.design)
    if not paths:
        print("quadmpc plot: give run directories and/or --design OUT", file=sys.stderr)
        return 2
    for p in paths:
        print(f"wrote {p}")
    return 0


def cmd_report(args) -> int:
    from .report import build
    print(f"wrote {build()}")
    return 0


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="quadmpc", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True)
    p = sub.add_parser("config", help="check a config; --show prints the effective config")
    p.add_argument("--config")
    p.add_argument("--show", action="store_true")
    p.set_defaults(func=cmd_config)
    p = sub.add_parser("design", help="run the offline design, write DIR/design.json")
    p.add_argument("--config")
    p.add_argument("--out", required=True)
    p.set_defaults(func=cmd_design)
    p = sub.add_parser("generate", help="design and emit the C controller")
    p.add_argument("--config")
    p.add_argument("--out", default=str(ROOT / "generated"))
    p.add_argument("--real", default="float", choices=("float", "double"))
    p.set_defaults(func=cmd_generate)
    p = sub.add_parser("sil", help="fly one scenario in the loop")
    p.add_argument("scenario")
    p.add_argument("--controller", default="python", choices=CONTROLLERS)
    p.add_argument("--real", default="float", choices=("float", "double"))
    p.add_argument("--config")
    p.add_argument("--out", default="results/sil")
    p.set_defaults(func=cmd_sil)
    p = sub.add_parser("demo", help="design, then fly the reference scenarios and print the table")
    p.add_argument("--controller", default="c", choices=CONTROLLERS)
    p.add_argument("--real", default="float", choices=("float", "double"))
    p.add_argument("--config")
    p.add_argument("--out", default="results/demo")
    p.set_defaults(func=cmd_demo)
    p = sub.add_parser("plot", help="figures of SIL run directories; --design OUT: the terminal sets")
    p.add_argument("runs", nargs="*", help="run directories (trajectory.csv + metrics.json)")
    p.add_argument("--design", metavar="OUT")
    p.add_argument("--config")
    p.set_defaults(func=cmd_plot)
    p = sub.add_parser("report", help="fly the report's scenarios, draw its figures, write report/index.html")
    p.set_defaults(func=cmd_report)
    args = parser.parse_args(argv)
    try:
        return args.func(args)
    except (ConfigError, ScenarioError) as exc:
        print(f"quadmpc: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
