"""One lengthened-horizon solve of the JAX closed loop, iteration by iteration, beside IPOPT's
on the same problem (docs/jax.md, "Not done yet"; docs/speed.md, "Two candidates, and
the longest episode's solves").

    python -m experiments.grown_solve [--threshold 0.31431728] [--large-horizon 18]
                                      [--solve 0] [--min-iterations 20] [--ipopt-log]
                                      [--solver-option KEY=VALUE ...]

The training scenario in the fixed plant mode with Algorithm 1 at (threshold, expanded
horizon); the defaults are the bench population's longest episode at batch 2000 (seed 0,
its individual 1331: it ends at the time limit, pressed against the box, its horizon
lengthened from 2 to 18 every other step).

1. The episode through the JAX closed loop (:class:`vhmpc_jax.loop.batched.Loop`, one
   jitted control step at a time, with the bench's solver options and ``--solver-option``):
   its steps, iterations, and the mean iterations of its lengthened-horizon solves (and
   how many of them started from the last long plan, ``Options.recall_tol``) and of the
   others; and how far the state moves over two steps in its last 100 (a stalled robot's
   lengthened solves meet the problem of two steps back).
2. The ``--solve``-th of its lengthened-horizon solves that take at least
   ``--min-iterations``, replayed with the solver's own functions (``jaxmpc._start``,
   ``_linearized``, the Newton step, ``_stepped``), one line per iteration: the barrier
   parameter μ, the problem's KKT error E_0, the objective, whether the Newton system is
   positive definite (else the inertia correction shifted it), the largest |Δu| over the
   horizon's stages, the step length taken, the ℓ1 merit weight, the first control and
   the obstacle rows' largest violation, and the row whose fraction to the boundary cut
   the step (its kind, stage, slack and the slack's Newton step). The replay's iterations
   are checked against the loop's solve (the same count, or the script says how they
   differ).
3. IPOPT on the same problem: the reference's solver and options, from the warm start the
   reference builds (:func:`vhmpc_jax.horizon.warm_start`) out of the JAX loop's previous
   plan; its iterations and first control, and with ``--ipopt-log`` its iteration log
   (``print_level`` 5).

A diagnostic, not a test: it prints what it measures.
"""

from __future__ import annotations

import argparse
import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from experiments.iterations import add_individual
from vhmpc_jax import bench
from vhmpc_jax.horizon import Plan, warm_start
from vhmpc_jax.loop.batched import Loop
from vhmpc_jax.solvers import jaxmpc
from vhmpc_jax.solvers.ipopt import IpoptMPC


def closed_loop(robot, st, params, steps: int | None = None):
    """The episode's first ``steps`` control steps (all by default): a list of (carry
    before, step problem, solution, grown)."""
    loop = Loop(robot, st, params)

    @jax.jit
    def one(c):
        q = loop.prepare(c)
        sol = loop.solve(c, q)
        return loop.finish(c, q, sol)[0], q, sol, loop.grown(c, q)

    c, out = loop.init(), []
    for _ in range(st.steps if steps is None else steps):
        c_next, q, sol, grown = one(c)
        if not bool(q.solve_now):
            break
        out.append((c, q, sol, bool(grown)))
        c = c_next
    return loop, out


def limiting_row(s: np.ndarray, ds: np.ndarray, tau: float, N: int, rows: int) -> str:
    """The inequality row whose fraction to the boundary sets the step's length (the
    smallest τ·s/(−Δs) over the rows with Δs < 0): its kind, stage and slack, or "none"
    where no row limits the whole step."""
    ratio = np.where(ds < 0, -tau * s / np.where(ds < 0, ds, -1.0), np.inf)
    i = int(np.argmin(ratio))
    if ratio[i] >= 1.0:
        return "none"
    C = rows // N
    if i < rows:
        what = f"obstacle row {i % C} of stage {i // C}"
    else:
        j = i - rows
        side, j = ("lower", j) if j < 2 * N else ("upper", j - 2 * N)
        what = f"{side} bound of {'v' if j % 2 == 0 else 'ω'} at stage {j // 2}"
    return f"{what} (s {s[i]:.1e}, Δs {ds[i]:+.1e})"


def replay(loop: Loop, st, c, q) -> tuple[list[str], int]:
    """The solve of step problem ``q`` from carry ``c``, iteration by iteration: (one line
    per iteration, the iterations counted as the solver counts them)."""
    p = loop.p
    N, n = st.n_max, int(q.n)
    pb = jaxmpc._Problem(loop.w, loop.obs, c.x, p.goal, q.n_solver, st.solver, N)
    s = jaxmpc._start(pb, q.Ug, q.lam_g, c.has_prev, loop.box_duals(q), loop.grown(c, q))
    linearized = jax.jit(lambda s: jaxmpc._linearized(pb, s))
    newton = jax.jit(lambda s, lin: pb.step(lin.model, lin.gu, s.u, s.s, s.z, lin.mu))
    definite = jax.jit(lambda s, lin: pb.riccati_system(lin.model, lin.gu, s.s, s.z, lin.mu).definite)
    stepped = jax.jit(lambda s, lin, step: jaxmpc._stepped(pb, s, lin, step))
    rows = pb.d_rows
    lines = []
    for k in range(st.solver.iters):
        lin = linearized(s)
        s = jaxmpc.at_duals(s, lin)  # (a first iterate's box duals: Options.box_dual_estimate)
        e0 = float(pb.kkt_error(lin.gl, lin.gu, s.s, s.z, 0.0))
        if bool(lin.done):
            lines.append(f"{k:3d}  E_0 {e0:.2e} <= tol: converged")
            return lines, k + 1
        step = newton(s, lin)
        new, (alpha, kept) = stepped(s, lin, step)
        du = float(np.abs(np.asarray(step[0]).reshape(N, 2)[:n]).max())
        limit = limiting_row(np.asarray(s.s), np.asarray(step[1]), st.solver.tau, N, rows)
        u0 = np.asarray(s.u)[:2]
        viol = max(0.0, -float(jnp.min(lin.gu[:rows], initial=jnp.inf)))
        lines.append(
            f"{k:3d}  mu {float(lin.mu):.1e}  E_0 {e0:.2e}  f {float(lin.f0):11.4f}  "
            f"definite {'yes' if bool(definite(s, lin)) else 'no ':3s}  max|du| {du:7.2f}  "
            f"step {float(alpha):.2e}{'' if bool(kept) else ' (rejected)'}  nu {float(new.nu):.1e}  "
            f"u0 ({u0[0]:+.3f}, {u0[1]:+.3f})  obstacle violation {viol:.1e}  cut by {limit}"
        )
        s = new
    return lines, st.solver.iters


def main(argv: list[str] | None = None) -> int:
    prog, about = "python -m experiments.grown_solve", __doc__.splitlines()[0]
    ap = argparse.ArgumentParser(prog=prog, description=about)
    add_individual(ap, 0.31431728, 18)
    ap.add_argument("--solve", type=int, default=0, help="which long lengthened solve (0: the first)")
    ap.add_argument("--min-iterations", type=int, default=20, help="what counts as a long solve")
    ap.add_argument("--ipopt-log", action="store_true", help="print IPOPT's iteration log too")
    args = ap.parse_args(argv)
    robot, train, st = bench.command_training_setup(ap, args.solver_option)
    individual = np.array([[args.threshold, args.large_horizon]])
    params = jax.tree.map(lambda a: a[0], bench.population_params(robot, train, individual))
    loop, steps = closed_loop(robot, st, params)
    its = np.array([int(sol.iterations) for _, _, sol, _ in steps])
    grown = np.array([g for *_, g in steps])  # lengthened and started from rest (Loop.grown)
    recalled = np.array([bool(q.recalled) for _, q, _, _ in steps])  # lengthened, from the last long plan
    lengthened = grown | recalled
    xs = np.array([np.asarray(c.x) for c, *_ in steps])
    stall = np.abs(xs[2:] - xs[:-2]).max(axis=1)[-100:]  # the last 100 steps' moves over two steps
    print(
        f"JAX closed loop: {len(steps)} steps, {its.sum()} iterations; {lengthened.sum()} lengthened-horizon "
        f"solves ({recalled.sum()} from the last long plan, Options.recall_tol), "
        f"{its[lengthened].mean() if lengthened.any() else float('nan'):.2f} iterations each; the others "
        f"{its[~lengthened].mean():.2f}; over its last 100 steps the state moves at most {stall.max():.2g} "
        f"(median {np.median(stall):.2g}) over two steps",
        flush=True,
    )
    long_ = [i for i in range(len(steps)) if grown[i] and its[i] >= args.min_iterations and i > 0]
    if args.solve >= len(long_):
        print(f"only {len(long_)} lengthened-horizon solves take {args.min_iterations} iterations or more")
        return 1
    i = long_[args.solve]
    c, q, sol, _ = steps[i]
    print(
        f"step {i}: horizon {int(c.n_prev)} -> {int(q.n)}, x = {np.round(np.asarray(c.x), 4).tolist()}, "
        f"{int(sol.iterations)} iterations in the loop",
        flush=True,
    )
    lines, count = replay(loop, st, c, q)
    print("\n".join(lines))
    same = "the loop's" if count == int(sol.iterations) else f"the loop's {int(sol.iterations)}: they differ"
    print(f"replayed: {count} iterations ({same})", flush=True)

    c_prev, q_prev, sol_prev, _ = steps[i - 1]
    n_prev = int(q_prev.n)
    prev = Plan(np.asarray(sol_prev.X)[: n_prev + 1], np.asarray(sol_prev.U)[:n_prev])
    guess = warm_start(prev, np.asarray(c.x), int(q.n), 1)
    rb = robot
    if args.ipopt_log:
        rb = dataclasses.replace(robot, ipopt=tuple((dict(robot.ipopt) | {"print_level": 5}).items()))
    res = IpoptMPC(rb, train.obstacles).solve(np.asarray(c.x), np.asarray(params.goal), guess)
    print(
        f"IPOPT on the same problem: {res.iterations} iterations ({res.return_status}), first control "
        f"{np.round(res.plan.U[0], 5).tolist()}; the JAX loop's {np.round(np.asarray(sol.U[0]), 5).tolist()}",
        flush=True,
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
