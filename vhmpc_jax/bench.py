"""``python -m vhmpc_jax.bench --out DIR``: episodes per second, JAX batched vs IPOPT serial.

Training scenario, fixed plant mode, Algorithm 1 with the paper's parameters. For each
batch size the batched JAX loop is compiled once (timed: ``compile_s``) and then run
``--repeats`` times (best time kept); the IPOPT reference runs ``--ipopt-episodes``
episodes one after another in the same process. Writes ``bench.json`` with
``episodes_per_s`` (batch → value), ``ipopt_episodes_per_s``, ``ratio_vs_ipopt`` (best
batch over IPOPT), ``compile_s``, ``peak_rss_mb``, ``projected_search_s`` (10,050
evaluations at the best rate) and the machine. (XLA's cost analysis counts a loop body
once, not per trip, so it gives no FLOP count per episode; that figure is not reported
yet.) A benchmark, not a test: compare ratios measured in one run.
"""

from __future__ import annotations

import argparse
import resource
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from vhmpc_jax.config import CONFIG_DIR, load_robot, load_scenario
from vhmpc_jax.io.machine import describe
from vhmpc_jax.io.results import write_json
from vhmpc_jax.loop import batched
from vhmpc_jax.loop.reference import ControllerSpec, run_episode
from vhmpc_jax.solvers import jaxmpc

PAPER_EVALUATIONS = 10_050


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m vhmpc_jax.bench", description=__doc__.splitlines()[0])
    ap.add_argument("--out", required=True)
    ap.add_argument("--batches", default="50,500,2000", help="comma-separated batch sizes")
    ap.add_argument("--repeats", type=int, default=2)
    ap.add_argument("--ipopt-episodes", type=int, default=10)
    args = ap.parse_args(argv)
    batches = [int(b) for b in args.batches.split(",")]
    robot = load_robot()
    train = load_scenario(CONFIG_DIR / "scenarios" / "paper_train.toml")

    t0 = time.perf_counter()
    for _ in range(args.ipopt_episodes):
        run_episode(train, robot, ControllerSpec(None))
    ipopt_rate = args.ipopt_episodes / (time.perf_counter() - t0)
    print(f"IPOPT: {ipopt_rate:.2f} episodes/s", flush=True)

    steps = int(np.ceil(train.time_limit / robot.period - 1e-9))
    st = batched.Static(
        steps,
        robot.horizon_max,
        robot.horizon_min,
        False,
        robot.goal_tolerance,
        robot.collision_tolerance,
        jaxmpc.Options(n_max=robot.horizon_max),
    )
    one = batched.episode_params(train, robot, None, False, 1)
    rates, compile_s = {}, {}
    for b in batches:
        params = jax.tree.map(jnp.asarray, batched.stack([one] * b))
        fn = jax.jit(batched.batched_episodes(robot, st))
        t0 = time.perf_counter()
        compiled = fn.lower(params).compile()
        compile_s[b] = time.perf_counter() - t0
        best = float("inf")
        for _ in range(args.repeats):
            t0 = time.perf_counter()
            jax.block_until_ready(compiled(params))
            best = min(best, time.perf_counter() - t0)
        rates[b] = b / best
        print(f"JAX batch {b}: {rates[b]:.2f} episodes/s (compile {compile_s[b]:.1f} s)", flush=True)
    best_rate = max(rates.values())
    result = {
        "episodes_per_s": rates,
        "ipopt_episodes_per_s": ipopt_rate,
        "ratio_vs_ipopt": best_rate / ipopt_rate,
        "compile_s": compile_s,
        "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
        "projected_search_s": PAPER_EVALUATIONS / best_rate,
        "machine": describe(),
        "devices": [str(d) for d in jax.devices()],
        "scenario": train.source,
        "steps_per_episode_static": steps,
    }
    path = write_json(result, Path(args.out) / "bench.json")
    print(
        f"ratio {result['ratio_vs_ipopt']:.3g}x, projected 10,050-evaluation search "
        f"{result['projected_search_s']:.0f} s -> {path}"
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
