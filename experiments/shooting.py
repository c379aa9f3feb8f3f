"""Single against multiple shooting on the solves that take the iterations (docs/speed.md,
"The lengthened-horizon solves: shooting and the first μ").

    python -m experiments.shooting [--individuals 60] [--kept 200] [--out DIR]

The bench's longest episodes end at the time limit with a lengthened-horizon solve every
other step, and those solves take about twice IPOPT's iterations (docs/jax.md, "The
iteration budget"). The JAX solver is single shooting (the controls are the variables,
the states their RK4 rollout); the reference's IPOPT is multiple shooting. This measures
whether the shooting is the difference, on the same problems, with everything else the
JAX solver's:

1. The first ``--individuals`` of the bench's population (drawn as ``python -m
   vhmpc_jax.bench --batches 2000`` draws them) run through the IPOPT reference loop
   (fixed mode, training scenario). Every solve whose horizon is longer than the
   previous step's (a lengthened horizon) is kept, with its start, its warm start and
   IPOPT's iterations and plan; so are ``--kept`` solves drawn from the others.
2. Each is solved from the same warm start by
   - ``single``: :func:`vhmpc_jax.solvers.jaxmpc.solve` (the default options, padded to
     N_max, the grown stages' controls at rest as the closed loops start them, the
     obstacle duals from zero);
   - ``multiple``: :func:`solve_ms` below, a dense primal-dual interior point over
     (x_1..x_N, u_0..u_{N-1}) with the dynamics as equality rows: the same slacks,
     barrier rule, tolerance, budget, fraction to the boundary, ℓ1 merit (with the
     equality rows' residual), merit weight rule, slack reset, line search and
     inertia correction (the shift reg_indefinite − λ_min on the controls, λ_min that
     of the reduced Hessian, as the condensed system's) as ``single``. It starts from
     the reference's own warm start (X and U as IPOPT gets them: the grown stages' states
     at the last state, their controls the last control) and from the multipliers of
     the dynamics that make its first step ``single``'s where the warm start is
     dynamically feasible (the adjoint);
   - ``multiple_rest``: the same, the grown stages' controls at rest (so the warm start
     is feasible and ``single``'s).
3. Printed and written to ``shooting.json``: per kind of solve (lengthened in episodes
   that time out, lengthened in the others, kept), the mean and largest iterations of
   IPOPT and of each, how many end at the budget, the cost relative to IPOPT's (median,
   95th percentile of its magnitude) and how often the first control is within 0.02 of
   IPOPT's. ``--variant KEY=VALUE,...`` runs both solvers again with those
   :class:`vhmpc_jax.solvers.jaxmpc.Options` (every problem of the run: e.g. ``mu0=1.0``
   for what ``Options.mu0_grown`` does to the lengthened-horizon solves alone).

A diagnostic, not a test: the multiple-shooting solver here is dense (eigenvalues and an
LU solve of its 160-row KKT system), a measuring device, not a candidate for the pool.
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from vhmpc_jax import bench
from vhmpc_jax.io.machine import describe
from vhmpc_jax.io.results import write_json
from vhmpc_jax.loop import batched
from vhmpc_jax.obstacles import pack
from vhmpc_jax.solvers import jaxmpc

CAPACITY = 1


class MSStep(NamedTuple):
    """An iteration's model at its iterate, its end test, μ and Newton step."""

    gv: jax.Array  # g(v)
    hv: jax.Array  # h(v)
    Jg: jax.Array
    gf: jax.Array  # ∇f(v)
    done: jax.Array  # E_0 ≤ tol
    mu: jax.Array  # the monotone rule's μ
    K: jax.Array  # the KKT matrix, shifted
    rhs: jax.Array  # the first block of its right-hand side
    dv: jax.Array  # the Newton step (Δx_1..Δx_N, Δu)
    y_new: jax.Array  # the dynamics' multipliers after the whole step


def fraction_to_boundary(x, dx, tau):
    """The largest step length in [0, 1] keeping x + α·dx ≥ (1 − τ)·x (x > 0)."""
    return jnp.clip(jnp.min(jnp.where(dx < 0, -tau * x / jnp.where(dx < 0, dx, -1.0), 1.0)), 0.0, 1.0)


def pad_rows(a, length, fill_last=True):
    """``a``'s rows padded to ``length`` with copies of its last row, or with zeros."""
    k = length - len(a)
    return np.vstack([a, np.repeat(a[-1:], k, 0) if fill_last else np.zeros((k, a.shape[1]))])


class MSState(NamedTuple):
    v: jax.Array  # (3N + 2N,) states x_1..x_N, then controls u_0..u_{N-1}
    s: jax.Array
    z: jax.Array
    y: jax.Array  # (3N,) multipliers of the dynamics rows
    mu: jax.Array
    nu: jax.Array
    done: jax.Array


def ms_functions(w, obs, x0, goal, n, N):
    """(f, g, h) of the multiple-shooting problem over v = (x_1..x_N, u_0..u_{N-1}): the
    JAX solver's objective and inequalities (obstacle rows of the active stages, then the
    box's lower and upper rows) at the states, h the dynamics' defects."""
    m, _ = jaxmpc.masks(n, N)
    act = jaxmpc.activity(m, obs.valid).reshape(-1)
    lo, hi = jnp.tile(w.u_min, N), jnp.tile(w.u_max, N)

    def unpack(v):
        X = jnp.concatenate([x0[None], v[: 3 * N].reshape(N, 3)])
        return X, v[3 * N :].reshape(N, 2)

    def f(v):
        X, U = unpack(v)
        return jaxmpc.objective(w, X, U, goal, n)

    def g(v):
        X, U = unpack(v)
        c, _ = jaxmpc.constraint_values(w, obs, X, U, n)
        u = v[3 * N :]
        return jnp.concatenate([jnp.where(act, c.reshape(-1), 1.0), u - lo, hi - u])

    def h(v):
        X, U = unpack(v)
        return (X[1:] - jax.vmap(lambda x, u: jaxmpc.step(w, x, u))(X[:-1], U)).reshape(-1)

    return f, g, h


def solve_ms(w, obs, x0, goal, n, X0, U0, opt: jaxmpc.Options):
    """The multiple-shooting interior point (module docstring): (X, U, iterations, done)."""
    N = U0.shape[0]
    st0, _, iteration = ms_iteration(w, obs, x0, goal, n, X0, U0, opt)
    its, st = jax.lax.while_loop(
        lambda c: (c[0] < opt.iters) & ~c[1].done,
        lambda c: (c[0] + 1, iteration(c[1])),
        (jnp.asarray(0), st0),
    )
    X = jnp.concatenate([x0[None], st.v[: 3 * N].reshape(N, 3)])
    return X, st.v[3 * N :].reshape(N, 2), its, st.done


def ms_iteration(w, obs, x0, goal, n, X0, U0, opt: jaxmpc.Options):
    """:func:`solve_ms`'s first iterate, its Newton step (state → :class:`MSStep`) and its
    iteration (state → state)."""
    N = U0.shape[0]
    nx, nv = 3 * N, 5 * N
    f, g, h = ms_functions(w, obs, x0, goal, n, N)
    v0 = jnp.concatenate(
        [X0[1:].reshape(-1), jnp.clip(U0.reshape(-1), jnp.tile(w.u_min, N), jnp.tile(w.u_max, N))]
    )
    s0 = jnp.maximum(g(v0), opt.slack0)
    mu0 = jnp.asarray(opt.mu0, v0.dtype)
    z0 = mu0 / s0

    def lagrangian(v, y, z):
        return f(v) - y @ h(v) - z @ g(v)

    def adjoint(v, z):
        """The dynamics' multipliers that zero the states' part of ∇L (Jh's state block is
        unit lower block-bidiagonal, so invertible)."""
        gx = jax.grad(lambda v: f(v) - z @ g(v))(v)[:nx]
        Jh = jax.jacfwd(h)(v)[:, :nx]
        return jnp.linalg.solve(Jh.T, gx)

    def kkt_error(gl, gv, hv, s, z, y, mu):
        sd = jnp.maximum(1.0, (jnp.sum(z) + jnp.sum(jnp.abs(y))) / (100.0 * (z.shape[0] + y.shape[0])))
        return jnp.maximum(
            jnp.maximum(
                jnp.max(jnp.abs(gl)) / sd, jnp.maximum(jnp.max(jnp.abs(gv - s)), jnp.max(jnp.abs(hv)))
            ),
            jnp.max(jnp.abs(s * z - mu)) / sd,
        )

    def merit(v, s, mu, nu):
        residual = jnp.sum(jnp.abs(g(v) - s)) + jnp.sum(jnp.abs(h(v)))
        return f(v) - mu * jnp.sum(jnp.log(s)) + nu * residual

    def newton(st: MSState) -> MSStep:
        v, s, z, y, mu = st.v, st.s, st.z, st.y, st.mu
        gv, hv = g(v), h(v)
        Jg, Jh = jax.jacfwd(g)(v), jax.jacfwd(h)(v)
        gf = jax.grad(f)(v)
        gl = gf - Jh.T @ y - Jg.T @ z
        done = kkt_error(gl, gv, hv, s, z, y, 0.0) <= opt.tol
        for _ in range(2):  # the monotone rule, as jaxmpc._monotone_mu
            solved = (kkt_error(gl, gv, hv, s, z, y, mu) <= opt.kappa_eps * mu) & (mu > opt.mu_min)
            mu = jnp.where(
                solved, jnp.maximum(opt.mu_min, jnp.minimum(opt.kappa_mu * mu, mu**opt.theta_mu)), mu
            )
        sig = z / s
        H = jax.hessian(lagrangian)(v, y, z) + Jg.T @ (sig[:, None] * Jg)
        # the inertia correction of the condensed system: λ_min of the reduced Hessian
        # ZᵀHZ, Z the null space of Jh (dx = −Jx⁻¹ Ju du), the shift on the controls
        Zx = -jnp.linalg.solve(Jh[:, :nx], Jh[:, nx:])
        Z = jnp.concatenate([Zx, jnp.eye(nv - nx, dtype=v.dtype)])
        lmin = jnp.linalg.eigvalsh(Z.T @ H @ Z)[0]
        shift = jnp.where(lmin <= 0.0, opt.reg_indefinite - lmin, 0.0)
        H = H + jnp.diag(jnp.concatenate([jnp.zeros(nx, v.dtype), jnp.full(nv - nx, shift)]))
        rhs = -gf + Jg.T @ (mu / s - sig * (gv - s))
        K = jnp.block([[H, Jh.T], [Jh, jnp.zeros((nx, nx), v.dtype)]])
        sol = jnp.linalg.solve(K, jnp.concatenate([rhs, -hv]))
        return MSStep(gv, hv, Jg, gf, done, mu, K, rhs, sol[:nv], -sol[nv:])

    def iteration(st: MSState) -> MSState:
        v, s, z, y, _, nu, _ = st
        gv, hv, Jg, gf, done, mu, K, rhs, dv, y_new = newton(st)
        sig = z / s
        ds = Jg @ dv + (gv - s)
        dz = mu / s - z - sig * ds
        dphi = gf @ dv - mu * jnp.sum(ds / s)
        res = jnp.sum(jnp.abs(gv - s)) + jnp.sum(jnp.abs(hv))
        need = jnp.where((dphi > 0) & (res > 0), dphi / (0.9 * jnp.where(res > 0, res, 1.0)), 0.0)
        nu = jnp.maximum(
            nu,
            jnp.maximum(
                opt.nu_dual * jnp.maximum(jnp.max(z), jnp.max(jnp.abs(y_new))), jnp.minimum(need, opt.nu_max)
            ),
        )
        a_s, a_z = fraction_to_boundary(s, ds, opt.tau), fraction_to_boundary(z, dz, opt.tau)
        m0 = merit(v, s, mu, nu)
        alphas = jnp.asarray(opt.alphas, v.dtype)

        def trial(alpha):
            a = alpha * a_s
            vn = v + a * dv
            gn = g(vn)
            sn = jnp.maximum(s + a * ds, gn)
            m = merit(vn, sn, mu, nu)
            return vn, sn, jnp.where(jnp.isfinite(m), m, jnp.inf)

        vs, ss, ms = jax.vmap(trial)(alphas)
        # IPOPT's second-order correction (Wächter & Biegler 2006, eq. 27), once, where the
        # whole step is rejected: the same system, the defects' right-hand side
        # α·h(v) + h(v + αΔv); without it the ℓ1 merit rejects the whole steps whose
        # defects grow to second order (the Maratos effect), which single shooting,
        # feasible throughout, does not meet
        c_soc = a_s * hv + h(v + a_s * dv)
        sol2 = jnp.linalg.solve(K, jnp.concatenate([rhs, -c_soc]))
        d2, y2 = sol2[:nv], -sol2[nv:]
        ds2 = Jg @ d2 + (gv - s)
        a2 = fraction_to_boundary(s, ds2, opt.tau)
        v2 = v + a2 * d2
        s2 = jnp.maximum(s + a2 * ds2, g(v2))
        m2 = merit(v2, s2, mu, nu)
        m2 = jnp.where(jnp.isfinite(m2), m2, jnp.inf)
        b = jnp.where(ms[0] < m0, 0, jnp.argmin(ms))
        use_soc = (ms[0] >= m0) & (m2 < m0)
        keep = (ms[b] < m0) | use_soc
        alpha = jnp.where(use_soc, 1.0, alphas[b])
        new = MSState(
            jnp.where(keep, jnp.where(use_soc, v2, vs[b]), v),
            jnp.where(keep, jnp.where(use_soc, s2, ss[b]), s),
            jnp.where(keep, z + alpha * a_z * dz, z),
            jnp.where(keep, jnp.where(use_soc, y + a2 * (y2 - y), y + alpha * a_s * (y_new - y)), y),
            mu,
            nu,
            done | (~keep & (mu <= opt.mu_min)),
        )
        return jax.tree.map(lambda a, b: jnp.where(done, a, b), st._replace(done=done), new)

    st0 = MSState(v0, s0, z0, adjoint(v0, z0), mu0, jnp.asarray(opt.nu, v0.dtype), jnp.asarray(False))
    return st0, newton, iteration


def ms_first_step(w, obs, x0, goal, n, X0, U0, opt: jaxmpc.Options):
    """The Newton step (Δx_1..Δx_N, Δu) of :func:`solve_ms`'s first iteration."""
    st0, newton, _ = ms_iteration(w, obs, x0, goal, n, X0, U0, opt)
    return newton(st0).dv


def sample(robot, train, pop, kept: int, seed: int = 0) -> list[dict]:
    """The IPOPT reference loop over ``pop``: every lengthened-horizon solve and ``kept``
    of the others, with (start, warm start, previous horizon, IPOPT's plan and iterations)."""
    from experiments.common import recorded_ipopt_solves  # CasADi
    from vhmpc_jax.loop.reference import ControllerSpec, run_episode

    lengthened, others = [], []
    with recorded_ipopt_solves() as record:
        for e, (th, big) in enumerate(pop):
            record.clear()
            ep = run_episode(train, robot.with_rule(th, int(big)), ControllerSpec(None))
            prev_n = None
            for k, r in enumerate(record):
                n = r["guess"].horizon
                r.update(episode=e, step=k, prev_n=prev_n, timeout=not ep.reached_goal)
                if prev_n is not None and n > prev_n:
                    lengthened.append(r)
                elif prev_n is not None:
                    others.append(r)
                prev_n = n
            print(
                f"  individual {e}: threshold {th:.3f} m, largeHorizon {int(big)}, "
                f"{'goal' if ep.reached_goal else 'timeout'}, {len(record)} solves",
                flush=True,
            )
    rng = np.random.default_rng(seed)
    pick = rng.choice(len(others), size=min(kept, len(others)), replace=False)
    return lengthened + [others[i] for i in sorted(pick)]


def batch_inputs(robot, train, probs, N):
    """Padded arrays of the problems: start, goal, horizon, the warm starts."""
    x0 = np.array([p["x0"] for p in probs])
    goal = np.array([p["goal"] for p in probs])
    n = np.array([p["guess"].horizon for p in probs], dtype=np.int32)
    X0 = np.array([pad_rows(p["guess"].X, N + 1) for p in probs])
    U0 = np.array([pad_rows(p["guess"].U, N) for p in probs])
    # the closed loops' start (vhmpc_jax.loop.batched): a grown stage (past the previous
    # horizon) at rest
    U_rest = U0.copy()
    for i, p in enumerate(probs):
        U_rest[i][np.arange(N) >= p["prev_n"]] = 0.0
    w = batched.weights(robot, 1.0)
    X_rest = np.asarray(jax.vmap(lambda a, u: jaxmpc.rollout(w, a, u))(jnp.asarray(x0), jnp.asarray(U_rest)))
    return x0, goal, n, X0, U0, X_rest, U_rest


def summary(probs, name, its, U, cost, done, budget) -> dict:
    ref_its = np.array([p["res"].iterations for p in probs])
    ref_cost = np.array([p["ref_cost"] for p in probs])
    gap = (cost - ref_cost) / np.abs(ref_cost)
    du = np.array([np.abs(U[i, 0] - p["res"].plan.U[0]).max() for i, p in enumerate(probs)])
    return {
        "solver": name,
        "mean_iterations": float(its.mean()),
        "max_iterations": int(its.max()),
        "at_budget": int((its >= budget).sum()),
        "not_converged": int((~done).sum()),
        "ipopt_mean_iterations": float(ref_its.mean()),
        "cost_gap_median": float(np.median(gap)),
        "cost_gap_abs_p95": float(np.percentile(np.abs(gap), 95)),
        "first_control_within_0.02": float(np.mean(du <= 0.02)),
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m experiments.shooting", description=__doc__.splitlines()[0])
    ap.add_argument("--individuals", type=int, default=60)
    ap.add_argument("--kept", type=int, default=200, help="solves drawn from the others (not lengthened)")
    ap.add_argument(
        "--variant",
        action="append",
        default=[],
        metavar="KEY=VALUE[,KEY=VALUE]",
        help="solver options of a further run of both solvers (repeatable)",
    )
    ap.add_argument("--single-only", action="store_true", help="leave the multiple-shooting solver out")
    ap.add_argument("--out", default="runs/shooting")
    args = ap.parse_args(argv)
    robot, train, st = bench.training_setup([])
    try:
        variants = [(v, bench.solver_options([i for i in v.split(",") if i])) for v in args.variant]
    except ValueError as e:
        ap.error(str(e))
    opt = st.solver._replace(batch_axis=None)
    N = opt.n_max
    pop = bench.draw_population(2000, 0)[: args.individuals]
    probs = sample(robot, train, pop, args.kept)
    w = batched.weights(robot, 1.0)
    codes, params, valid = (jnp.asarray(a) for a in pack(train.obstacles, CAPACITY))
    obs = jaxmpc.Obstacles(codes, params, valid)
    x0, goal, n, X0, U0, X_rest, U_rest = batch_inputs(robot, train, probs, N)
    cost_fn = jax.jit(jax.vmap(lambda X, U, gl, n: jaxmpc.objective(w, X, U, gl, n)))
    ref_X = np.array([pad_rows(p["res"].plan.X, N + 1) for p in probs])
    ref_U = np.array([pad_rows(p["res"].plan.U, N, fill_last=False) for p in probs])
    for p, c in zip(probs, np.asarray(cost_fn(ref_X, ref_U, goal, n)), strict=True):
        p["ref_cost"] = float(c)

    out: dict = {
        "machine": describe(),
        "individuals": args.individuals,
        "problems": len(probs),
        "variants": {v: o for v, o in variants},
        "kinds": {},
    }
    runs = {}
    for label, over in [("", {}), *variants]:
        o = opt._replace(**over)
        single = jax.jit(
            jax.vmap(lambda x, gl, n, u, o=o: jaxmpc.solve(w, obs, x, gl, n, u, jnp.zeros((N, CAPACITY)), o))
        )
        multiple = jax.jit(jax.vmap(lambda x, gl, n, X, U, o=o: solve_ms(w, obs, x, gl, n, X, U, o)))
        tag = f" [{label}]" if label else ""
        sol = single(x0, goal, n, U_rest)
        runs["single" + tag] = (
            np.asarray(sol.iterations),
            np.asarray(sol.U),
            np.asarray(sol.cost),
            np.ones(len(probs), bool),
        )
        for name, (Xs, Us) in (
            () if args.single_only else (("multiple", (X0, U0)), ("multiple_rest", (X_rest, U_rest)))
        ):
            X, U, its, done = (np.asarray(a) for a in multiple(x0, goal, n, Xs, Us))
            runs[name + tag] = (its, U, np.asarray(cost_fn(X, U, goal, n)), done)
    kinds = {
        "lengthened, timeout episodes": [p["prev_n"] < p["guess"].horizon and p["timeout"] for p in probs],
        "lengthened, goal episodes": [p["prev_n"] < p["guess"].horizon and not p["timeout"] for p in probs],
        "shortened": [p["prev_n"] > p["guess"].horizon for p in probs],
        "kept": [p["prev_n"] == p["guess"].horizon for p in probs],
    }
    for kind, sel in kinds.items():
        sel = np.array(sel)
        if not sel.any():
            continue
        sub = [p for p, k in zip(probs, sel, strict=True) if k]
        out["kinds"][kind] = {"problems": int(sel.sum()), "solvers": []}
        print(f"{kind}: {int(sel.sum())} problems", flush=True)
        for name, (its, U, cost, done) in runs.items():
            row = summary(sub, name, its[sel], U[sel], cost[sel], done[sel], opt.iters)
            out["kinds"][kind]["solvers"].append(row)
            print(
                f"  {name:28s} {row['mean_iterations']:5.1f} iterations (max {row['max_iterations']}, "
                f"{row['at_budget']} at the budget; IPOPT {row['ipopt_mean_iterations']:.1f}), "
                f"cost gap median {row['cost_gap_median']:.2e}, |p95| {row['cost_gap_abs_p95']:.2e}, "
                f"first control within 0.02: {row['first_control_within_0.02']:.3f}",
                flush=True,
            )
    print(f"wrote {write_json(out, Path(args.out) / 'shooting.json')}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
