"""Monte-Carlo campaigns: one scenario flown many times by one controller, each run with its own draw
of plant mismatch, rotor bias, initial state and sensor noise; which runs hold up, and how.

    name = "t1_dispersed"
    scenario = "t1_all"            # a built-in scenario name, or a path (relative to this file)
    controller = "c"               # python | c | nmpc | nmpc-sqp | nmpc-ipopt (not pil)
    real = "float"                 # optional, as `quadmpc sil --real`
    config = "default"             # optional, as --config (a built-in name, or a path relative to this file)
    plant = "mujoco"               # optional, as `quadmpc sil --plant` (default: the config's [plant] model)
    duration_s = 20.0              # optional: overrides the scenario's
    runs = 1000
    seed = 7
    [dispersion]                   # per run, uniformly: a factor in [1 - a, 1 + a], or a [lo, hi] range
    mass = 0.10                    # on the scenario's mismatch factors
    inertia = 0.10                 # per axis
    rotor_gain = 0.05              # per rotor
    inertia_products = 0.05        # Ixy, Ixz, Iyz of the flown body in [-a, a] (or [lo, hi]) of sqrt(Iii Ijj)
    rotor_bias = [-0.1, 0.1]       # a [lo, hi] range; replaces the scenario's rotor_bias
    x0 = { px = [-0.5, 0.5], py = [-0.5, 0.5], yaw_deg = [-10, 10] }   # [lo, hi], added to the scenario's x0
    [noise]                        # replaces the scenario's [noise] (no seed: each run draws its own)
    rate = 0.005
    angle = 0.003
    velocity = 0.02
    position = 0.01
    [success]                      # when a run holds up; the defaults are SPEC §7's
    max_tilt_rad = 0.045           # true roll and pitch (inf: no bound)
    max_final_error_m = 0.1        # largest of |x|, |y|, |z| errors at the last sample
    max_unsolved_fraction = 0.001  # axis solves with status != solved / (steps x 4)

Every table is optional. A run fails when any value is not finite, any rotor command (as the
controller outputs it) leaves the rotor limits, or a [success] bound is crossed; `why` says which.

Reproducibility: run k depends on (campaign file, seed, k) only, never on the worker or the order in
which runs finish. Its generator is numpy's SeedSequence(seed, spawn_key=(k,)), the k-th child of
SeedSequence(seed).spawn; that child's first child draws the dispersions (mass, inertia, rotor_gain,
inertia_products, rotor_bias, then x0 in file order; only those the file gives), its second seeds
the run's noise. The controller is reset at
the start of every run, so a worker may fly any runs in any order.

Execution: a local process pool (every core by default), or a Dask cluster (--scheduler); the
controller is generated and built once, here, before the runs are handed out, and each worker
process designs and loads it once (a worker on another machine builds it once into its own build
cache; quadmpc.firmware_sim.paths.cache_lock keeps concurrent builds of one entry apart). Output:
runs.jsonl (one record per run, in index order) and summary.json; the histograms are drawn by
quadmpc.firmware_sim.report.plots.plot_campaign.
"""
from __future__ import annotations

import json
import math
import multiprocessing
import os
import sys
import threading
import time
import tomllib
from concurrent.futures import ProcessPoolExecutor, as_completed
from contextlib import contextmanager
from dataclasses import asdict, dataclass, replace
from pathlib import Path

import numpy as np
from quadmpc.codegen.config import PLANT_MODELS, Config, load_config
from quadmpc.codegen.design import design
from quadmpc.codegen.model import IDX, STATE_NAMES
from quadmpc.codegen.resources import CAMPAIGNS, CONFIGS, SCENARIOS, builtin, builtin_names, resolve
from quadmpc.firmware_sim.controllers import CONTROLLERS, controller_label, make_controller
from quadmpc.firmware_sim.loop.runner import fly, jsonable, write_outputs
from quadmpc.firmware_sim.loop.scenario import (
    ANGLE_STATES,
    Scenario,
    ScenarioError,
    check_keys,
    integer,
    load_scenario,
    nonnegative,
    number,
    parse_noise,
    positive,
    subtable,
)
from quadmpc.firmware_sim.loop.sensors import Noise
from tqdm import tqdm

# The campaigns of SPEC §7 (campaigns/*.toml), in the order the tables show them: the nominal level
# on T1 and P1, then each stress level on T1, each for the linear C (c: the flight profile; c10hz: the
# same at 10 Hz, configs/flight_10hz.toml; osqp: with OSQP, configs/flight_osqp.toml; osqp_host: OSQP
# without a governor, configs/osqp_host.toml) and the NMPC;
# and the nominal levels of c flown against MuJoCo (mujoco: the independent engine, where it agrees
# with the rigid-body plant) and by the presets.
CAMPAIGN_KINDS = ("c", "c10hz", "osqp", "osqp_host", "nmpc", "mujoco", "mujoco_nmpc", "crazyflie", "x500")
NOMINAL_ONLY = ("mujoco", "mujoco_nmpc", "crazyflie", "x500")    # flown at the nominal levels only (MuJoCo, the presets)
SPEC_CAMPAIGNS = tuple(f"{level}_{kind}" for level in (
    "t1_nominal", "p1_nominal", "t1_noise10x", "t1_rate_noise", "t1_delay", "t1_gust", "t1_rotor80",
    "t1_glitch5", "t1_glitch20", "t1_glitch60") for kind in CAMPAIGN_KINDS
    if kind not in NOMINAL_ONLY or level.endswith("_nominal"))
CAMPAIGN_CONTROLLERS = tuple(k for k in CONTROLLERS if k != "pil")
REALS = ("float", "double")
_TOP_KEYS = ("name", "scenario", "controller", "real", "config", "plant", "duration_s", "runs", "seed",
             "dispersion", "noise", "success")
WORST_RUNS = 10     # how many of the worst runs summary.json lists


class CampaignError(ScenarioError):
    """A campaign file is unreadable, or a field is missing, unknown or out of range."""


@dataclass(frozen=True)
class Uniform:
    """A uniform draw on [lo, hi]."""
    lo: float
    hi: float


@dataclass(frozen=True)
class Dispersion:
    mass: Uniform | None = None         # factor on the scenario's mass mismatch
    inertia: Uniform | None = None      # factor per axis
    rotor_gain: Uniform | None = None   # factor per rotor
    inertia_products: Uniform | None = None   # each product of inertia's share (Mismatch.inertia_products)
    rotor_bias: Uniform | None = None   # the rotor bias itself
    x0: tuple = ()                      # ((key, Uniform), ...): key a state name or "<angle>_deg"


@dataclass(frozen=True)
class Success:
    max_tilt_rad: float = 0.045
    max_final_error_m: float = 0.1
    max_unsolved_fraction: float = 0.001


@dataclass(frozen=True)
class Campaign:
    name: str
    scenario: Scenario          # as flown before the draws (duration_s overridden)
    controller: str             # CAMPAIGN_CONTROLLERS
    real: str                   # float | double
    config: Config
    runs: int
    seed: int
    dispersion: Dispersion
    noise: Noise | None         # each run's noise (seed replaced per run); None: none
    plant: str                  # the plant flown: PLANT_MODELS (the file's `plant`, else the config's)
    success: Success

    @property
    def label(self) -> str:
        return controller_label(self.controller, self.real)


def campaign_path(name: str | Path) -> Path:
    """The file of a campaign: a path, or a built-in campaign's name (campaigns/NAME.toml)."""
    return resolve(CAMPAIGNS, name, "campaign", CampaignError)


def _relative(value, key: str, folder: Path, builtins: Path) -> Path | str:
    """A field naming a built-in (by name) or a file relative to the campaign's folder."""
    if not isinstance(value, str) or not value:
        raise CampaignError(f"'{key}' must be a non-empty string, got {value!r}")
    if builtin(builtins, value) is not None:
        return value
    path = folder / value
    if not path.is_file():
        raise CampaignError(f"'{key}' = {value!r}: not a built-in name ({', '.join(builtin_names(builtins))}) "
                            f"and no file {path}")
    return path


def _uniform(value, name: str, factor: bool) -> Uniform:
    """[lo, hi], or (factor) a half-width a giving [1 - a, 1 + a]."""
    if factor and not isinstance(value, list):
        a = nonnegative(value, name)
        if a >= 1:
            raise CampaignError(f"'{name}' must be in [0, 1) (a factor in [1 - a, 1 + a]), got {a!r}")
        return Uniform(1.0 - a, 1.0 + a)
    if not isinstance(value, list) or len(value) != 2:
        what = "a number a in [0, 1) or a [lo, hi] range" if factor else "a [lo, hi] range"
        raise CampaignError(f"'{name}' must be {what}, got {value!r}")
    lo, hi = (number(v, f"{name}[{i}]") for i, v in enumerate(value))
    if lo > hi or (factor and lo <= 0):
        raise CampaignError(f"'{name}' = {value!r}: needs lo <= hi{' and lo > 0' if factor else ''}")
    return Uniform(lo, hi)


def _dispersion(table: dict) -> Dispersion:
    check_keys(table, ("mass", "inertia", "rotor_gain", "inertia_products", "rotor_bias", "x0"), "dispersion")
    factors = {k: _uniform(table[k], f"dispersion.{k}", True) for k in ("mass", "inertia", "rotor_gain")
               if k in table}
    if "inertia_products" in table:
        value = table["inertia_products"]
        if not isinstance(value, list):         # a half-width a: [-a, a]
            a = nonnegative(value, "dispersion.inertia_products")
            value = [-a, a]
        products = _uniform(value, "dispersion.inertia_products", False)
        if max(-products.lo, products.hi) >= 0.5:
            raise CampaignError(f"'dispersion.inertia_products' = {value!r}: each share must stay within (-0.5, 0.5), "
                                "where the body stays positive definite")
        factors["inertia_products"] = products
    x0 = subtable(table, "x0")
    check_keys(x0, STATE_NAMES + tuple(f"{a}_deg" for a in ANGLE_STATES), "dispersion.x0")
    return Dispersion(**factors,
                      rotor_bias=_uniform(table["rotor_bias"], "dispersion.rotor_bias", False)
                      if "rotor_bias" in table else None,
                      x0=tuple((k, _uniform(v, f"dispersion.x0.{k}", False)) for k, v in x0.items()))


def _success(table: dict) -> Success:
    check_keys(table, tuple(Success.__dataclass_fields__), "success")
    bounds = {}
    for key in Success.__dataclass_fields__:
        if key in table:
            value = table[key]
            if value != math.inf:       # inf: no bound
                value = positive(value, f"success.{key}")
            bounds[key] = float(value)
    return Success(**bounds)


def load_campaign(path: str | Path) -> Campaign:
    """Read and check a campaign file (or a built-in campaign by name); raises CampaignError naming
    the file and the offending field."""
    path = campaign_path(path)
    try:
        with open(path, "rb") as f:
            tree = tomllib.load(f)
        return _campaign(tree, path.parent)
    except tomllib.TOMLDecodeError as exc:
        raise CampaignError(f"{path}: not valid TOML ({exc})") from exc
    except ScenarioError as exc:
        raise CampaignError(f"{path}: {exc}") from exc


def _campaign(tree: dict, folder: Path) -> Campaign:
    check_keys(tree, _TOP_KEYS, "")
    for key in ("name", "scenario", "controller", "runs", "seed"):
        if key not in tree:
            raise CampaignError(f"'{key}' is required")
    name = tree["name"]
    if not isinstance(name, str) or not name:
        raise CampaignError(f"'name' must be a non-empty string, got {name!r}")
    if tree["controller"] not in CAMPAIGN_CONTROLLERS:
        raise CampaignError(f"'controller' = {tree['controller']!r}; allowed: {', '.join(CAMPAIGN_CONTROLLERS)}")
    real = tree.get("real", "float")
    if real not in REALS:
        raise CampaignError(f"'real' = {real!r}; allowed: {', '.join(REALS)}")
    scenario = load_scenario(_relative(tree["scenario"], "scenario", folder, SCENARIOS))
    if "duration_s" in tree:
        scenario = replace(scenario, duration_s=positive(tree["duration_s"], "duration_s"))
    config = load_config(_relative(tree["config"], "config", folder, CONFIGS) if "config" in tree else None)
    plant = tree.get("plant", config.plant.model)
    if plant not in PLANT_MODELS:
        raise CampaignError(f"'plant' = {plant!r}; allowed: {', '.join(PLANT_MODELS)}")
    noise = parse_noise(subtable(tree, "noise"), seed=False) if "noise" in tree else scenario.noise
    return Campaign(name=name, scenario=scenario, controller=tree["controller"], real=real, config=config,
                    runs=integer(tree["runs"], "runs", 1), seed=integer(tree["seed"], "seed", 0),
                    dispersion=_dispersion(subtable(tree, "dispersion")), noise=noise,
                    success=_success(subtable(tree, "success")), plant=plant)


def first_runs(c: Campaign, n: int) -> Campaign:
    """The campaign cut to its runs 0..n-1: each is the run of that index in the full campaign."""
    if not 1 <= n <= c.runs:
        raise CampaignError(f"--runs {n}: the campaign has 1..{c.runs} runs")
    return replace(c, runs=n)


def draw_run(c: Campaign, index: int) -> tuple[Scenario, dict]:
    """(the scenario of run `index`, what was drawn for it), from (seed, index) alone."""
    draws, noise_seq = np.random.SeedSequence(c.seed, spawn_key=(index,)).spawn(2)
    rng = np.random.default_rng(draws)
    d, sc = c.dispersion, c.scenario
    mm = sc.mismatch
    params = {}
    if d.mass is not None:
        params["mass"] = float(rng.uniform(d.mass.lo, d.mass.hi))
        mm = replace(mm, mass=mm.mass * params["mass"])
    if d.inertia is not None:
        params["inertia"] = rng.uniform(d.inertia.lo, d.inertia.hi, 3).tolist()
        mm = replace(mm, inertia=tuple(a * b for a, b in zip(mm.inertia, params["inertia"])))
    if d.rotor_gain is not None:
        params["rotor_gain"] = rng.uniform(d.rotor_gain.lo, d.rotor_gain.hi, 4).tolist()
        mm = replace(mm, rotor_gain=tuple(a * b for a, b in zip(mm.rotor_gain, params["rotor_gain"])))
    if d.inertia_products is not None:
        params["inertia_products"] = rng.uniform(d.inertia_products.lo, d.inertia_products.hi, 3).tolist()
        mm = replace(mm, inertia_products=tuple(a + b for a, b in zip(mm.inertia_products, params["inertia_products"])))
    bias = sc.rotor_bias
    if d.rotor_bias is not None:
        bias = params["rotor_bias"] = float(rng.uniform(d.rotor_bias.lo, d.rotor_bias.hi))
    x0 = list(sc.x0)
    if d.x0:
        params["x0"] = {}
        for key, u in d.x0:
            offset = params["x0"][key] = float(rng.uniform(u.lo, u.hi))
            state = key[:-4] if key.endswith("_deg") else key
            x0[IDX[state]] += math.radians(offset) if key.endswith("_deg") else offset
    noise = None
    if c.noise is not None:
        # a 63-bit integer: a TOML and JSON integer that names the run's noise on its own
        params["noise_seed"] = int(noise_seq.generate_state(1, np.uint64)[0]) >> 1
        noise = replace(c.noise, seed=params["noise_seed"])
    return replace(sc, mismatch=mm, rotor_bias=bias, x0=tuple(x0), noise=noise), params


def run_tilt(metrics: dict) -> float:
    """The largest true roll or pitch of a run's metrics (JSON form), rad; NaN if not finite."""
    return _worst(metrics["max_abs_roll_rad"], metrics["max_abs_pitch_rad"])


def run_final_error(metrics: dict) -> float:
    """The largest of the x, y, z errors at the last sample, m; NaN if not finite."""
    return _worst(*(metrics["final_error"][a] for a in ("x", "y", "z")))


def _worst(*values) -> float:
    v = [math.nan if x is None else float(x) for x in values]
    return math.nan if any(math.isnan(x) for x in v) else max(v)


def judge(metrics: dict, success: Success, u_min: float, u_max: float) -> list[tuple[str, str]]:
    """Why a run (its metrics, JSON form) did not hold up: [(kind, message)], empty when it did.
    kind is one of FAILURE_KINDS."""
    why = []
    if not metrics["finite"]:
        why.append(("finite", "non-finite state, measurement, command or estimate"))
    lo, hi = metrics["rotor_min"], metrics["rotor_max"]
    if lo is not None and hi is not None and (lo < u_min or hi > u_max):
        why.append(("rotor", f"rotor command in [{lo:.4g}, {hi:.4g}] leaves [{u_min:g}, {u_max:g}]"))
    for kind, value, bound, text in (
            ("tilt", run_tilt(metrics), success.max_tilt_rad, "tilt {:.4f} rad > {:g}"),
            ("final_error", run_final_error(metrics), success.max_final_error_m, "final error {:.4f} m > {:g}"),
            ("unsolved", metrics["unsolved_fraction"], success.max_unsolved_fraction, "unsolved {:.2%} > {:.2%}")):
        if not value <= bound:       # NaN crosses every bound
            why.append((kind, text.format(value, bound)))
    return why


FAILURE_KINDS = ("finite", "rotor", "tilt", "final_error", "unsolved")

# Per process: the design and controller of each (config, controller, real) flown, and one lock,
# since the generated C keeps its state in static memory (a Dask worker may run tasks in threads).
_FLEET: dict = {}
_FLYING = threading.Lock()


def _fleet(c: Campaign):
    key = (c.config.hash, c.controller, c.real)
    if key not in _FLEET:
        d = design(c.config)
        _FLEET[key] = (d, make_controller(c.controller, d, c.real))
    return _FLEET[key]


def worker_name() -> str:
    """The Dask worker's address inside a Dask worker, else this process."""
    distributed = sys.modules.get("distributed")     # imported in every Dask worker, else never here
    if distributed is not None:
        try:
            return distributed.get_worker().address
        except ValueError:
            pass
    return f"pid {os.getpid()}"


def fly_run(c: Campaign, index: int):
    """(record, run) of run `index`: the record as runs.jsonl holds it, the runner.Run."""
    with _FLYING:
        d, controller = _fleet(c)
        scenario, params = draw_run(c, index)
        run, metrics = fly(scenario, controller, d, c.plant)
    metrics["controller"] = c.label
    metrics = jsonable(metrics)
    why = judge(metrics, c.success, d.config.plant.u_min, d.config.plant.u_max)
    record = {"index": index, "params": params, "metrics": metrics, "success": not why,
              "why": "; ".join(m for _, m in why), "worker": worker_name()}
    return record, run


def fly_record(c: Campaign, index: int) -> dict:
    """The runs.jsonl record of run `index` (what a worker sends back)."""
    return fly_run(c, index)[0]


def replay(c: Campaign, index: int, out: str | Path) -> dict:
    """Fly run `index` alone, here; write out/metrics.json, trajectory.csv and run.json (its record)."""
    if not 0 <= index < c.runs:
        raise CampaignError(f"--only {index}: the campaign has runs 0..{c.runs - 1}")
    record, run = fly_run(c, index)
    out = Path(out)
    write_outputs(run, record["metrics"], out)
    (out / "run.json").write_text(json.dumps(record, indent=1) + "\n")
    return record


@contextmanager
def _executor(workers: int | None, scheduler: str | None):
    """(a concurrent.futures executor, the summary's `execution`) for the mode asked."""
    if scheduler:
        from distributed import Client
        with Client(scheduler) as client:
            if workers:
                client.wait_for_workers(workers)
            yield client.get_executor(pure=False), {"mode": "dask", "scheduler": scheduler,
                                                    "workers": len(client.nthreads())}
        return
    n = workers or len(os.sched_getaffinity(0))
    # spawn: a fresh interpreter per worker, nothing inherited from this process's threads or C state
    with ProcessPoolExecutor(n, mp_context=multiprocessing.get_context("spawn")) as pool:
        yield pool, {"mode": "local", "workers": n}


def run_campaign(c: Campaign, out: str | Path, workers: int | None = None, scheduler: str | None = None,
                 progress: bool = True) -> dict:
    """Fly every run of `c` on a local process pool (`workers` processes, default every core) or on
    the Dask cluster at `scheduler` (tcp://HOST:PORT; `workers`: wait for that many); write
    out/runs.jsonl and out/summary.json; return the summary."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    _fleet(c)       # generate and build the controller once, before any worker needs it
    start = time.perf_counter()
    records = [None] * c.runs
    with _executor(workers, scheduler) as (executor, execution):
        futures = [executor.submit(fly_record, c, k) for k in range(c.runs)]
        try:
            with tqdm(total=c.runs, desc=c.name, unit="run", disable=not progress) as bar:
                for future in as_completed(futures):
                    record = future.result()
                    records[record["index"]] = record
                    bar.update()
        except BaseException:
            for future in futures:      # a failed run (or ^C) stops the campaign, not after the rest
                future.cancel()
            raise
    wall = time.perf_counter() - start
    with open(out / "runs.jsonl", "w") as f:
        for record in records:
            f.write(json.dumps(record, allow_nan=False) + "\n")
    summary = summarize(c, records)
    summary["execution"] = execution
    summary["timing"] = {"wall_s": wall, "runs_per_s": c.runs / wall}
    (out / "summary.json").write_text(json.dumps(summary, indent=1, allow_nan=False) + "\n")
    return summary


def read_records(folder: str | Path) -> list[dict]:
    """The records of folder/runs.jsonl, in index order."""
    with open(Path(folder) / "runs.jsonl") as f:
        return [json.loads(line) for line in f]


def _percentiles(values) -> dict:
    v = np.asarray([x for x in values if not math.isnan(x)], dtype=float)
    if v.size == 0:
        return {"p50": None, "p99": None, "max": None}
    return {"p50": float(np.percentile(v, 50)), "p99": float(np.percentile(v, 99)), "max": float(v.max())}


def summarize(c: Campaign, records: list[dict]) -> dict:
    """summary.json of a campaign's records (index order), without execution and timing."""
    plant = c.config.plant
    metrics = [r["metrics"] for r in records]
    kinds = [[k for k, _ in judge(m, c.success, plant.u_min, plant.u_max)] for m in metrics]
    steps = np.array([m["steps"] for m in metrics], dtype=float)
    tilt = [run_tilt(m) for m in metrics]
    final = [run_final_error(m) for m in metrics]
    unsolved = np.array([m["unsolved_fraction"] for m in metrics], dtype=float)

    def severity(i):
        # how far past its bounds run i went (NaN: worst of all)
        ratios = (tilt[i] / c.success.max_tilt_rad, final[i] / c.success.max_final_error_m,
                  unsolved[i] / c.success.max_unsolved_fraction)
        return math.inf if any(math.isnan(r) for r in ratios) else max(ratios)

    worst = sorted(range(len(records)), key=lambda i: (records[i]["success"], -severity(i), i))[:WORST_RUNS]
    rotor_lo = [m["rotor_min"] for m in metrics if m["rotor_min"] is not None]
    rotor_hi = [m["rotor_max"] for m in metrics if m["rotor_max"] is not None]
    succeeded = sum(r["success"] for r in records)
    return {
        "campaign": c.name,
        "scenario": c.scenario.name,
        "duration_s": c.scenario.duration_s,
        "controller": c.label,
        "plant": c.plant,
        "config": c.config.hash,
        "seed": c.seed,
        "success_rule": jsonable(asdict(c.success)),      # an infinite bound (none) is null
        "runs": len(records),
        "succeeded": succeeded,
        "success_rate": succeeded / len(records),
        "failed_by": {k: sum(k in ks for ks in kinds) for k in FAILURE_KINDS},
        "nan_runs": sum(not m["finite"] for m in metrics),
        "rotor_min": min(rotor_lo) if rotor_lo else None,
        "rotor_max": max(rotor_hi) if rotor_hi else None,
        "tilt_rad": _percentiles(tilt),
        "final_error_m": _percentiles(final),
        "unsolved_fraction": float(np.sum(unsolved * steps) / np.sum(steps)),
        "fallback_fraction": float(sum(m["fallback_count"] for m in metrics) / np.sum(steps)),
        "glitches_rejected": sum(m["glitches_rejected"] for m in metrics),
        "worst_runs": [{"index": records[i]["index"], "why": records[i]["why"], "tilt_rad": _finite(tilt[i]),
                        "final_error_m": _finite(final[i]), "unsolved_fraction": records[i]["metrics"]["unsolved_fraction"]}
                       for i in worst],
    }


def _finite(v: float) -> float | None:
    return None if math.isnan(v) else v


def read_summaries(folder: str | Path) -> dict:
    """{name: summary.json of folder/name, or None where it is missing} for SPEC_CAMPAIGNS."""
    folder = Path(folder)
    return {name: json.loads((folder / name / "summary.json").read_text())
            if (folder / name / "summary.json").exists() else None for name in SPEC_CAMPAIGNS}
