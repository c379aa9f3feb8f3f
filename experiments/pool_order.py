"""Which episodes take the pool's idle lanes first, and what it changes (docs/jax.md, "The
order of the waiting episodes").

    python -m experiments.pool_order [--batch 2000] [--rounds 2] [--lanes W]
                                     [--solver-option KEY=VALUE ...] [--out DIR]

The bench's population at ``--batch`` (drawn as ``python -m vhmpc_jax.bench`` draws it)
through the sharing pool (one compilation), in ``--rounds`` rounds of three orders in
turn: "deal" (the deal's own order: by class, expanded horizon and k, in runs), "rule"
(each device's episodes by increasing k, :data:`vhmpc_jax.loop.pool.PRIORITY`), and
"oracle" (by each episode's iterations in the first run, most first: what knowing the
lengths in advance would give). Per run: episodes/s, passes per device, lane passes
(the work, the same in every order up to rounding), and the largest difference of the
final states from the first run's. Prints what it measures and writes
``pool_order.json`` under ``--out``. A diagnostic, not a test.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

from vhmpc_jax import bench
from vhmpc_jax.io.machine import describe
from vhmpc_jax.io.results import write_json
from vhmpc_jax.loop import pool


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m experiments.pool_order", description=__doc__.splitlines()[0])
    ap.add_argument("--batch", type=int, default=2000)
    ap.add_argument("--rounds", type=int, default=2)
    ap.add_argument("--lanes", type=bench.lanes_arg, default=None, help="default: pool.default_lanes(batch)")
    bench.add_solver_option(ap)
    ap.add_argument("--out", default="runs/pool_order")
    args = ap.parse_args(argv)
    if args.batch < 1 or args.rounds < 1:
        ap.error(f"--batch {args.batch}, --rounds {args.rounds}: expected positive integers")
    robot, train, st = bench.command_training_setup(ap, args.solver_option)
    pop = bench.draw_population(args.batch)
    params = bench.population_params(robot, train, pop)
    lanes = args.lanes or pool.default_lanes(args.batch)
    run = pool.make_pool_runner(robot, st, lanes, share=True, priority="deal")
    t0 = time.perf_counter()
    first = run(params)
    print(f"compile and first run: {time.perf_counter() - t0:.1f} s", flush=True)
    keys = {
        "deal": None,
        "rule": np.asarray(params.k),
        "oracle": -first.iterations.sum(axis=1).astype(float),
    }
    runs: dict[str, list[dict]] = {k: [] for k in keys}
    for _ in range(args.rounds):
        for name, key in keys.items():
            t0 = time.perf_counter()
            trace, ran = run(params, stats=True, key=key)
            wall = time.perf_counter() - t0
            row = {
                "episodes_per_s": round(args.batch / wall, 2),
                "wall_s": round(wall, 2),
                "passes_per_device": ran["passes_per_device"],
                "lane_passes": ran["lane_passes"],
                "same_outcomes": bool(np.array_equal(trace.reached_goal, first.reached_goal)),
                "max_final_state_diff": float(np.max(np.abs(trace.x_final - first.x_final))),
            }
            runs[name].append(row)
            print(name, row, flush=True)
    median = {k: float(np.median([r["episodes_per_s"] for r in v])) for k, v in runs.items()}
    print("median episodes/s:", median, f"rule/deal {median['rule'] / median['deal']:.3f}x")
    out = Path(args.out)
    path = write_json(
        {
            "machine": describe(),
            "batch": args.batch,
            "lanes": list(lanes),
            "solver_options": args.solver_option,
            "runs": runs,
            "median_episodes_per_s": median,
            "rule_over_deal": median["rule"] / median["deal"],
        },
        out / "pool_order.json",
    )
    print(f"-> {path}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
