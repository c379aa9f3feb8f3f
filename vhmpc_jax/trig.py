"""Sine and cosine of float64 arrays in arithmetic XLA can vectorise (the JAX parts' ``Ops``).

XLA's CPU backend evaluates ``jnp.sin`` and ``jnp.cos`` of float64 one element at a time
through the C library (15-18 ns an element on the development machine, against about
1 ns for ``jnp.exp``, which it lowers to a vectorised polynomial, and for these:
``python -m experiments.trig_speed``). The RK4 step of every rollout takes six of them,
and the batched solver's line search alone rolls out five trial plans per iteration, so
kernels evaluating them took about a quarter of a traced pass of 64 lanes (docs/jax.md).
Here they are the classic fdlibm construction written in ``jax.numpy``: the argument reduced by
multiples of π/2 in three parts (Cody and Waite), then fdlibm's minimax polynomials for
sin and cos on [−π/4, π/4] and the quadrant's signs and swap. The sine and the cosine of
one argument share the reduction and both polynomials (:func:`sincos`; XLA merges the two
where ``sin`` and ``cos`` of one array are both taken, as the model does).

Accuracy (tests/test_trig.py, on drawn arguments): within 2 units in the last place of
NumPy's values for |x| ≤ 2^20 · π/2 (about 1.6e6 rad; there every product k·(π/2)'s
first part is exact); beyond, the reduction's error grows like |x| · 2^-53 (the
argument's own rounding, so the value is as well defined as the input allows). NaN and
±inf give NaN, as in the C library. The derivatives are the usual ones (d sin = cos,
d cos = −sin), to every order.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

# π/2 in three parts of 33 significant bits each (fdlibm's pio2_1, pio2_2, pio2_3): k · part
# is exact for |k| < 2^20
_PIO2_1 = 1.57079632673412561417e00
_PIO2_2 = 6.07710050630396597660e-11
_PIO2_3 = 2.02226624871116645580e-21
_INV_PIO2 = 6.36619772367581382433e-01
# fdlibm's __kernel_sin and __kernel_cos on [−π/4, π/4]
_S = (
    -1.66666666666666324348e-01,
    8.33333333332248946124e-03,
    -1.98412698298579493134e-04,
    2.75573137070700676789e-06,
    -2.50507602534068634195e-08,
    1.58969099521155010221e-10,
)
_C = (
    4.16666666666666019037e-02,
    -1.38888888888741095749e-03,
    2.48015872894767294178e-05,
    -2.75573143513906633035e-07,
    2.08757232129817482790e-09,
    -1.13596475577881948265e-11,
)


def _horner(coefficients, z):
    out = coefficients[-1]
    for c in coefficients[-2::-1]:
        out = c + z * out
    return out


def sincos(x):
    """(sin x, cos x) of a float array, elementwise."""
    x = jnp.asarray(x)
    k = jnp.round(x * _INV_PIO2)
    r = ((x - k * _PIO2_1) - k * _PIO2_2) - k * _PIO2_3
    z = r * r
    s = r + r * z * _horner(_S, z)
    c = 1.0 - 0.5 * z + z * z * _horner(_C, z)
    q = k - 4.0 * jnp.floor(k * 0.25)  # k mod 4, in 0..3 (NaN stays NaN)
    odd = (q == 1.0) | (q == 3.0)
    sv = jnp.where(odd, c, s)
    cv = jnp.where(odd, s, c)
    sin = jnp.where(q >= 2.0, -sv, sv)
    sin = jnp.where(x == 0.0, x, sin)  # the reduction turns −0 into +0: sin(−0) = −0
    cos = jnp.where((q == 1.0) | (q == 2.0), -cv, cv)
    return sin, cos


# Each a call of its own in a jaxpr, by these names, so that vhmpc_jax.flops counts it as
# one transcendental per element, as it counts jnp.sin (not the ~40 operations it takes)
@jax.jit
def sine_values(x):
    return sincos(x)[0]


@jax.jit
def cosine_values(x):
    return sincos(x)[1]


CALLS = ("sine_values", "cosine_values")


@jax.custom_jvp
def sin(x):
    """sin x, elementwise (see the module's notes)."""
    return sine_values(x)


@jax.custom_jvp
def cos(x):
    """cos x, elementwise (see the module's notes)."""
    return cosine_values(x)


sin.defjvp(lambda primals, tangents: (sin(primals[0]), cos(primals[0]) * tangents[0]))
cos.defjvp(lambda primals, tangents: (cos(primals[0]), -sin(primals[0]) * tangents[0]))
