"""Interior-point iterations per solve, IPOPT's and the JAX pool's, on one closed loop.

    python -m experiments.iterations [--threshold 0.9] [--large-horizon 16]
                                     [--solver-option KEY=VALUE ...]

The training scenario in the fixed plant mode with Algorithm 1 at (threshold, expanded
horizon) (the paper's 0.9 m and 16 by default): the IPOPT reference's closed loop, each
solve's ``iter_count`` recorded, and the same episode through the JAX pool (the bench's
program, :func:`vhmpc_jax.bench.training_setup`, with ``--solver-option`` as the bench
takes it), each solve's iterations from its Trace. Prints, for each, the solves, the mean
iterations per solve, the mean by horizon and the histogram. The JAX count includes the
iteration that only finds E_0 ≤ tol (its model, no Newton step: a pass of the pool), which
IPOPT's ``iter_count`` does not, and the JAX solves end at E_0 ≤ 1e-6, IPOPT's at 1e-8.
A diagnostic, not a test (docs/speed.md, "Large batches").
"""

from __future__ import annotations

import argparse
import collections

import jax
import numpy as np

from vhmpc_jax import bench
from vhmpc_jax.loop import pool
from vhmpc_jax.loop.reference import ControllerSpec, run_episode
from vhmpc_jax.solvers.ipopt import IpoptMPC


def add_individual(ap: argparse.ArgumentParser, threshold: float, large_horizon: int) -> None:
    """The flags of a diagnostic on one individual of the training scenario: Algorithm 1's
    ``--threshold`` and ``--large-horizon`` (these defaults), and the bench's
    ``--solver-option``."""
    ap.add_argument("--threshold", type=float, default=threshold, help="Algorithm 1's switching distance, m")
    ap.add_argument("--large-horizon", type=int, default=large_horizon, help="its horizon near the box")
    bench.add_solver_option(ap)


def summary(its: np.ndarray, horizons: np.ndarray) -> str:
    """Solves, mean iterations, mean by horizon and the histogram, as one line."""
    by_n = {int(n): round(float(its[horizons == n].mean()), 2) for n in np.unique(horizons)}
    hist = sorted(collections.Counter(its.tolist()).items())
    return f"{len(its)} solves, {its.mean():.2f} iterations per solve; by horizon {by_n}; histogram {hist}"


def ipopt_iterations(robot, scenario) -> tuple[np.ndarray, np.ndarray]:
    """(iterations, horizon) of every IPOPT solve of the reference's closed loop."""
    solver = IpoptMPC(robot, scenario.obstacles)
    seen = []
    solve = solver.solve

    def recorded(x0, goal, guess, retry=False):
        result = solve(x0, goal, guess, retry)
        seen.append((result.iterations, guess.horizon))
        return result

    solver.solve = recorded
    run_episode(scenario, robot, ControllerSpec(None), solver=solver)
    its, ns = zip(*seen, strict=True)
    return np.array(its), np.array(ns)


def jax_iterations(robot, scenario, st, threshold: float, large: int) -> tuple[np.ndarray, np.ndarray]:
    """(iterations, horizon) of every solve of the same episode through the JAX pool."""
    n = len(jax.devices())  # the episode once per device: the pool's widths are multiples of it
    params = bench.population_params(robot, scenario, np.array([[threshold, large]] * n))
    trace = pool.make_pool_runner(robot, st, n)(params, n)
    active = np.asarray(trace.active)[0]
    return np.asarray(trace.iterations)[0][active], np.asarray(trace.horizon)[0][active]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m experiments.iterations", description=__doc__.splitlines()[0])
    add_individual(ap, 0.9, 16)
    args = ap.parse_args(argv)
    robot, train, st = bench.command_training_setup(ap, args.solver_option)
    print("IPOPT:", summary(*ipopt_iterations(robot.with_rule(args.threshold, args.large_horizon), train)))
    its = jax_iterations(robot, train, st, args.threshold, args.large_horizon)
    print("JAX pool:", summary(*its), flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
