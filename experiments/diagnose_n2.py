"""Why the JAX N = 2 training loop parted from IPOPT's, and what fixed it (docs/jax.md).

    python -m experiments.diagnose_n2

For the solver as it was (a fixed ℓ1 merit weight ν = 1e4: ``FIXED_WEIGHT`` below) and
as it is (``jaxmpc.Options()``: the weight raised above the duals and to the least value
that makes the Newton step a descent direction):

1. Runs both closed loops (training scenario, N = 2, fixed mode) and finds the first step
   whose first controls differ by more than 1e-3, with the state difference there.
2. At that step, from the IPOPT loop's own state and shifted plan, solves the JAX problem
   (the stages beyond the horizon padded with zeros, as the JAX loop does) and reports
   the first control, the interior-point iterations' step lengths, the first iteration at
   which every trial step is rejected, and at the end the obstacle row's dual, the merit
   weight and the largest violation.

With the fixed weight the loops part at step 63, where the robot meets the training box
at full speed: the obstacle dual grows past ν, the Newton step stops being a descent
direction of the merit, every trial step is rejected from iteration 8 and the solve
stalls 1.8 cm inside the clearance at v0 = 0.5006, outside the speed bound. With the
adaptive weight the two loops do not part.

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
# the solver before the adaptive merit weight: ν fixed at 1e4
FIXED_WEIGHT = jaxmpc.Options(
    n_max=N_MAX, nu=1e4, nu_dual=0.0, nu_max=0.0, slack_reset=False, mu_strategy="fixed", iters=30
)


def trace_solve(pb: jaxmpc._Problem, U0: np.ndarray):
    """Each iteration's (step length α·a_s, accepted) of ``jaxmpc._iterate`` from U0
    (cold duals), and the final iterate."""
    iteration = jax.jit(lambda st: jaxmpc._iteration(pb, st))
    st = jaxmpc._start(pb, jnp.asarray(U0), jnp.zeros((N_MAX, 1)), False)
    out = []
    for _ in range(pb.opt.iters):
        st, (a, keep) = iteration(st)
        if bool(st.done):  # converged (the "monotone" μ strategy's end)
            break
        out.append((float(a), bool(keep)))
    return out, st


def diagnose(name: str, opt: jaxmpc.Options, robot, sc, ei) -> None:
    goal = np.asarray(sc.goal, float)
    ej = batched.run_scenarios(robot, [(sc, N, False)], capacity=1, solver=opt)[0]
    m = min(len(ei.u), len(ej.u))
    du = np.abs(ei.u[:m] - ej.u[:m]).max(axis=1)
    dx = np.abs(ei.x[:m] - ej.x[:m]).max(axis=1)
    print(f"{name}: JAX collided {ej.summary['collided']}, IPOPT collided {ei.summary['collided']}")
    if not np.any(du > 1e-3):
        print(f"  the loops never part: max |u_jax - u_ipopt| {du.max():.1e} over {m} steps")
        return
    k = int(np.argmax(du > 1e-3))
    print(f"  first step with |u_jax - u_ipopt| > 1e-3: {k} (|du| {du[k]:.3f}); state difference {dx[k]:.1e}")
    print(f"  IPOPT u0 {np.round(ei.u[k], 6)}, JAX loop u0 {np.round(ej.u[k], 6)}")
    solver, prev = IpoptMPC(robot, sc.obstacles), None
    for i in range(k + 1):
        guess = warm_start(prev, ei.x[i], N, 1)
        prev = solver.solve(ei.x[i], goal, guess).plan
    codes, params, valid = pack(sc.obstacles, 1)
    obs = jaxmpc.Obstacles(jnp.asarray(codes), jnp.asarray(params), jnp.asarray(valid))
    pb = jaxmpc._Problem(
        batched.weights(robot, 1.0), obs, jnp.asarray(ei.x[k]), jnp.asarray(goal), N, opt, N_MAX
    )
    trace, st = trace_solve(pb, np.vstack([guess.U, np.zeros((N_MAX - N, 2))]))
    first_reject = next((i for i, (_, kept) in enumerate(trace) if not kept), None)
    g = np.asarray(pb.g(st.u))
    print(f"  from IPOPT's warm start: JAX u0 {np.round(np.asarray(st.u[:2]), 6)}")
    print(
        "  step length per iteration (x: every trial rejected):",
        " ".join(f"{a:.2g}{'' if kept else 'x'}" for a, kept in trace),
    )
    print(f"  first iteration whose every trial step is rejected: {first_reject}")
    print(
        f"  at the end: largest obstacle dual {float(jnp.max(st.z[: pb.d_rows])):.3g}, "
        f"merit weight {float(st.nu):.3g}, largest violation {max(0.0, -g.min()):.2e}"
    )


def main() -> int:
    robot = load_robot(CONFIG_DIR / "robot" / "paper_sim.toml")
    sc = load_scenario(CONFIG_DIR / "scenarios" / "paper_train.toml")
    ei = run_episode(sc, robot, ControllerSpec(N))
    diagnose("fixed merit weight 1e4 (the solver before)", FIXED_WEIGHT, robot, sc, ei)
    diagnose("adaptive merit weight (jaxmpc.Options())", jaxmpc.Options(n_max=N_MAX), robot, sc, ei)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
