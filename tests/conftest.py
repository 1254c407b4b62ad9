"""Shared fixtures: the default design, and closed-loop runs cached per (controller, scenario)."""
from pathlib import Path

import pytest

from codegen.config import load_config
from codegen.design import design
from firmware_sim.c_controller import refresh_generated
from firmware_sim.cli import make_controller
from firmware_sim.metrics import compute_metrics
from firmware_sim.runner import run_scenario
from firmware_sim.scenario import load_scenario

ROOT = Path(__file__).resolve().parent.parent
SCENARIOS = ROOT / "scenarios"
# generated/manifest.json as committed, read before the session regenerates generated/
COMMITTED_MANIFEST = (ROOT / "generated" / "manifest.json").read_text()


@pytest.fixture(scope="session")
def default_design():
    """The default design, with generated/ regenerated from the code under test (the C flown by the
    tests is never a stale build)."""
    cfg = load_config()
    refresh_generated(cfg)
    return design(cfg)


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
            sc = load_scenario(SCENARIOS / f"{name}.toml")
            run = run_scenario(sc, controllers[kind], default_design.config.plant, default_design.config.Ts)
            cache[kind, name] = run, compute_metrics(run)
        return cache[kind, name]

    return _fly
