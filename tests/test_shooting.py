"""experiments.shooting's multiple-shooting solver: the measuring device of docs/speed.md's
"The lengthened-horizon solves" agrees with the single-shooting solver where theory says
it must."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from experiments import shooting
from vhmpc_jax.loop import batched
from vhmpc_jax.obstacles import pack
from vhmpc_jax.solvers import jaxmpc

N = 20
_STEPS: dict = {}


def _steps(robot, train):
    """(single shooting's first Newton step in the controls, multiple shooting's), jitted once."""
    if "fn" not in _STEPS:
        w = batched.weights(robot, 1.0)
        obs = jaxmpc.Obstacles(*(jnp.asarray(a) for a in pack(train.obstacles, 1)))
        goal = jnp.asarray(train.goal)
        opt = jaxmpc.Options()
        # the dense linear solver: its inertia correction shifts by reg_indefinite − λ_min
        # with λ_min exact, as the multiple-shooting solver's does (the Riccati path
        # brackets λ_min on a grid, so its shifted steps differ where the system is
        # indefinite, as most are from these random starts)
        dense = opt._replace(linear_solver="dense")

        def both(x0, n, U):
            pb = jaxmpc._Problem(w, obs, x0, goal, n, dense, N)
            it = jaxmpc._start(pb, U, jnp.zeros((N, 1)), False)
            lin = jaxmpc._linearized(pb, it)
            du = pb.step(lin.model, lin.gu, it.u, it.s, it.z, lin.mu)[0]
            X = jaxmpc.rollout(w, x0, U)
            dv = shooting.ms_first_step(w, obs, x0, goal, n, X, U, opt)
            return du, dv[3 * N :]

        _STEPS["fn"] = jax.jit(both)
    return _STEPS["fn"]


@settings(max_examples=15, deadline=None)
@given(seed=st.integers(0, 10_000), n=st.integers(2, N))
def test_multiple_shootings_first_step_from_a_feasible_start_is_single_shootings(train, robot, seed, n):
    # From a dynamically feasible start (the states the controls' rollout) and the
    # dynamics' multipliers that zero the states' part of the Lagrangian's gradient (the
    # adjoint), the multiple-shooting Newton system reduced to the controls is the
    # condensed single-shooting one (the same reduced Hessian, the same right-hand side,
    # the same inertia correction): the first steps in the controls must agree with the
    # dense condensed solver's. They are two factorizations of one system (LU of the
    # 160-row KKT matrix, of the 40-row condensed one), so the tolerance is relative to
    # the step's size, 1e-6: the systems' conditioning leaves about that many digits.
    rng = np.random.default_rng(seed)
    x0 = jnp.asarray([rng.uniform(0, 3), rng.uniform(2, 4.5), rng.uniform(-np.pi, np.pi)])
    U = jnp.asarray(np.column_stack([rng.uniform(-0.5, 0.5, N), rng.uniform(-1.5, 1.5, N)]))
    du, dv = (np.asarray(a) for a in _steps(robot, train)(x0, jnp.asarray(n), U))
    assert np.all(np.isfinite(du)) and np.all(np.isfinite(dv))
    scale = max(1.0, float(np.abs(du).max()))
    assert np.abs(du - dv).max() <= 1e-6 * scale, (seed, n, np.abs(du - dv).max(), scale)
