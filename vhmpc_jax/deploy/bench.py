"""``python -m vhmpc_jax.deploy.bench --out DIR``: per-cycle controller latency, plain vs compiled.

One deploy cycle without the wait: the warm start, the IPOPT step (warm → stall → cold →
fallback), the command's encoding and HMAC and a ``sendto`` on loopback. It runs over the
states of the IPOPT closed loop of the real-world scenario with the real robot's file at a
fixed horizon (``--horizon``, default 20: the issue's measure), for four builds: plain
CasADi, its functions compiled to C (``codegen``), IPOPT's multipliers warm-started
(``warm_duals``, the deploy default) and both, alternating cycle by cycle so all see the
same machine load; ``max_u0_diff`` is each build's largest first-control difference
from the plain one. Writes ``latency.json``
(p50/p90/p99/max in ms per build, the build times, the machine). A benchmark, not a test.
"""

from __future__ import annotations

import argparse
import socket
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from vhmpc_jax.config import CONFIG_DIR, load_robot, load_scenario
from vhmpc_jax.deploy import protocol as P
from vhmpc_jax.horizon import warm_start
from vhmpc_jax.io.machine import describe
from vhmpc_jax.io.results import write_json
from vhmpc_jax.loop.reference import ControllerSpec, mpc_step, run_episode
from vhmpc_jax.solvers.ipopt import IpoptMPC


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m vhmpc_jax.deploy.bench", description=__doc__.splitlines()[0])
    ap.add_argument("--out", required=True)
    ap.add_argument("--horizon", type=int, default=20)
    ap.add_argument("--repeats", type=int, default=3, help="passes over the closed loop's states")
    args = ap.parse_args(argv)
    robot = load_robot(CONFIG_DIR / "robot" / "paper_real.toml")
    scenario = load_scenario(CONFIG_DIR / "scenarios" / "paper_real.toml")
    goal = np.asarray(scenario.goal, float)
    states = run_episode(scenario, robot, ControllerSpec(args.horizon)).x
    builds, build_s = {}, {}
    variants = (
        ("plain", False, False),
        ("codegen", True, False),
        ("warm_duals", False, True),
        ("both", True, True),
    )
    for name, codegen, warm in variants:
        t0 = time.perf_counter()
        builds[name] = IpoptMPC(
            robot, scenario.obstacles, codegen=codegen, warm_duals=warm, report_violation=False
        )
        builds[name].prepare([args.horizon])
        build_s[name] = time.perf_counter() - t0
    sink = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sink.bind(("127.0.0.1", 0))
    out = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    key, seq = bytes(range(32)), P.Sequence()
    times: dict[str, list[float]] = {name: [] for name in builds}
    u0: dict[str, list] = {name: [] for name in builds}
    prev = {name: None for name in builds}
    for _ in range(args.repeats):
        # each pass is a fresh run: no plan and no multipliers carried from the goal to the start
        prev = {name: None for name in builds}
        for solver in builds.values():
            solver.forget()
        for x in states:
            for name, solver in builds.items():
                t0 = time.perf_counter()
                guess = warm_start(prev[name], x, args.horizon, 1)
                plan, _, _ = mpc_step(solver, x, goal, guess)
                u = plan.U[0]
                u0[name].append(u.copy())
                out.sendto(
                    P.encode_command(key, P.Command(seq(), 0, float(u[0]), float(u[1]))), sink.getsockname()
                )
                times[name].append(time.perf_counter() - t0)
                prev[name] = plan
    result = {
        "horizon": args.horizon,
        "cycles": {name: len(t) for name, t in times.items()},
        "build_s": build_s,
        "machine": describe(),
        "targets_ms": {"p50": 2.0, "p99": 10.0},
    }
    for name, t in times.items():
        ms = np.asarray(t) * 1e3
        result[name] = {q: float(np.percentile(ms, int(q[1:]))) for q in ("p50", "p90", "p99")}
        result[name]["max"] = float(ms.max())
        result[name]["max_u0_diff"] = float(np.abs(np.array(u0[name]) - np.array(u0["plain"])).max())
        r = result[name]
        print(f"{name:8s} p50 {r['p50']:.2f} ms  p99 {r['p99']:.2f} ms  (build {build_s[name]:.1f} s)")
    result["breakdown"] = breakdown(robot, scenario, states, args.horizon)
    b = result["breakdown"]
    print(
        f"both: {b['iterations_p50']:.0f} IPOPT iterations a solve (p50); a call with max_iter = 0 "
        f"{b['fixed_ms_p50']:.2f} ms; per iteration ~{b['per_iteration_ms']:.2f} ms"
    )
    path = write_json(result, Path(args.out) / "latency.json")
    print(f"-> {path}")
    return 0


def breakdown(robot, scenario, states, horizon: int) -> dict:
    """Where the "both" build's solve time goes: iterations, and IPOPT's cost before any.

    The fixed cost is the same warm-started call with ``max_iter = 0`` (IPOPT's setup, the
    first evaluations, MUMPS's analysis): what no reduction of iterations can remove.
    """
    goal = np.asarray(scenario.goal, float)
    fixed_robot = replace(robot, ipopt={**dict(robot.ipopt), "max_iter": 0})
    solvers = [
        IpoptMPC(rb, scenario.obstacles, codegen=True, warm_duals=True, report_violation=False)
        for rb in (robot, fixed_robot)
    ]
    iters, wall, fixed = [], [], []
    prev = None
    for x in states:
        guess = warm_start(prev, x, horizon, 1)
        solvers[1]._duals = solvers[0]._duals  # the same multipliers for both calls
        res = solvers[0].solve(x, goal, guess)
        fixed.append(solvers[1].solve(x, goal, guess).wall_s)
        iters.append(res.iterations)
        wall.append(res.wall_s)
        prev = res.plan if res.success else None
    it, w, f = np.median(iters), np.median(wall) * 1e3, np.median(fixed) * 1e3
    return {
        "iterations_p50": float(it),
        "solve_ms_p50": float(w),
        "fixed_ms_p50": float(f),
        "per_iteration_ms": float((w - f) / max(it, 1)),
    }


if __name__ == "__main__":
    raise SystemExit(main())
