"""``python -m vhmpc_jax.fidelity --out DIR``: how closely the JAX solver reproduces IPOPT.

Writes ``DIR/fidelity.json`` with three measurements (fixed plant mode throughout):

- ``open_loop``: MPC problems sampled along IPOPT closed loops (training scenario with
  N = 2..20, evaluation scenario with the CBF at N = 2, 5, 10, 15, 20 and with N vary),
  each solved by both from the warm start IPOPT itself used. Per problem: relative cost
  gap (J_jax − J_ipopt)/J_ipopt, the JAX solution's largest constraint violation, and
  the largest difference of the first controls |u0_jax − u0_ipopt|∞.
- ``closed_loop``: every paper configuration run by both loops: Hausdorff distance of
  the paths, relative differences of time to goal, RMS curvature and safeFun, collisions.
- ``tuner``: random (threshold, largeHorizon) individuals on the training scenario
  (N vary), both objectives computed by both loops (the JAX one through the pool of lanes
  of :mod:`vhmpc_jax.loop.pool`, as the tuner's JAX evaluator); Spearman rank correlation
  per objective, and the individuals whose loops disagree on reaching the goal.

Each block carries the issue's targets and whether they are met. ``--solver-option KEY=VALUE``
(repeatable, as in :mod:`vhmpc_jax.bench`) changes a :class:`jaxmpc.Options` field of every
JAX solve, e.g. ``tol=1e-8`` for IPOPT's own tolerance; ``solver_options`` records them.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from vhmpc_jax import compile_cache
from vhmpc_jax.bench import add_solver_option, draw_population, solver_options
from vhmpc_jax.config import CONFIG_DIR, load_robot, load_scenario
from vhmpc_jax.horizon import warm_start
from vhmpc_jax.io.machine import describe
from vhmpc_jax.io.results import write_json
from vhmpc_jax.loop import batched
from vhmpc_jax.loop.reference import ControllerSpec, run_episode, select_horizon
from vhmpc_jax.metrics import hausdorff, spearman
from vhmpc_jax.obstacles import distances, pack
from vhmpc_jax.solvers import jaxmpc
from vhmpc_jax.solvers.ipopt import IpoptMPC

SC = CONFIG_DIR / "scenarios"
RB = CONFIG_DIR / "robot"
PAPER_CONFIGS = [
    ("paper_train", "paper_sim", 2, False),
    ("paper_train", "paper_sim", 8, False),
    ("paper_train", "paper_sim", 15, False),
    ("paper_train", "paper_sim", 20, False),
    ("paper_train", "paper_sim", None, False),
    ("paper_eval", "paper_sim", 2, False),
    ("paper_eval", "paper_sim", 10, False),
    ("paper_eval", "paper_sim", 20, False),
    ("paper_eval", "paper_sim", 10, True),
    ("paper_eval", "paper_sim", None, False),
    ("paper_real", "paper_real", None, False),
]
CAPACITY = 3


def _label(scen, n, cbf):
    return f"{scen} {'N vary' if n is None else f'N = {n}'}{' (barrier)' if cbf else ''}"


def open_loop_problems(every: int, quick: bool):
    """(robot, scenario, cbf, x, guess, ipopt_result) along IPOPT closed loops."""
    robot = load_robot(RB / "paper_sim.toml")
    train, ev = load_scenario(SC / "paper_train.toml"), load_scenario(SC / "paper_eval.toml")
    configs = [(train, n, False) for n in range(2, 21)] + [(ev, n, True) for n in (2, 5, 10, 15, 20)]
    configs.append((ev, None, False))
    if quick:
        configs = [(train, 10, False), (ev, 10, True)]
    out = []
    for scenario, n_fixed, cbf in configs:
        ep = run_episode(scenario, robot, ControllerSpec(n_fixed, cbf=cbf))
        solver = IpoptMPC(robot, scenario.obstacles, cbf=cbf)
        goal = np.array(scenario.goal)
        sizes = [ob.size for ob in scenario.obstacles]
        prev, prev_dist = None, None
        for i, x in enumerate(ep.x):
            dist = distances(scenario.obstacles, x[:2])
            n = n_fixed or select_horizon(
                robot.horizon_rule, dist, prev_dist, sizes, robot.horizon_min, robot.horizon_max
            )
            guess = warm_start(prev, x, n, 1)
            res = solver.solve(x, goal, guess)
            if i % every == 1:
                out.append((scenario, cbf, n, x, guess, res))
            prev, prev_dist = res.plan, dist
    return robot, out


def open_loop(every: int, quick: bool, overrides: dict | None = None) -> dict:
    robot, probs = open_loop_problems(every, quick)
    N = robot.horizon_max
    opt = jaxmpc.Options(n_max=N, **(overrides or {}))

    def pad(a, length, fill_last):
        """Pad rows to ``length``, with copies of the last row or with zeros."""
        k = length - len(a)
        extra = np.repeat(a[-1:], k, 0) if fill_last else np.zeros((k, a.shape[1]))
        return np.vstack([a, extra])

    packed = [pack(s.obstacles, CAPACITY) for s, *_ in probs]
    w = jax.vmap(lambda g: batched.weights(robot, g))(
        jnp.asarray([robot.cbf_gamma if c else 1.0 for _, c, *_ in probs])
    )
    obs = jaxmpc.Obstacles(*(jnp.asarray(np.stack(f)) for f in zip(*packed, strict=True)))
    goals = jnp.asarray(np.array([s.goal for s, *_ in probs]))
    ns = jnp.asarray(np.array([n for _, _, n, *_ in probs], dtype=np.int32))
    xs = jnp.asarray(np.array([x for *_, x, _, _ in probs]))
    U0 = jnp.asarray(np.array([pad(g.U, N, True) for *_, g, _ in probs]))
    solve = jax.jit(
        jax.vmap(lambda w, o, x, g, n, u: jaxmpc.solve(w, o, x, g, n, u, jnp.zeros((N, CAPACITY)), opt))
    )
    t0 = time.perf_counter()
    sol = jax.block_until_ready(solve(w, obs, xs, goals, ns, U0))
    wall = time.perf_counter() - t0
    ref_cost = []
    for i, (*_, res) in enumerate(probs):
        n = res.plan.horizon
        wi = jax.tree.map(lambda a, i=i: a[i], w)
        ref_cost.append(
            float(
                jaxmpc.objective(
                    wi,
                    jnp.asarray(pad(res.plan.X, N + 1, True)),
                    jnp.asarray(pad(res.plan.U, N, False)),
                    goals[i],
                    n,
                )
            )
        )
    ref_cost = np.array(ref_cost)
    gap = (np.asarray(sol.cost) - ref_cost) / np.abs(ref_cost)
    du = np.abs(np.asarray(sol.U[:, 0]) - np.array([r.plan.U[0] for *_, r in probs])).max(axis=1)
    viol = np.asarray(sol.violation)
    result = {
        "problems": len(probs),
        "horizons": sorted({int(n) for n in np.asarray(ns)}),
        "cbf_problems": int(sum(c for _, c, *_ in probs)),
        "cost_gap_median": float(np.median(gap)),
        "cost_gap_abs_p95": float(np.percentile(np.abs(gap), 95)),
        "cost_gap_min": float(gap.min()),
        "violation_max_m": float(viol.max()),
        "first_control_within_0.02": float(np.mean(du <= 0.02)),
        "compile_and_solve_s": wall,
    }
    result["targets"] = {
        "cost_gap_median <= 0.005": abs(result["cost_gap_median"]) <= 0.005,
        "cost_gap_abs_p95 <= 0.02": result["cost_gap_abs_p95"] <= 0.02,
        "violation_max_m <= 0.001": result["violation_max_m"] <= 1e-3,
        "first_control_within_0.02 >= 0.95": result["first_control_within_0.02"] >= 0.95,
        "problems >= 1000": len(probs) >= 1000,
    }
    return result


def closed_loop(quick: bool, overrides: dict | None = None) -> dict:
    configs = PAPER_CONFIGS[:2] if quick else PAPER_CONFIGS
    rows = {}
    for robot_name in sorted({c[1] for c in configs}):
        robot = load_robot(RB / f"{robot_name}.toml")
        group = [c for c in configs if c[1] == robot_name]
        scenarios = [load_scenario(SC / f"{s}.toml") for s, *_ in group]
        eps = batched.run_scenarios(
            robot,
            [(sc, n, cbf) for sc, (_, _, n, cbf) in zip(scenarios, group, strict=True)],
            capacity=CAPACITY,
            solver=jaxmpc.Options(n_max=robot.horizon_max, **(overrides or {})),
        )
        for sc, (name, _, n, cbf), ej in zip(scenarios, group, eps, strict=True):
            ei = run_episode(sc, robot, ControllerSpec(n, cbf=cbf))
            si, sj = ei.summary, ej.summary

            def rel(key, si=si, sj=sj):
                a, b = si[key], sj[key]
                return None if a is None or b is None else abs(b - a) / abs(a)

            row = {
                "hausdorff_m": hausdorff(ej.points, ei.points),
                "time_to_goal_ipopt_s": si["time_to_goal_s"],
                "time_to_goal_jax_s": sj["time_to_goal_s"],
                "time_to_goal_rel": rel("time_to_goal_s"),
                "rms_curvature_rel": rel("rms_curvature"),
                "rms_curvature_en_route_rel": rel("rms_curvature_en_route"),
                "safe_fun_rel": rel("safe_fun"),
                "jax_collided": sj["collided"],
                "jax_reached_goal": sj["reached_goal"],
                "jax_max_violation_m": sj["max_violation_m"],
                "jax_infeasible_solves": sj["infeasible_solves"],
            }
            row["meets_targets"] = bool(
                row["hausdorff_m"] <= 0.05
                and row["time_to_goal_rel"] is not None
                and row["time_to_goal_rel"] <= 0.05
                and not row["jax_collided"]
                and row["rms_curvature_rel"] <= 0.10
                and row["safe_fun_rel"] <= 0.05
            )
            rows[_label(name, n, cbf)] = row
    return {"configs": rows, "all_meet_targets": all(r["meets_targets"] for r in rows.values())}


def tuner(individuals: int, seed: int, overrides: dict | None = None) -> dict:
    robot = load_robot(RB / "paper_sim.toml")
    train = load_scenario(SC / "paper_train.toml")
    thresholds, larges = draw_population(individuals, seed).T
    rules = [robot.with_rule(t, int(h)).horizon_rule for t, h in zip(thresholds, larges, strict=True)]
    # through the pool of lanes, sharing steps, as the tuner's JAX evaluator runs them (with
    # its horizon classes where a device has many episodes: pool.evaluator_layout)
    from vhmpc_jax.loop import pool

    lay = pool.evaluator_layout(individuals, robot.horizon_min, robot.horizon_max)
    eps = batched.run_scenarios(
        robot,
        [(train, None, False)] * individuals,
        capacity=CAPACITY,
        solver=jaxmpc.Options(n_max=robot.horizon_max, **(overrides or {})),
        rules=[(r.k, r.large_per_size) for r in rules],
        lanes=lay.lanes,
        share=True,
        classes=lay.classes,
        class_shares=lay.class_shares,
    )
    ip = [
        run_episode(train, robot.with_rule(t, int(h)), ControllerSpec(None)).summary
        for t, h in zip(thresholds, larges, strict=True)
    ]
    out = {"individuals": individuals, "seed": seed, "horizon_classes": lay.classes}
    for key in ("real_time_fun", "safe_fun"):
        a = [s[key] for s in ip]
        b = [e.summary[key] for e in eps]
        out[key] = {
            "spearman": spearman(a, b),
            "max_rel_diff": float(np.max(np.abs(np.subtract(b, a)) / np.abs(a))),
        }
    # whether each individual reaches the goal, by both loops; those on which they disagree
    reached = [
        (bool(a["reached_goal"]), bool(b.summary["reached_goal"])) for a, b in zip(ip, eps, strict=True)
    ]
    out["reached_goal"] = {
        "ipopt": sum(a for a, _ in reached),
        "jax": sum(b for _, b in reached),
        "disagreements": [
            {"threshold": float(t), "large_horizon": int(h), "ipopt": a, "jax": b}
            for t, h, (a, b) in zip(thresholds, larges, reached, strict=True)
            if a != b
        ],
    }
    out["targets"] = {
        f"spearman {k} >= 0.95": out[k]["spearman"] >= 0.95 for k in ("real_time_fun", "safe_fun")
    }
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m vhmpc_jax.fidelity", description=__doc__.splitlines()[0])
    ap.add_argument("--out", required=True)
    ap.add_argument(
        "--every", type=int, default=4, help="sample every k-th step of the IPOPT loops (open loop)"
    )
    ap.add_argument("--individuals", type=int, default=50, help="tuner-agreement individuals")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--quick", action="store_true", help="a small subset (for tests)")
    add_solver_option(ap, "for every JAX solve")
    args = ap.parse_args(argv)
    compile_cache.enable()  # a later run of the same programs reads them from disk
    try:
        overrides = solver_options(args.solver_option)
    except ValueError as e:
        ap.error(str(e))
    t0 = time.time()
    result = {
        "machine": describe(),
        "devices": [str(d) for d in jax.devices()],
        "solver_options": jaxmpc.Options(**overrides)._asdict(),
    }
    print("open loop ...", flush=True)
    result["open_loop"] = open_loop(args.every, args.quick, overrides)
    print(json.dumps(result["open_loop"], indent=1), flush=True)
    print("closed loop ...", flush=True)
    result["closed_loop"] = closed_loop(args.quick, overrides)
    for label, row in result["closed_loop"]["configs"].items():
        print(
            f"  {label:34s} H {row['hausdorff_m'] * 100:6.2f} cm  "
            f"time {row['time_to_goal_rel']}  ok {row['meets_targets']}",
            flush=True,
        )
    print("tuner agreement ...", flush=True)
    result["tuner"] = tuner(4 if args.quick else args.individuals, args.seed, overrides)
    print(json.dumps(result["tuner"], indent=1))
    result["wall_s"] = time.time() - t0
    path = write_json(result, Path(args.out) / "fidelity.json")
    print(f"wrote {path} ({result['wall_s']:.0f} s)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
