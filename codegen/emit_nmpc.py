"""Emit the NMPC as C: CasADi-generated model or solver, jinja2-rendered glue, a Makefile, a manifest.

Layout of the output folder (one solver mode per folder):
    quad_nmpc.h              the public header (templates/nmpc/quad_nmpc.h.j2)
    quad_nmpc_prelude.h      math in the scalar type (float: maps libm to its float versions)
    quad_nmpc.c              the step: rti (templates/nmpc/quad_nmpc_rti.c.j2) or sqp (.._sqp.c.j2)
    quad_nmpc_model.c/.h     rti: CasADi codegen of one RK4 stage and its Jacobians (A as its varying
                             nonzeros; the glue multiplies by A through code unrolled over its structure)
    quad_nmpc_nlp.c/.h       sqp: CasADi codegen of sqpmethod + qrqp on the whole NLP, and its KKT residual
    Makefile                 builds libquad_nmpc.a with a C compiler alone
    manifest.json            config hash, tool versions, sizes, every file's size, SHA-256 and pin

CasADi code uses casadi_int = int and casadi_real = the scalar type, and work arrays the caller
passes: the glue allocates them statically from the sizes in the generated header, so nothing is
allocated at run time. Generation is atomic (a temporary sibling folder replaces `out`) and
deterministic (no paths, no timestamps; numbers in shortest round-trip form).
"""
from __future__ import annotations

import importlib.metadata
import json
import math
import os
from pathlib import Path

import casadi as ca
import jinja2

from . import status as st
from .config import Config, ConfigError
from .nmpc_problem import (
    NU,
    NX,
    POSITION,
    ROLL,
    YAW,
    NmpcProblem,
    build_nlp,
    ekf_prediction,
    nmpc_problem,
    reference_bounds,
    rk4_jacobian,
    state_bounds,
)
from .output import c_number, replace_atomically
from .pin import manifest_files
from .resources import TEMPLATES

SOLVERS = ("rti", "sqp")
REALS = ("float", "double")
TOOLS = ("casadi", "jinja2")


def real_cflags(real: str) -> list:
    """Compiler flags the scalar type needs: a float build must not compute in double literals."""
    return ["-fsingle-precision-constant"] if real == "float" else []


def sqp_functions(prob: NmpcProblem) -> tuple[ca.Function, ca.Function]:
    """('quad_nmpc_sqp', 'quad_nmpc_kkt'): sqpmethod + qrqp on the NLP, one SQP iteration per call,
    nothing printed; and the KKT residual of an iterate (codegen.nmpc.Nlp.kkt)."""
    nlp = build_nlp(prob)
    opts = {
        "qpsol": "qrqp", "max_iter": 1, "tol_pr": prob.settings.sqp_tol, "tol_du": prob.settings.sqp_tol,
        "print_time": False, "print_iteration": False, "print_header": False, "print_status": False,
        "error_on_fail": False, "calc_lam_p": False,
        "qpsol_options": {"print_iter": False, "print_header": False, "print_info": False,
                          "error_on_fail": False},
    }
    return ca.nlpsol("quad_nmpc_sqp", "sqpmethod", nlp.nlp, opts), nlp.kkt


def _casadi_generate(functions, name: str, folder: Path, real: str) -> None:
    cg = ca.CodeGenerator(f"{name}.c", {"casadi_int": "int", "casadi_real": real, "with_header": True})
    cg.add_include("quad_nmpc_prelude.h", True)
    for f in functions:
        cg.add(f)
    cg.generate(str(folder) + os.sep)


def a_pattern(structure, real: str) -> dict:
    """The structure of A for the rti template: per column (a_cols) and per row (a_rows) its
    structural nonzeros as {row, col, var (index into the varying nonzeros, or None), const (C
    literal of a constant entry), one (a constant 1: no multiplication)}, and na, the number of
    varying ones."""
    entries = [dict(row=e.row, col=e.col, var=e.var, one=e.value == 1.0,
                    const=None if e.value is None else c_number(e.value, real)) for e in structure]
    return dict(a_cols=[[e for e in entries if e["col"] == j] for j in range(NX)],
                a_rows=[[e for e in entries if e["row"] == i] for i in range(NX)],
                na=sum(e.var is not None for e in structure))


def ekf_context(prob: NmpcProblem, real: str) -> dict | None:
    """The EKF's numbers for templates/nmpc/ekf.c.j2 (variances, the gate squared), None when off."""
    e = prob.ekf
    if e is None:
        return None
    num = lambda v: c_number(v, real)          # noqa: E731
    return dict(meas_var=[num(v * v) for v in e.measurement_sigmas], input_var=num(e.input_sigma ** 2),
                dist_var=num(e.disturbance_sigma ** 2),
                dist_var0=num(e.initial_disturbance_sigma ** 2), gate2=num(e.gate_sigmas ** 2),
                reinit_after=e.reinit_after, noise_forgetting=num(e.noise_forgetting),
                max_noise_scale=num(e.max_noise_scale))


def render_context(prob: NmpcProblem, solver: str, real: str, config_hash: str) -> dict:
    s = prob.settings
    num = lambda v: c_number(v, real)          # noqa: E731
    common = dict(
        config_hash=config_hash, solver=solver, real=real, N=prob.N, h=num(prob.h), soft=prob.soft,
        u_min=num(prob.u_min), u_max=num(prob.u_max), us=num(prob.us),
        pi=num(math.pi), two_pi=num(2.0 * math.pi), nx=NX, nu=NU, yaw_index=YAW, roll_index=ROLL,
        px_index=POSITION.start,
        x_bound=[num(v) for v in state_bounds(prob.limits)],
        ref_bound=[num(v) for v in reference_bounds(prob.limits)],
        statuses=sorted(st.NAMES.items()), soft_limit=num(prob.soft_limit),
        max_position_error=num(prob.max_position_error), delay_steps=prob.delay_steps, ekf=ekf_context(prob, real),
    )
    if solver == "rti":
        return dict(
            common, iter_cap=s.qp_max_iter,
            iter_cap_doc="ADMM iterations of the QP per step (one SQP iteration per step)",
            solver_doc="real-time iteration: one Gauss-Newton SQP iteration per step, QP by ADMM "
                       "with a time-varying Riccati primal step.",
            iterations_doc="ADMM iterations of the QP (0: no QP was solved)",
            kkt_doc="NLP KKT residual (inf-norm) at this step's linearization point",
            Q2=[num(2.0 * v) for v in prob.Q], R2=[num(2.0 * v) for v in prob.R],
            rho=num(s.qp_rho), rho_min=num(s.qp_rho_min), rho_max=num(s.qp_rho_max),
            rho_check=s.qp_rho_check, rho_updates=s.qp_rho_updates, rho_ratio=num(s.qp_rho_ratio),
            alpha=num(s.qp_alpha), tol=num(s.qp_tol), tol_rel=num(s.qp_tol_rel),
            angle_rho_scale=num(s.qp_angle_rho_scale), soft_weight=num(prob.soft_weight),
            **a_pattern(rk4_jacobian(prob.plant, prob.h, prob.model)[1], real),
        )
    return dict(
        common, iter_cap=s.sqp_max_iter, nw=prob.nw, ng=prob.ng, tol=num(s.sqp_tol),
        iter_cap_doc="SQP iterations per step",
        solver_doc="SQP to convergence: CasADi sqpmethod with qrqp, exact Hessian (reference).",
        iterations_doc="SQP iterations (0: no solve ran)",
        kkt_doc="NLP KKT residual (inf-norm) of the returned iterate",
    )


def _manifest(prob: NmpcProblem, solver: str, real: str, config_hash: str, out: Path) -> dict:
    files = manifest_files(out)
    ekf = {} if prob.ekf is None else {"ekf": dict(vars(prob.ekf))}
    return {
        **ekf,
        "generator": "quadmpc nmpc",
        "config_hash": config_hash,
        "solver": solver,
        "real": real,
        "N": prob.N,
        "h": prob.h,
        "nlp": {"variables": prob.nw, "constraints": prob.ng},
        "settings": dict(vars(prob.settings)),
        "tools": {name: importlib.metadata.version(name) for name in TOOLS},
        "files": files,
    }


def write_nmpc_tree(prob: NmpcProblem, solver: str, real: str, config_hash: str, out: Path) -> dict:
    """Write the generated NMPC into the (new, empty) folder `out`; returns the manifest."""
    if solver not in SOLVERS:
        raise ValueError(f"solver must be one of {SOLVERS}, got {solver!r}")
    if real not in REALS:
        raise ValueError(f"real must be one of {REALS}, got {real!r}")
    if solver == "sqp" and prob.ekf is not None:
        raise ConfigError("'nmpc.estimator' = 'ekf' with 'nmpc.solver' = 'sqp': only the rti NMPC has the EKF; "
                          "use solver = 'rti' or estimator = 'none'")
    if solver == "sqp" and prob.delay_steps:
        raise ConfigError(f"'design.delay_steps' = {prob.delay_steps} with 'nmpc.solver' = 'sqp': only the rti NMPC "
                          "predicts the command in flight; use solver = 'rti'")
    out.mkdir(parents=True)
    if solver == "rti":
        model = "quad_nmpc_model"
        ekf = [] if prob.ekf is None else [ekf_prediction(prob.plant, prob.Ts, prob.model)]
        _casadi_generate([rk4_jacobian(prob.plant, prob.h, prob.model)[0]] + ekf, model, out, real)
    else:
        model = "quad_nmpc_nlp"
        _casadi_generate(list(sqp_functions(prob)), model, out, real)
    env = jinja2.Environment(loader=jinja2.FileSystemLoader(str(TEMPLATES)), undefined=jinja2.StrictUndefined,
                             keep_trailing_newline=True)
    ctx = render_context(prob, solver, real, config_hash)
    headers = ["quad_nmpc.h", "quad_nmpc_prelude.h", f"{model}.h"]
    ctx.update(sources=["quad_nmpc.c", f"{model}.c"], headers=headers, real_cflags=real_cflags(real))
    for name, template in (("quad_nmpc.h", "quad_nmpc.h.j2"), ("quad_nmpc_prelude.h", "quad_nmpc_prelude.h.j2"),
                           ("quad_nmpc.c", f"quad_nmpc_{solver}.c.j2"), ("Makefile", "Makefile.j2")):
        (out / name).write_text(env.get_template(f"nmpc/{template}").render(**ctx))
    manifest = _manifest(prob, solver, real, config_hash, out)
    (out / "manifest.json").write_text(json.dumps(manifest, indent=1, sort_keys=True) + "\n")
    return manifest


def generate_nmpc(config: Config, out: str | Path, solver: str | None = None, real: str = "float",
                  N: int | None = None) -> dict:
    """(Re)generate the NMPC of `config` into the folder `out` atomically; returns the manifest.

    solver: 'rti' or 'sqp' (default config [nmpc] solver); N overrides the horizon. A failure
    leaves a previous `out` exactly as it was.
    """
    prob = nmpc_problem(config, N)
    solver = config.nmpc.solver if solver is None else solver
    return replace_atomically(out, lambda folder: write_nmpc_tree(prob, solver, real, config.hash, folder))
