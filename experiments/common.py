"""What every experiment shares: running configurations, saving and reading runs, machine info."""

from __future__ import annotations

import argparse
import contextlib
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from vhmpc_jax.config import CONFIG_DIR, RobotConfig, Scenario, load_robot, load_scenario
from vhmpc_jax.io.machine import describe
from vhmpc_jax.io.plots import plot_paths
from vhmpc_jax.io.results import SavedRun, read_run, write_episode, write_json
from vhmpc_jax.loop.reference import ControllerSpec, run_episode
from vhmpc_jax.parallel import process_map

SCENARIOS = CONFIG_DIR / "scenarios"
ROBOTS = CONFIG_DIR / "robot"

# The paper's five controllers of Fig. 4-7 and Table 1.
EVAL_SPECS = (
    ControllerSpec(2),
    ControllerSpec(10),
    ControllerSpec(10, cbf=True),
    ControllerSpec(20),
    ControllerSpec(None),
)


@contextlib.contextmanager
def recorded_ipopt_solves():
    """Within: every :meth:`vhmpc_jax.solvers.ipopt.IpoptMPC.solve` call appends
    ``{"x0", "goal", "guess", "res"}`` (its start, goal, warm start and result) to the list
    this yields; the method is restored on the way out."""
    from vhmpc_jax.solvers import ipopt

    record: list[dict] = []
    solve = ipopt.IpoptMPC.solve

    def recording(self, x0, goal, guess, retry=False):
        res = solve(self, x0, goal, guess, retry)
        record.append({"x0": np.array(x0), "goal": np.array(goal), "guess": guess, "res": res})
        return res

    ipopt.IpoptMPC.solve = recording
    try:
        yield record
    finally:
        ipopt.IpoptMPC.solve = solve


def parser(description: str, default_out: str) -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(description=description)
    ap.add_argument("--out", default=default_out, help=f"output directory (default {default_out})")
    ap.add_argument("--solver", choices=("ipopt",), default="ipopt", help="MPC backend")
    return ap


def _run_one(job: tuple[Scenario, RobotConfig, ControllerSpec, str]) -> str:
    scenario, robot, spec, out = job
    write_episode(run_episode(scenario, robot, spec), out)
    return out


def run_jobs(
    jobs: Sequence[tuple[Scenario, RobotConfig, ControllerSpec, Path]], workers: int = 1
) -> list[SavedRun]:
    """Run closed loops (in ``workers`` processes when > 1), save each, read them back."""
    outs = process_map(_run_one, [(s, r, c, str(o)) for s, r, c, o in jobs], workers)
    return [read_run(o) for o in outs]


def machine() -> str:
    """This machine in one line (CPU model, cores, Python) with the CasADi version."""
    import casadi

    return f"{describe()}, CasADi {casadi.__version__} (IPOPT)"


def fmt(value, digits: int = 3) -> str:
    if value is None:
        return "–"
    if isinstance(value, bool):
        return "yes" if value else "no"
    if isinstance(value, (int, np.integer)):
        return str(value)
    if isinstance(value, float):
        if not np.isfinite(value):
            return "–"
        return f"{value:.{digits}g}" if abs(value) >= 1000 or abs(value) < 0.01 else f"{value:.{digits}f}"
    return str(value)


def markdown_table(header: Sequence[str], rows: Sequence[Sequence]) -> str:
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(fmt(c) for c in row) + " |" for row in rows]
    return "\n".join(lines)


# Metrics every path experiment (Fig. 1, 4-5, 10) records per controller, with report headings.
PATH_METRICS = {
    "reached_goal": "goal",
    "collided": "collided",
    "time_to_goal_s": "time to goal (s)",
    "num_solves": "solves",
    "rms_curvature": "RMS κ (1/m)",
    "rms_curvature_en_route": "RMS κ en route",
    "min_clearance_m": "min clearance (m)",
    "path_length_m": "path (m)",
    "safe_fun": "safeFun",
    "mean_solve_ms": "mean solve (ms)",
}


def path_experiment(
    out: str | Path,
    name: str,
    scenario_file: str,
    robot_file: str,
    specs: Sequence[ControllerSpec],
    title: str,
) -> tuple[list[SavedRun], dict]:
    """Run ``specs`` on one scenario, plot their paths as ``<name>.png``, save ``<name>.json``.

    Returns the saved runs and, per controller label, the :data:`PATH_METRICS` and the
    horizons it used.
    """
    out = Path(out)
    scenario = load_scenario(SCENARIOS / scenario_file)
    robot = load_robot(ROBOTS / robot_file)
    runs = run_jobs([(scenario, robot, s, out / s.slug) for s in specs])
    plot_paths(runs, out / f"{name}.png", title)
    result = {}
    for r in runs:
        result[r.label] = {k: r.summary[k] for k in PATH_METRICS}
        result[r.label]["horizons_used"] = sorted(set(r.horizon.tolist()))
    mode = specs[0].mode
    write_json(
        {"scenario": scenario.source, "robot": robot.source, "mode": mode, "runs": result},
        out / f"{name}.json",
    )
    return runs, result


def metrics_table(result: dict, first: str = "controller", keys: Sequence[str] = tuple(PATH_METRICS)) -> str:
    """A markdown table of :func:`path_experiment` results, one row per controller."""
    return markdown_table(
        [first, *(PATH_METRICS[k] for k in keys)],
        [[label, *(row[k] for k in keys)] for label, row in result.items()],
    )
