"""How much of a population's closed-loop work is common to several of its individuals.

    python -m experiments.sharing [--batches 500,2000] [--seed 0] [--out DIR]

In the fixed plant mode an episode's state, warm start and distances after k steps
depend on Algorithm 1's parameters only through the horizons N_0 … N_{k−1} it chose
(:mod:`vhmpc_jax.loop.tree`, whose IPOPT evaluator reuses such steps): two individuals
whose first k + 1 horizons agree solve the same problem at step k. This runs the bench's
population (:func:`vhmpc_jax.bench.draw_population`, the first ``B`` of the largest batch,
as ``python -m vhmpc_jax.bench`` does) through the JAX pool, keys every solve by its
horizon prefix and prints, per batch, the solves and interior-point iterations the pool
ran against those of the distinct prefixes: the most an evaluator that shares steps
could save over the pool (before any loss in lane efficiency). The sharing pool
(``make_pool_runner(..., share=True)``, what the bench measures) runs each distinct solve
once; the bench reports its lane passes against the episodes' own iterations. A
diagnostic, not a test.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import jax
import numpy as np

from vhmpc_jax import bench
from vhmpc_jax.config import CONFIG_DIR, load_robot, load_scenario
from vhmpc_jax.io.results import write_json
from vhmpc_jax.loop import batched, pool


def shared_work(horizon: np.ndarray, iterations: np.ndarray, active: np.ndarray) -> dict:
    """Solves and iterations of episodes (E, S) against those of their distinct horizon
    prefixes (a solve at step k is keyed by the horizons of steps 0..k)."""
    seen: set[tuple[int, ...]] = set()
    distinct_its = 0
    for h, its, act in zip(horizon, iterations, active, strict=True):
        for k in np.flatnonzero(act):
            key = tuple(h[: k + 1].tolist())
            if key not in seen:
                seen.add(key)
                distinct_its += int(its[k])
    total_its = int(iterations[active].sum())
    return {
        "episodes": int(horizon.shape[0]),
        "solves": int(active.sum()),
        "distinct_solves": len(seen),
        "iterations": total_its,
        "distinct_iterations": distinct_its,
        "iteration_ratio": total_its / max(distinct_its, 1),
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m experiments.sharing", description=__doc__.splitlines()[0])
    ap.add_argument("--batches", default="500,2000", help="comma-separated batch sizes")
    ap.add_argument("--seed", type=int, default=0, help="seed of the benchmark population")
    ap.add_argument("--out", default=None, help="also write sharing.json there")
    args = ap.parse_args(argv)
    batches = [int(b) for b in args.batches.split(",")]
    robot = load_robot()
    train = load_scenario(CONFIG_DIR / "scenarios" / "paper_train.toml")
    st = batched.static_for(robot, train.time_limit, "fixed")
    pop = bench.draw_population(max(batches), args.seed)
    out = {}
    for b in batches:
        run = pool.make_pool_runner(robot, st, pool.default_lanes(b))
        trace = jax.block_until_ready(run(bench.population_params(robot, train, pop[:b]), b))
        out[b] = r = shared_work(
            np.asarray(trace.horizon), np.asarray(trace.iterations), np.asarray(trace.active)
        )
        print(
            f"batch {b}: {r['solves']} solves, {r['distinct_solves']} distinct horizon prefixes; "
            f"{r['iterations']} iterations, {r['distinct_iterations']} in distinct solves "
            f"({r['iteration_ratio']:.2f}x)",
            flush=True,
        )
    if args.out:
        write_json({"seed": args.seed, "batches": out}, Path(args.out) / "sharing.json")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
