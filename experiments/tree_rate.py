"""The IPOPT tree evaluator's rate on the bench's population (docs/speed.md, "Large batches").

    python -m experiments.tree_rate --batches 2000,10000 [--workers 2] [--seed 0] [--out FILE]

The bench (``python -m vhmpc_jax.bench``) compares the JAX pool, whose episodes share the
steps their horizon choices have in common, with the IPOPT reference run one episode
after another, which shares nothing. This runs the same population (the bench's draws:
``bench.draw_population(max(batches), seed)``, each batch its first B rows) through the
reference's own step-sharing evaluator, :class:`vhmpc_jax.loop.tree.TreePool` (the
tuner's ``ipopt_tree``: IPOPT solves, one worker process per core), each batch in a fresh
pool, and prints its episodes per second, the steps it solved and the steps it read from
its trees. So the JAX pool's rate at a batch can be set beside an IPOPT evaluator that
shares as much. A diagnostic, not a test: it prints (and with ``--out`` writes as JSON)
what it measures. The time includes the workers' start (building their IPOPT solvers).
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

from vhmpc_jax import bench
from vhmpc_jax.config import CONFIG_DIR, load_robot, load_scenario
from vhmpc_jax.loop.tree import TreePool


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m experiments.tree_rate", description=__doc__.splitlines()[0])
    ap.add_argument("--batches", default="2000", help="comma-separated batch sizes")
    ap.add_argument("--workers", type=int, default=2, help="tree worker processes")
    ap.add_argument("--seed", type=int, default=0, help="seed of the bench's population")
    ap.add_argument("--out", type=Path, default=None, help="also write the figures to this JSON file")
    args = ap.parse_args(argv)
    try:
        batches = [int(b) for b in args.batches.split(",")]
    except ValueError:
        ap.error(f"--batches: {args.batches!r}: expected comma-separated integers")
    if min(batches) < 1:
        ap.error(f"--batches: {args.batches!r}: expected positive batch sizes")
    robot = load_robot()
    train = load_scenario(CONFIG_DIR / "scenarios" / "paper_train.toml")
    pop = bench.draw_population(max(batches), args.seed)
    out = {}
    for b in batches:
        rules = [(float(th), int(big)) for th, big in pop[:b]]
        with TreePool([train], robot, workers=args.workers) as trees:
            t0 = time.perf_counter()
            summaries = trees.summaries(rules)
            seconds = time.perf_counter() - t0
            solved, reused = trees.solves, trees.reused
        reached = sum(bool(s[0]["reached_goal"]) for s in summaries)
        steps = sum(int(s[0]["num_solves"]) for s in summaries)  # the episodes' own steps
        out[b] = {
            "episodes_per_s": b / seconds,
            "seconds": seconds,
            "steps_solved": solved,
            "steps_reused": reused,
            "steps_in_episodes": steps,
            "solved_share": solved / max(steps, 1),
            "reached_goal": reached,
        }
        print(
            f"IPOPT tree, batch {b}, {args.workers} workers: {b / seconds:.2f} episodes/s "
            f"({seconds:.1f} s; {solved} steps solved, {reused} read from the trees: "
            f"{out[b]['solved_share']:.3f} solved; {reached} reach the goal)",
            flush=True,
        )
    if args.out is not None:
        record = {"seed": args.seed, "workers": args.workers, "batches": out}
        args.out.write_text(json.dumps(record, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
