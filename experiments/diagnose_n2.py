"""Why the JAX N = 2 training loop parts from IPOPT's (docs/jax.md, "Not met"): a diagnosis.

    python -m experiments.diagnose_n2

1. Runs both closed loops (training scenario, N = 2, fixed mode) and finds the first step
   whose first controls differ by more than 1e-3, with the state difference just before.
2. At that step, from the IPOPT loop's own state and shifted plan, solves the JAX problem
   twice: the stages beyond the horizon padded with zeros (what the JAX loop does) and
   with the last control (what ``tests/test_jax.py`` gives it), and reports each first
   control and, for the zero padding, the interior-point iterations' line search: the
   step length taken and the first iteration at which every trial step is rejected.

A diagnostic, not a test: it prints what it finds.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from vhmpc_jax.config import CONFIG_DIR, load_robot, load_scenario
from vhmpc_jax.horizon import warm_start
from vhmpc_jax.loop import batched
from vhmpc_jax.loop.reference import ControllerSpec, run_episode
from vhmpc_jax.obstacles import pack
from vhmpc_jax.solvers import jaxmpc
from vhmpc_jax.solvers.ipopt import IpoptMPC

N, N_MAX = 2, 20


def line_search_trace(pb: jaxmpc._Problem, U0: np.ndarray, opt: jaxmpc.Options) -> list[tuple[float, bool]]:
    """(step length α·a_s, accepted) of each iteration of ``jaxmpc._iterate`` from U0 (cold duals)."""
    newton, merit, g = jax.jit(pb.newton), jax.jit(pb.merit), jax.jit(pb.g)
    u = jnp.clip(jnp.asarray(U0.reshape(-1)), pb.lo, pb.hi)
    s = jnp.maximum(g(u), opt.slack0)
    mu = jnp.asarray(opt.mu0)
    z = jnp.maximum(jnp.zeros_like(s), mu / s)
    out = []
    for _ in range(opt.iters):
        f0, gu, du, ds = newton(u, s, z, mu)
        sig = z / s
        dz = mu / s - z - sig * ds
        a_s = float(
            jnp.clip(jnp.min(jnp.where(ds < 0, -opt.tau * s / jnp.where(ds < 0, ds, -1.0), 1.0)), 0, 1)
        )
        a_z = float(
            jnp.clip(jnp.min(jnp.where(dz < 0, -opt.tau * z / jnp.where(dz < 0, dz, -1.0), 1.0)), 0, 1)
        )
        trials = [float(merit(u + a * a_s * du, s + a * a_s * ds, mu)) for a in opt.alphas]
        trials = [m if np.isfinite(m) else np.inf for m in trials]
        b = int(np.argmin(trials))
        m0 = float(f0 - mu * jnp.sum(jnp.log(s)) + opt.nu * jnp.sum(jnp.abs(gu - s)))
        keep = trials[b] < m0
        alpha = opt.alphas[b]
        out.append((alpha * a_s, keep))
        if keep:
            u, s, z = u + alpha * a_s * du, s + alpha * a_s * ds, z + alpha * a_z * dz
        mu = jnp.maximum(mu * opt.mu_factor, opt.mu_min)
    return out


def main() -> int:
    robot = load_robot(CONFIG_DIR / "robot" / "paper_sim.toml")
    sc = load_scenario(CONFIG_DIR / "scenarios" / "paper_train.toml")
    goal = np.asarray(sc.goal, float)
    ei = run_episode(sc, robot, ControllerSpec(N))
    ej = batched.run_scenarios(robot, [(sc, N, False)], capacity=1)[0]
    m = min(len(ei.u), len(ej.u))
    du = np.abs(ei.u[:m] - ej.u[:m]).max(axis=1)
    k = int(np.argmax(du > 1e-3))
    dx = np.abs(ei.x[:m] - ej.x[:m]).max(axis=1)
    print(
        f"first step with |u_jax - u_ipopt| > 1e-3: {k} (|du| {du[k]:.3f}); "
        f"state difference there {dx[k]:.1e}"
    )
    print(f"  IPOPT u0 {np.round(ei.u[k], 6)}, JAX loop u0 {np.round(ej.u[k], 6)}")

    solver, prev = IpoptMPC(robot, sc.obstacles), None
    for i in range(k + 1):
        guess = warm_start(prev, ei.x[i], N, 1)
        prev = solver.solve(ei.x[i], goal, guess).plan
    codes, params, valid = pack(sc.obstacles, 1)
    obs = jaxmpc.Obstacles(jnp.asarray(codes), jnp.asarray(params), jnp.asarray(valid))
    w = batched.weights(robot, 1.0)
    opt = jaxmpc.Options()
    solve = jax.jit(
        lambda U0: jaxmpc.solve(w, obs, jnp.asarray(ei.x[k]), jnp.asarray(goal), N, U0, jnp.zeros((N_MAX, 1)))
    )
    pads = {
        "zeros (the JAX loop)": np.zeros((N_MAX - N, 2)),
        "last control": np.repeat(guess.U[-1:], N_MAX - N, 0),
    }
    for name, pad in pads.items():
        U0 = np.vstack([guess.U, pad])
        print(
            f"  from IPOPT's warm start, padding {name}: JAX u0 "
            f"{np.round(np.asarray(solve(jnp.asarray(U0)).U[0]), 6)}"
        )
    pb = jaxmpc._Problem(w, obs, jnp.asarray(ei.x[k]), jnp.asarray(goal), N, opt, N_MAX)
    trace = line_search_trace(pb, np.vstack([guess.U, pads["zeros (the JAX loop)"]]), opt)
    first_reject = next((i for i, (_, kept) in enumerate(trace) if not kept), None)
    print(
        "  zero padding, step length per iteration:",
        " ".join(f"{a:.2g}{'' if kept else 'x'}" for a, kept in trace),
    )
    print(f"  first iteration whose every trial step is rejected (x): {first_reject}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
