"""Per-axis step status codes, shared by the Python reference controller and the generated C.

0 means the QP was solved and its first input applied; every other code means the axis applied
its fallback instead: the saturated LQR law on an error governed into the terminal set (see
codegen.controller.fallback), or on bad input the trim input.
"""
SOLVED = 0
MAX_ITER = 1            # iteration cap reached before the tolerances were met
PRIMAL_INFEASIBLE = 2   # the QP has no feasible point (e.g. state outside the feasible set)
DUAL_INFEASIBLE = 3
SOLVER_ERROR = 4        # any other non-solved solver status (e.g. solved inaccurate, non-convex)
TARGET_UNREACHABLE = 5  # the steady-state target violates the constraints
BAD_INPUT = 6           # non-finite or implausible state or reference; observer and warm start untouched

NAMES = {
    SOLVED: "solved",
    MAX_ITER: "max_iter",
    PRIMAL_INFEASIBLE: "primal_infeasible",
    DUAL_INFEASIBLE: "dual_infeasible",
    SOLVER_ERROR: "solver_error",
    TARGET_UNREACHABLE: "target_unreachable",
    BAD_INPUT: "bad_input",
}
