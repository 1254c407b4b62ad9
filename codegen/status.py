"""Per-axis step status codes, shared by the Python reference controller and the generated C.

0 means the QP was solved and its first input applied; every other code means the axis applied
its fallback instead: the saturated LQR law on an error governed into the terminal set (see
codegen.controller.fallback), or on bad input the trim input.
"""
SOLVED = 0
MAX_ITER = 1            # iteration cap reached before the tolerances were met
PRIMAL_INFEASIBLE = 2   # the QP has no feasible point (e.g. state outside the feasible set)
DUAL_INFEASIBLE = 3
SOLVER_ERROR = 4        # any other non-solved solver status (e.g. solved inaccurate, non-convex), or a
                        # "solved" plan whose first input leaves the hard input box (below)
TARGET_UNREACHABLE = 5  # the steady-state target violates the constraints
BAD_INPUT = 6           # non-finite or implausible state or reference; observer and warm start untouched

# A plan the solver calls solved must keep the QP's hard input box; one whose first input lies
# outside it by more than this share of the box's width is a wrong answer (float rounding in the
# active set before its final check read the data's two parts: 1e8 for a state at 1 rad of roll),
# so the axis falls back. Approximate solutions (OSQP's eps, the float active set's 5.7e-3 at worst
# on 1e5 sampled QPs) stay well inside.
INPUT_BOX_SLACK = 0.5


def within_input_box(v: float, lo: float, hi: float) -> bool:
    """Whether a solved plan's first input v keeps the input box [lo, hi] up to INPUT_BOX_SLACK."""
    slack = INPUT_BOX_SLACK * (hi - lo)
    return lo - slack <= v <= hi + slack


NAMES = {
    SOLVED: "solved",
    MAX_ITER: "max_iter",
    PRIMAL_INFEASIBLE: "primal_infeasible",
    DUAL_INFEASIBLE: "dual_infeasible",
    SOLVER_ERROR: "solver_error",
    TARGET_UNREACHABLE: "target_unreachable",
    BAD_INPUT: "bad_input",
}
