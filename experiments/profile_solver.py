"""Where one interior-point iteration of the JAX solver spends its time (docs/jax.md).

    python -m experiments.profile_solver [--batches 50,500] [--thunks]

On open-loop problems sampled along IPOPT closed loops (the quick subset of
``python -m vhmpc_jax.fidelity``, repeated to the batch size), one device, jit-compiled
and vmapped: the per-problem time of a whole solve, of one iteration, and of its parts
(the per-stage derivatives and Hessians, one Riccati recursion, the five trial points'
rollouts); with ``--thunks``, how many XLA kernels one iteration executes. A diagnostic,
not a test: it prints what it measures.
"""

from __future__ import annotations

import argparse
import gzip
import json
import tempfile
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from vhmpc_jax.fidelity import CAPACITY, open_loop_problems
from vhmpc_jax.loop import batched
from vhmpc_jax.obstacles import pack
from vhmpc_jax.solvers import jaxmpc

AXIS = "b"


def problems(batch: int):
    """Solver inputs (weights, obstacles, x0, goal, n, U0, z0) for ``batch`` problems."""
    robot, probs = open_loop_problems(3, True)
    N = robot.horizon_max
    probs = [probs[i % len(probs)] for i in range(batch)]
    packed = [pack(s.obstacles, CAPACITY) for s, *_ in probs]
    gammas = jnp.asarray([robot.cbf_gamma if c else 1.0 for _, c, *_ in probs])
    w = jax.vmap(lambda g: batched.weights(robot, g))(gammas)
    obs = jaxmpc.Obstacles(*(jnp.asarray(np.stack(f)) for f in zip(*packed, strict=True)))
    goals = jnp.asarray(np.array([s.goal for s, *_ in probs]))
    ns = jnp.asarray(np.array([n for _, _, n, *_ in probs], dtype=np.int32))
    xs = jnp.asarray(np.array([x for *_, x, _, _ in probs]))
    U0 = jnp.asarray(np.array([np.vstack([g.U, np.repeat(g.U[-1:], N - len(g.U), 0)]) for *_, g, _ in probs]))
    return N, (w, obs, xs, goals, ns, U0, jnp.zeros((batch, N, CAPACITY)))


def per_problem_us(fn, args, batch: int, repeats: int = 5) -> float:
    """Best-of-``repeats`` wall time of the jitted ``fn(*args)`` per problem, in µs."""
    f = jax.jit(fn)
    jax.block_until_ready(f(*args))
    best = float("inf")
    for _ in range(repeats):
        t0 = time.perf_counter()
        jax.block_until_ready(f(*args))
        best = min(best, time.perf_counter() - t0)
    return best / batch * 1e6


def parts(opt: jaxmpc.Options, N: int) -> dict:
    """The measured functions of (weights, obstacles, x0, goal, n, U0, z0), by name."""

    def problem(w, o, x, g, n):
        return jaxmpc._Problem(w, o, x, g, n, opt, N)

    def solve(w, o, x, g, n, u, z):
        return jaxmpc.solve(w, o, x, g, n, u, z, opt)

    def iteration(w, o, x, g, n, u, z):
        pb = problem(w, o, x, g, n)
        return jaxmpc._iteration(pb, jaxmpc._start(pb, u, z, False))[0]

    def stage_model(w, o, x, g, n, u, z):
        return jaxmpc.stage_model(w, o, x, g, n, u, z)

    def riccati(w, o, x, g, n, u, z):
        sm = jaxmpc.stage_model(w, o, x, g, n, u, z)
        return jaxmpc.riccati(sm.A, sm.B, sm.H, sm.gy, sm.HN, sm.gN, 0.0)

    def trials(w, o, x, g, n, u, z):
        pb = problem(w, o, x, g, n)
        return jax.vmap(lambda a: pb.f_and_g(a * u.reshape(-1)))(jnp.asarray(opt.alphas))

    return {
        "whole solve": solve,
        "one iteration": iteration,
        "stage model (derivatives, Hessians)": stage_model,
        "stage model + one Riccati recursion": riccati,
        "five trial points (rollout, f, g)": trials,
    }


def thunks_per_call(fn, args, calls: int = 5) -> float:
    """XLA:CPU thunks (kernels) executed per call of the jitted ``fn(*args)``, counted in a
    ``jax.profiler`` trace (its leaf events; the executor's own events left out)."""
    f = jax.jit(fn)
    jax.block_until_ready(f(*args))
    with tempfile.TemporaryDirectory() as d:
        jax.profiler.start_trace(d)
        for _ in range(calls):
            jax.block_until_ready(f(*args))
        jax.profiler.stop_trace()
        (path,) = Path(d).glob("**/*.trace.json.gz")
        events = json.loads(gzip.decompress(path.read_bytes()))["traceEvents"]
    skip = ("$", "ThunkExecutor", "PjitFunction", "CommonPjRt", "while", "end:")
    leaves = [e for e in events if e.get("ph") == "X" and not e["name"].startswith(skip)]
    return len(leaves) / calls


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(
        prog="python -m experiments.profile_solver", description=__doc__.splitlines()[0]
    )
    ap.add_argument("--batches", default="50,500")
    ap.add_argument("--repeats", type=int, default=10, help="best of this many timed calls")
    ap.add_argument("--thunks", action="store_true", help="also count the XLA thunks one iteration executes")
    args = ap.parse_args(argv)
    for b in (int(x) for x in args.batches.split(",")):
        N, data = problems(b)
        fns = parts(jaxmpc.Options(n_max=N, batch_axis=AXIS), N)
        its = np.asarray(jax.jit(jax.vmap(fns["whole solve"], axis_name=AXIS))(*data).iterations)
        print(
            f"batch {b}, one device; iterations per solve: {its.mean():.1f} on average, {its.max()} at most"
        )
        for name, fn in fns.items():
            us = per_problem_us(jax.vmap(fn, axis_name=AXIS), data, b, args.repeats)
            print(f"  {name:36s} {us:8.1f} µs per problem")
        if args.thunks:
            n = thunks_per_call(jax.vmap(fns["one iteration"], axis_name=AXIS), data)
            print(f"  one iteration: {n:,.0f} XLA thunks executed per call (the whole batch)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
