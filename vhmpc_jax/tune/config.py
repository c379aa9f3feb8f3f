"""The tuner's configuration file (``configs/tune/*.toml``), validated, with a hash.

Paths inside the file are relative to the file. Every error is one line naming the file
and the key (:class:`vhmpc_jax.config.ConfigError`). The hash covers every resolved
setting that changes the evaluations (the robot, the scenarios, the search and its seed),
so a checkpoint can refuse to resume under another configuration.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
from dataclasses import dataclass
from pathlib import Path

from vhmpc_jax.config import (
    ConfigError,
    RobotConfig,
    Scenario,
    _read_toml,
    _Table,
    load_robot,
    load_scenario_set,
)


@dataclass(frozen=True)
class TuneConfig:
    """A resolved tuning run: what is evaluated, how, and how the search runs."""

    source: str
    robot: RobotConfig
    scenarios: tuple[Scenario, ...]  # one (the paper) or a set (robust mode)
    aggregate: str  # "mean" or "worst" over the scenarios (one scenario: either)
    mode: str = "fixed"  # plant mode: "fixed" (JAX or IPOPT) or "realtime" (IPOPT)
    # evaluator: "jax" (batched), "ipopt" (reference, process pool) or "ipopt_tree" (the
    # reference, sharing the steps episodes have in common: vhmpc_jax/loop/tree.py)
    solver: str = "jax"
    seed: int = 1
    population: int = 50
    generations: int = 200  # after the initial population
    threshold: tuple[float, float] = (0.2, 3.0)  # switching distance at the training obstacle, m
    large_horizon: tuple[int, int] = (2, 20)
    crossover_prob: float = 1.0
    crossover_eta: float = 2.0
    mutation_prob: float = 0.4  # per variable (see docs/tuning.md)
    mutation_eta: float = 5.0
    safe_threshold: float = 60.0  # selection: safeFun below this (see docs/tuning.md)
    hv_reference: tuple[float, float] = (200.0, 200.0)
    validate: int = 10  # front members re-evaluated with IPOPT, besides the selected one
    workers: int = 2  # IPOPT processes (validation, --solver ipopt)
    grid_distances: int = 100

    @property
    def evaluations(self) -> int:
        return self.population * (self.generations + 1)

    def identity(self) -> dict:
        """Everything that changes the evaluations or the search, as JSON-able data."""
        skip = {"source", "validate", "workers", "grid_distances", "safe_threshold", "hv_reference"}
        out = {}
        for f in dataclasses.fields(self):
            if f.name in skip:
                continue
            v = getattr(self, f.name)
            if f.name == "robot":
                v = repr(dataclasses.replace(v, source=""))
            elif f.name == "scenarios":
                v = [repr(dataclasses.replace(s, source="")) for s in v]
            out[f.name] = v if isinstance(v, (int, float, str)) else json.loads(json.dumps(v, default=str))
        return out

    def digest(self) -> str:
        text = json.dumps(self.identity(), sort_keys=True)
        return hashlib.sha256(text.encode()).hexdigest()[:16]

    def with_overrides(self, **kw) -> TuneConfig:
        """A copy with command-line overrides (None values ignored), validated."""
        kw = {k: v for k, v in kw.items() if v is not None}
        cfg = dataclasses.replace(self, **kw)
        where = "command line"
        if cfg.population < 4:
            raise ConfigError(f"{where}: --pop: expected an integer ≥ 4, got {cfg.population}")
        if cfg.generations < 0:
            raise ConfigError(f"{where}: --generations: expected an integer ≥ 0, got {cfg.generations}")
        if cfg.mode == "realtime" and cfg.solver != "ipopt":
            raise ConfigError(
                f"{where}: --mode realtime needs solver = 'ipopt' (the measured rate); the "
                f"{cfg.solver} evaluator runs the fixed plant mode"
            )
        return cfg


def _pair(t: _Table, key: str, default, lo, hi, integer: bool):
    kind = "integers" if integer else "numbers"
    expected = f"[min, max], two {kind} with {lo} ≤ min < max ≤ {hi}"
    v = t._raw(key, list(default), expected)
    ok = (
        isinstance(v, list)
        and len(v) == 2
        and all(isinstance(c, int if integer else (int, float)) and not isinstance(c, bool) for c in v)
        and lo <= v[0] < v[1] <= hi
    )
    if not ok:
        raise t.fail(key, expected, v)
    return (int(v[0]), int(v[1])) if integer else (float(v[0]), float(v[1]))


def load_tune_config(path: str | Path) -> TuneConfig:
    """Read and validate a tuner configuration file."""
    data, name = _read_toml(path)
    base = Path(name).parent
    top = _Table(data, name)
    d = TuneConfig("", RobotConfig(), (), "mean")
    robot = load_robot(base / top.string("robot"))
    scenario_file = top.string("scenario")
    scenarios = load_scenario_set(base / scenario_file).scenarios
    mode = top.string("mode", d.mode, choices=("fixed", "realtime"))
    solver = top.string("solver", d.solver, choices=("jax", "ipopt", "ipopt_tree"))
    seed = top.integer("seed", d.seed, check=lambda v: v >= 0, expected="a non-negative integer")

    s = top.table("search")
    population = s.integer("population", d.population, check=lambda v: v >= 4, expected="an integer ≥ 4")
    generations = s.integer("generations", d.generations, check=lambda v: v >= 0, expected="an integer ≥ 0")
    threshold = _pair(s, "threshold", d.threshold, 0.0, 1e3, integer=False)
    large = _pair(s, "large_horizon", d.large_horizon, robot.horizon_min, robot.horizon_max, integer=True)
    aggregate = s.string("aggregate", d.aggregate, choices=("mean", "worst"))
    s.finish()

    o = top.table("operators")
    pos = dict(check=lambda v: v > 0, expected="a positive number")
    prob = dict(check=lambda v: 0 <= v <= 1, expected="a probability in [0, 1]")
    crossover_prob = o.number("crossover_prob", d.crossover_prob, **prob)
    crossover_eta = o.number("crossover_eta", d.crossover_eta, **pos)
    mutation_prob = o.number("mutation_prob", d.mutation_prob, **prob)
    mutation_eta = o.number("mutation_eta", d.mutation_eta, **pos)
    o.finish()

    sel = top.table("selection")
    safe_threshold = sel.number("safe_threshold", d.safe_threshold, **pos)
    hv_reference = sel.vector("hv_reference", 2, d.hv_reference)
    sel.finish()

    v = top.table("validation")
    validate = v.integer("members", d.validate, check=lambda x: x >= 0, expected="an integer ≥ 0")
    workers = v.integer("workers", d.workers, check=lambda x: x >= 1, expected="an integer ≥ 1")
    v.finish()

    g = top.table("grid")
    grid = g.integer("distances", d.grid_distances, check=lambda x: x >= 2, expected="an integer ≥ 2")
    g.finish()
    top.finish()

    cfg = TuneConfig(
        source=name,
        robot=robot,
        scenarios=scenarios,
        aggregate=aggregate,
        mode=mode,
        solver=solver,
        seed=seed,
        population=population,
        generations=generations,
        threshold=threshold,
        large_horizon=large,
        crossover_prob=crossover_prob,
        crossover_eta=crossover_eta,
        mutation_prob=mutation_prob,
        mutation_eta=mutation_eta,
        safe_threshold=safe_threshold,
        hv_reference=hv_reference,
        validate=validate,
        workers=workers,
        grid_distances=grid,
    )
    if cfg.mode == "realtime" and cfg.solver != "ipopt":
        raise ConfigError(
            f"{name}: key 'mode': 'realtime' needs solver = 'ipopt'; the {cfg.solver} evaluator is fixed-mode"
        )
    return cfg
