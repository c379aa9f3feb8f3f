"""RK4: fourth-order convergence, agreement with the closed-form unicycle, plant stepping."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st

from vhmpc_jax.dynamics import integrate, rk4_step, unicycle, unicycle_exact, unicycle_rk4_step
from vhmpc_jax.ops import NUMPY, jax_ops

jax.config.update("jax_enable_x64", True)  # as the JAX parts run (vhmpc_jax.solvers.jaxmpc)
JAX = jax_ops()


def _rk4_error(x0, u, t_end, steps, step=unicycle_rk4_step):
    x = np.array(x0, dtype=float)
    for _ in range(steps):
        x = step(NUMPY, x, np.array(u), t_end / steps)
    return np.linalg.norm(x - unicycle_exact(x0, u, t_end))


@pytest.mark.parametrize("step", [unicycle_rk4_step, rk4_step], ids=["written-out", "classic"])
def test_rk4_is_fourth_order(step):
    # Error ratio between step h and h/2 is 2^4 = 16 for a fourth-order method; the
    # fitted slope over four halvings must be within 0.15 of 4 (round-off is far below).
    x0, u = np.array([0.3, -0.2, 0.4]), np.array([0.5, 1.3])
    steps = np.array([4, 8, 16, 32])
    errors = np.array([_rk4_error(x0, u, 2.0, n, step) for n in steps])
    slope = -np.polyfit(np.log(steps), np.log(errors), 1)[0]
    assert abs(slope - 4.0) < 0.15, (slope, errors)


@settings(max_examples=60, deadline=None)
@given(
    v=st.floats(-0.5, 0.5),
    w=st.floats(-1.6, 1.6),
    th=st.floats(-np.pi, np.pi),
)
@example(v=0.5, w=1e-12, th=1.0)  # once found: the closed form's cancellation at tiny ω
def test_rk4_matches_exact_unicycle_at_the_paper_period(v, w, th):
    # One RK4 step of T = 0.1 s: local error O((ωT)^5 v T) ≲ 1e-7 m for the paper's bounds.
    x0, u = np.array([1.0, 2.0, th]), np.array([v, w])
    x1 = unicycle_rk4_step(NUMPY, x0, u, 0.1)
    assert np.allclose(x1, unicycle_exact(x0, u, 0.1), atol=1e-7)
    assert np.isclose(x1[2], th + w * 0.1)  # heading integrates exactly


@settings(max_examples=200, deadline=None)
@given(
    x=st.tuples(st.floats(-50, 50), st.floats(-50, 50), st.floats(-20, 20)),
    u=st.tuples(st.floats(-3, 3), st.floats(-10, 10)),
    dt=st.floats(1e-4, 1.0),
)
def test_written_out_step_is_the_classic_rk4_of_the_unicycle(x, u, dt):
    # The model's step (every solver and plant uses it) is the classic RK4 of the unicycle
    # with its second and third stages merged, so the two agree to rounding: 1e-13 of the
    # state's scale, in NumPy and in JAX (float64), far beyond the paper's bounds.
    x, u = np.array(x), np.array(u)
    want = rk4_step(NUMPY, x, u, dt, unicycle)
    scale = 1.0 + np.abs(want).max()
    assert np.abs(unicycle_rk4_step(NUMPY, x, u, dt) - want).max() <= 1e-13 * scale
    got = np.asarray(unicycle_rk4_step(JAX, jnp.asarray(x), jnp.asarray(u), dt))
    assert np.abs(got - want).max() <= 1e-13 * scale


def test_integrate_splits_long_durations_into_bounded_steps():
    x0, u = np.array([0.0, 0.0, 0.0]), np.array([0.4, 1.0])
    one_step = integrate(x0, u, 1.0, max_step=1.0)
    fine = integrate(x0, u, 1.0, max_step=0.1)
    exact = unicycle_exact(x0, u, 1.0)
    assert np.linalg.norm(fine - exact) < np.linalg.norm(one_step - exact) / 100
    assert np.array_equal(integrate(x0, u, 0.0, 0.1), x0)
