"""Where the horizon goes: what a solve costs per stage, and which solves take the iterations
(docs/jax.md, "Horizon classes" and "The iteration budget").

    python -m experiments.horizon_classes [--batch 500] [--lanes 64] [--ipopt 3]
                                          [--compare R [--compare-only]] [--classes 2,20]
                                          [--class-shares 2,1]
                                          [--solver-option KEY=VALUE ...] [--out DIR]

1. Cost per stage: ``--lanes`` problems of horizon 2 near the training scenario's start,
   solved (vmapped, one device) with the fixed schedule on N = 20, 10, 5 and 2 stages;
   the difference between 20 and 10 iterations per lane and iteration (every stage past
   the horizon is padding, so the same problem each time).
2. The iterations of the bench's population (``--batch`` individuals drawn as
   ``python -m vhmpc_jax.bench`` draws them) through the sharing pool: by the horizon of
   each solve, over all solves and over the distinct ones (the steps the sharing pool runs
   once: episodes with the same horizons so far are in the same state), and by the kind
   of step (the horizon lengthened, shortened, kept, the first), for the episodes that
   reach the goal and the others; how many solves end at the iteration budget.
3. IPOPT on the same steps: the ``--ipopt`` individuals without the goal (fewest first),
   run by the reference loop, with IPOPT's iterations per solve at the long and the
   short horizon beside the JAX loop's.

4. With ``--compare R``: the pool without and with horizon classes (``--classes``, split
   by ``--class-shares``, at ``pool.default_lanes(batch, classes)``) side by side on that
   population, each compiled once and then run R times in turn (AB BA ...): episodes/s
   and passes per device. ``--compare-only`` skips parts 1–3.

Prints what it measures and writes ``horizon_classes.json`` under ``--out``. A diagnostic,
not a test.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from vhmpc_jax import bench
from vhmpc_jax.io.machine import describe
from vhmpc_jax.io.results import write_json
from vhmpc_jax.loop import batched, pool
from vhmpc_jax.solvers import jaxmpc

BUCKETS = ((2, 2), (3, 5), (6, 10), (11, 20))


def stage_costs(robot, train, st, lanes: int) -> dict:
    """µs per lane and interior-point iteration on N stages (part 1)."""
    p = jax.tree.map(jnp.asarray, batched.episode_params(train, robot, None, False, 1))
    loop = batched.Loop(robot, st, p)
    rng = np.random.default_rng(0)
    x0 = jnp.asarray(
        np.column_stack(
            [rng.uniform(0, 2, lanes), rng.uniform(2.5, 3.5, lanes), rng.uniform(-0.5, 0.5, lanes)]
        )
    )
    n = jnp.full(lanes, 2, jnp.int32)
    C = p.codes.shape[0]
    out = {}
    for N in (20, 10, 5, 2):
        times = {}
        for iters in (10, 20):
            opt = st.solver._replace(n_max=N, mu_strategy="fixed", iters=iters)

            def one(x, n, N=N, opt=opt):
                return jaxmpc.solve(loop.w, loop.obs, x, p.goal, n, jnp.zeros((N, 2)), jnp.zeros((N, C)), opt)

            f = jax.jit(jax.vmap(one))
            jax.block_until_ready(f(x0, n))
            best = float("inf")
            for _ in range(5):
                t0 = time.perf_counter()
                jax.block_until_ready(f(x0, n))
                best = min(best, time.perf_counter() - t0)
            times[iters] = best
        out[N] = (times[20] - times[10]) / 10 / lanes * 1e6
        print(
            f"N = {N:2d} stages: {out[N]:6.1f} µs per lane and iteration (horizon 2, {lanes} lanes)",
            flush=True,
        )
    return out


def shares(trace, budget: int) -> dict:
    """Iterations by horizon and by kind of step (part 2) from the pool's Traces."""
    act, its, h, ok = (
        np.asarray(a) for a in (trace.active, trace.iterations, trace.horizon, trace.reached_goal)
    )
    total = int(its[act].sum())
    out = {"iterations": total, "by_horizon": {}, "distinct_by_horizon": {}, "by_step": {}}
    for lo, hi in BUCKETS:
        m = act & (h >= lo) & (h <= hi)
        out["by_horizon"][f"{lo}-{hi}"] = {
            "solves": float(m.sum() / act.sum()),
            "iterations": float(its[m].sum() / total),
        }
    # distinct solves: the first episode with each sequence of horizons so far
    seen: dict = {}
    for e in range(h.shape[0]):
        key: tuple = ()
        for k in np.where(act[e])[0]:
            key = (*key, int(h[e, k]))
            seen.setdefault(key, (int(h[e, k]), int(its[e, k])))
    dh = np.array([v[0] for v in seen.values()])
    di = np.array([v[1] for v in seen.values()])
    out["distinct_solves"], out["distinct_iterations"] = len(dh), int(di.sum())
    for lo, hi in BUCKETS:
        m = (dh >= lo) & (dh <= hi)
        out["distinct_by_horizon"][f"{lo}-{hi}"] = {
            "solves": float(m.mean()),
            "iterations": float(di[m].sum() / di.sum()),
        }
    prev = np.concatenate([h[:, :1], h[:, :-1]], axis=1)
    first = np.zeros_like(act)
    first[:, 0] = True
    for name, sel in (("reached", ok), ("without_goal", ~ok)):
        a = act & sel[:, None]
        tot = max(int(its[a].sum()), 1)
        kinds = {
            "lengthened": a & (h > prev) & ~first,
            "shortened": a & (h < prev),
            "kept": a & (h == prev) & ~first,
            "first": a & first,
        }
        out["by_step"][name] = {
            kind: {
                "solves": int(m.sum()),
                "mean_iterations": float(its[m].mean()) if m.any() else 0.0,
                "at_budget": int((its[m] >= budget).sum()),
                "iteration_share": float(its[m].sum() / tot),
            }
            for kind, m in kinds.items()
        }
    return out


def ipopt_iterations(robot, train, pop, trace, count: int) -> list[dict]:
    """IPOPT's iterations per solve on ``count`` individuals without the goal (part 3)."""
    from experiments.common import recorded_ipopt_solves  # CasADi
    from vhmpc_jax.loop.reference import ControllerSpec, run_episode

    out = []
    bad = np.where(~np.asarray(trace.reached_goal))[0][:count]
    with recorded_ipopt_solves() as record:
        for e in bad:
            record.clear()
            th, big = pop[e]
            ep = run_episode(train, robot.with_rule(th, int(big)), ControllerSpec(None))
            hi = np.array([r["guess"].horizon for r in record])
            ii = np.array([r["res"].iterations for r in record])
            act = np.asarray(trace.active[e])
            jh, ji = np.asarray(trace.horizon[e])[act], np.asarray(trace.iterations[e])[act]
            row = {
                "episode": int(e),
                "threshold_m": float(th),
                "large_horizon": int(big),
                "ipopt_reached_goal": bool(ep.reached_goal),
                "ipopt_mean_at_long": float(ii[hi == big].mean()),
                "ipopt_mean_at_2": float(ii[hi == 2].mean()),
                "jax_mean_at_long": float(ji[jh == big].mean()),
                "jax_mean_at_2": float(ji[jh == 2].mean()),
            }
            out.append(row)
            print(
                f"  threshold {th:.3f} m, largeHorizon {int(big)}: IPOPT reaches the goal {ep.reached_goal}; "
                f"iterations at N = {int(big)}: IPOPT {row['ipopt_mean_at_long']:.1f}, "
                f"JAX {row['jax_mean_at_long']:.1f}; "
                f"at N = 2: IPOPT {row['ipopt_mean_at_2']:.1f}, JAX {row['jax_mean_at_2']:.1f}",
                flush=True,
            )
    return out


def compare(robot, st, params, batch: int, rounds: int, classes, shares) -> dict:
    """Part 4: episodes/s of the pool without and with horizon classes, run in turn."""
    lanes = {"without": pool.default_lanes(batch), "classes": pool.default_lanes(batch, len(classes))}
    runs = {
        "without": pool.make_pool_runner(robot, st, lanes["without"], share=True),
        "classes": pool.make_pool_runner(
            robot, st, lanes["classes"], share=True, classes=classes, class_shares=shares
        ),
    }
    for run in runs.values():
        run(params, batch)  # compiles
    out: dict = {k: {"lanes": lanes[k], "episodes_per_s": []} for k in runs}
    for r in range(rounds):
        for name in runs if r % 2 == 0 else reversed(list(runs)):
            t0 = time.perf_counter()
            _, ran = runs[name](params, batch, stats=True)
            rate = batch / (time.perf_counter() - t0)
            out[name]["episodes_per_s"].append(rate)
            out[name]["passes_per_device"] = ran["passes_per_device"]
            print(
                f"  round {r} {name}: {rate:.2f} episodes/s, passes per device {ran['passes_per_device']}",
                flush=True,
            )
    med = {k: float(np.median(out[k]["episodes_per_s"])) for k in runs}
    out["median_ratio"] = med["classes"] / med["without"]
    print(f"classes {classes} (shares {shares}) against none: median {out['median_ratio']:.3f}x", flush=True)
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(
        prog="python -m experiments.horizon_classes", description=__doc__.splitlines()[0]
    )
    ap.add_argument("--batch", type=int, default=500)
    ap.add_argument("--lanes", type=int, default=64, help="problems of part 1")
    ap.add_argument("--ipopt", type=int, default=3, help="individuals without the goal for part 3 (0: none)")
    ap.add_argument("--compare", type=int, default=0, metavar="R", help="part 4: rounds (0: none)")
    ap.add_argument("--compare-only", action="store_true", help="part 4 alone")
    ap.add_argument("--classes", type=bench.classes_arg, default=(2, 20))
    ap.add_argument("--class-shares", type=bench.shares_arg, default=(2.0, 1.0))
    bench.add_solver_option(ap)
    ap.add_argument("--out", default="runs/horizon_classes")
    args = ap.parse_args(argv)
    robot, train, st = bench.command_training_setup(ap, args.solver_option)
    result: dict = {"solver_options": st.solver._asdict(), "machine": describe()}
    pop = bench.draw_population(args.batch, 0)
    params = bench.population_params(robot, train, pop)
    if args.compare:
        result["compare"] = compare(
            robot, st, params, args.batch, args.compare, args.classes, args.class_shares
        )
    if args.compare_only:
        print(f"wrote {write_json(result, Path(args.out) / 'horizon_classes.json')}")
        return 0
    result["stage_costs_us"] = stage_costs(robot, train, st, args.lanes)
    trace = pool.make_pool_runner(robot, st, pool.default_lanes(args.batch), share=True)(params, args.batch)
    result["population"] = shares(trace, st.solver.iters)
    for kind, rows in (("all solves", "by_horizon"), ("distinct solves", "distinct_by_horizon")):
        parts = ", ".join(f"N {k}: {v['iterations']:.3f}" for k, v in result["population"][rows].items())
        print(f"share of the iterations by horizon ({kind}): {parts}", flush=True)
    for name, kinds in result["population"]["by_step"].items():
        for kind, v in kinds.items():
            print(
                f"  {name:12s} {kind:10s} solves {v['solves']:6d}, "
                f"{v['mean_iterations']:5.1f} iterations each, "
                f"{v['at_budget']:4d} at the budget, {v['iteration_share']:.3f} of the iterations",
                flush=True,
            )
    if args.ipopt:
        result["ipopt"] = ipopt_iterations(robot, train, pop, trace, args.ipopt)
    path = write_json(result, Path(args.out) / "horizon_classes.json")
    print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
