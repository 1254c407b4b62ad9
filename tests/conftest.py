"""Shared fixtures: the default design, closed-loop runs cached per (controller, scenario), and a
small campaign flown in every execution mode."""
import os
import subprocess
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parent.parent
# builds of a test session go to the checkout's build cache, as `make test` sets it
os.environ.setdefault("QUADMPC_CACHE", str(ROOT / "build"))

from quadmpc.codegen.config import AXES, load_config  # noqa: E402  (the cache must be chosen first)
from quadmpc.codegen.design import design  # noqa: E402
from quadmpc.codegen.resources import SCENARIOS  # noqa: E402,F401  (tests import it from here)
from quadmpc.firmware_sim.controllers import make_controller  # noqa: E402
from quadmpc.firmware_sim.loop.runner import fly as fly_scenario  # noqa: E402

# The pins of the generation as committed (git's HEAD, not the working tree, which a developer's
# `quadmpc generate` may have rewritten): generated/manifest.json is the float build with the NMPC,
# tests/pinned/manifest_double.json the double build of the linear controller.
MANIFEST_FLOAT = "generated/manifest.json"
MANIFEST_DOUBLE = "tests/pinned/manifest_double.json"
# Largest excursion of an axis input beyond its box in the closed loops of SPEC §5: measured
# 1.08e-4 (z, float and double): OSQP's primal residual at eps_abs = 1e-4 with Ruiz scaling.
INPUT_TOL = 2e-4


def solver_config(solver: str, overrides: dict | None = None):
    """The default design with either QP solver: the active set is the default's, OSQP
    configs/osqp.toml's (its slack weights, no degraded sensing)."""
    return load_config("osqp" if solver == "osqp" else None, overrides=overrides)


def committed(path: str) -> str:
    """The text of `path` (relative to the checkout) in the commit git's HEAD points at."""
    out = subprocess.run(["git", "-C", str(ROOT), "show", f"HEAD:{path}"], capture_output=True, text=True)
    assert out.returncode == 0, f"git show HEAD:{path} failed (tests run in a git checkout): {out.stderr}"
    return out.stdout


def bad_together(d, a: str) -> tuple:
    """The axes that bad input of axis a (a state or reference entry) makes BAD_INPUT: x and y
    together in the heading frame (each mixes both), else a alone."""
    return ("x", "y") if d.config.xy_frame == "heading" and a in ("x", "y") else (a,)


def axis_boxes(d):
    """(lo (4,), hi (4,)) of the axis inputs v, x, y, z, yaw."""
    return (np.array([d.axes[a].input_lo for a in AXES]), np.array([d.axes[a].input_hi for a in AXES]))


def merged(d, v):
    """Rotor commands (..., 4) of axis inputs v (..., 4) merged without clipping or give-way."""
    return d.us + np.asarray(v) @ d.patterns


def limits_held_by_the_controller(d, run, merge_tol):
    """SPEC's "rotor commands in [0, 1.5]" asserted on what the controller computed, not on the
    final clip: every axis input v of the run inside its box (to INPUT_TOL), and the rotor commands
    are exactly the merge of v (to merge_tol: no rotor was clipped, yaw did not give way), which on
    that box keeps every rotor inside its limits; and strictly inside them (a clipped rotor would sit
    on a limit)."""
    lo, hi = axis_boxes(d)
    assert run.v is not None, "the controller reports no axis inputs"
    excess = np.maximum(run.v - hi, lo - run.v).max()
    assert excess <= INPUT_TOL, f"an axis input leaves its box by {excess}"
    gap = np.abs(run.u - merged(d, run.v)).max()
    assert gap <= merge_tol, f"rotor commands differ from the merged axis inputs by {gap}"
    p = d.config.plant
    assert p.u_min < run.u.min() and run.u.max() < p.u_max


@pytest.fixture(scope="session")
def default_design():
    """The default design."""
    return design(load_config())


@pytest.fixture(scope="session")
def fly(default_design):
    """fly(controller, scenario_name) -> (run, metrics); each pair is flown once per session.

    controller: "python", "c-float" or "c-double".
    """
    cache, controllers = {}, {}

    def _fly(kind: str, name: str):
        if (kind, name) not in cache:
            if kind not in controllers:
                base, _, real = kind.partition("-")
                controllers[kind] = make_controller(base, default_design, real or "float")
            cache[kind, name] = fly_scenario(name, controllers[kind], default_design)
        return cache[kind, name]

    return _fly


@pytest.fixture(scope="session")
def flown_campaign(tmp_path_factory):
    """A 6-run copy of the campaign t1_nominal_c flown by a one-process pool, a two-process pool
    (through the CLI) and a two-worker Dask cluster on loopback, and a 2-run, 2 s copy against
    MuJoCo (plant = "mujoco") by the one-process pool and the same cluster: (campaign file,
    {mode: folder}), modes pool1, pool2, dask, mujoco_pool1, mujoco_dask."""
    from distributed import LocalCluster
    from quadmpc.codegen.resources import CAMPAIGNS
    from quadmpc.firmware_sim.cli import main
    from quadmpc.firmware_sim.loop.campaign import load_campaign, run_campaign

    tmp = tmp_path_factory.mktemp("campaign")
    path = tmp / "small.toml"
    path.write_text((CAMPAIGNS / "t1_nominal_c.toml").read_text().replace("runs = 1000", "runs = 6"))
    c = load_campaign(path)
    mj = tmp / "mujoco.toml"
    mj.write_text(path.read_text().replace("runs = 6", "runs = 2")
                  .replace("[dispersion]", 'plant = "mujoco"\nduration_s = 2.0\n[dispersion]'))
    c_mj = load_campaign(mj)
    out = {mode: tmp / mode for mode in ("pool1", "pool2", "dask", "mujoco_pool1", "mujoco_dask")}
    run_campaign(c, out["pool1"], workers=1, progress=False)
    run_campaign(c_mj, out["mujoco_pool1"], workers=1, progress=False)
    assert main(["campaign", str(path), "--out", str(out["pool2"]), "--workers", "2"]) == 0
    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1",
                      dashboard_address=None) as cluster:
        run_campaign(c, out["dask"], scheduler=cluster.scheduler_address, progress=False)
        run_campaign(c_mj, out["mujoco_dask"], scheduler=cluster.scheduler_address, progress=False)
    return path, out
