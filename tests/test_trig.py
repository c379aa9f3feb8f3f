"""The JAX parts' sine and cosine (vhmpc_jax.trig) against the C library's, and their derivatives."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from vhmpc_jax import flops, trig
from vhmpc_jax.ops import jax_ops

jax.config.update("jax_enable_x64", True)

_SINCOS = jax.jit(trig.sincos)


def _ulps(got, want):
    """|got − want| in units of the last place of want (of the smallest normal near 0)."""
    return np.abs(got - want) / np.spacing(np.maximum(np.abs(want), np.finfo(float).tiny))


@pytest.mark.parametrize("scale", [1.0, 10.0, 1e3, 2.0**20 * np.pi / 2])
def test_sincos_is_within_two_ulps_of_the_c_library(scale):
    # 2 units in the last place: fdlibm's kernels are within 1 on [−π/4, π/4]; the
    # reduction by three exact parts of π/2 and the final sign add at most one more. The
    # absolute bound (2^-52) is where the value is near a root: there the last place of
    # the value is far below that of the argument's reduction.
    x = np.random.default_rng(int(scale)).uniform(-scale, scale, 200_000)
    s, c = (np.asarray(v) for v in _SINCOS(x))
    for got, want in ((s, np.sin(x)), (c, np.cos(x))):
        bad = (_ulps(got, want) > 2.0) & (np.abs(got - want) > 2.0**-52)
        assert not bad.any(), (x[bad][:5], got[bad][:5], want[bad][:5])


@settings(max_examples=200, deadline=None)
@given(st.floats(-1e4, 1e4, allow_nan=False))
def test_drawn_arguments_match_the_c_library(x):
    s, c = (float(v) for v in _SINCOS(np.float64(x)))
    assert abs(s - np.sin(x)) <= 2.0**-52 and abs(c - np.cos(x)) <= 2.0**-52, (x, s, c)


def test_quadrant_boundaries_and_special_values():
    # multiples of π/4 (the reduction's ends and the quadrants' swaps), signed zeros, ±inf, NaN
    x = np.concatenate([np.arange(-40, 41) * (np.pi / 4), np.nextafter(np.arange(-8, 9) * (np.pi / 4), 10.0)])
    s, c = (np.asarray(v) for v in _SINCOS(x))
    np.testing.assert_allclose(s, np.sin(x), rtol=0, atol=2.0**-52)
    np.testing.assert_allclose(c, np.cos(x), rtol=0, atol=2.0**-52)
    s, c = (np.asarray(v) for v in _SINCOS(np.array([0.0, -0.0, np.inf, -np.inf, np.nan])))
    assert s[0] == 0.0 and c[0] == 1.0 and c[1] == 1.0 and np.signbit(s[1]), (s, c)
    assert np.isnan(s[2:]).all() and np.isnan(c[2:]).all(), (s, c)


def test_derivatives_to_the_third_order():
    x = jnp.asarray(np.random.default_rng(3).uniform(-7.0, 7.0, 64))
    d = jax.vmap(jax.grad(trig.sin))
    dd = jax.vmap(jax.grad(jax.grad(trig.cos)))
    ddd = jax.vmap(jax.grad(jax.grad(jax.grad(trig.sin))))
    np.testing.assert_allclose(d(x), np.cos(x), rtol=0, atol=1e-15)
    np.testing.assert_allclose(dd(x), -np.cos(x), rtol=0, atol=1e-15)
    np.testing.assert_allclose(ddd(x), -np.cos(x), rtol=0, atol=1e-15)


def test_the_jax_ops_use_them():
    ops = jax_ops()
    assert ops.sin is trig.sin and ops.cos is trig.cos


def test_the_arithmetic_count_takes_them_as_one_transcendental_each():
    # vhmpc_jax.flops counts the bench's arithmetic per episode: the same with these
    # functions as with jnp's, not the ~40 operations each is made of
    x = jnp.ones((7, 3))

    def model(sin, cos):
        return lambda a: jax.vmap(jax.grad(lambda b: jnp.sum(sin(b) * cos(2.0 * b))))(a)

    assert flops.count(model(trig.sin, trig.cos), x) == flops.count(model(jnp.sin, jnp.cos), x) > 0
