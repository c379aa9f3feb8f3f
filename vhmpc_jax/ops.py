"""Array namespaces the shared problem definition is written against.

The cost, the RK4 step and the signed distances in :mod:`vhmpc_jax.problem`,
:mod:`vhmpc_jax.dynamics` and :mod:`vhmpc_jax.obstacles` use only arithmetic and the few
elementwise functions below, so one definition serves CasADi symbols (the IPOPT
reference), NumPy arrays (metrics, plant simulation) and, later, ``jax.numpy`` (the
batched solver). That is how both solvers are held to the *same* problem.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np


@dataclass(frozen=True)
class Ops:
    """Elementwise functions of one array library.

    ``stack(items)`` builds a vector from scalars (or a leading axis from arrays of
    equal shape).
    """

    name: str
    sqrt: Callable[[Any], Any]
    sin: Callable[[Any], Any]
    cos: Callable[[Any], Any]
    abs: Callable[[Any], Any]
    maximum: Callable[[Any, Any], Any]
    minimum: Callable[[Any, Any], Any]
    stack: Callable[[list], Any]
    where: Callable[[Any, Any, Any], Any]


NUMPY = Ops(
    name="numpy",
    sqrt=np.sqrt,
    sin=np.sin,
    cos=np.cos,
    abs=np.abs,
    maximum=np.maximum,
    minimum=np.minimum,
    stack=lambda items: np.stack(items),
    where=np.where,
)


def casadi_ops() -> Ops:
    """Ops over CasADi SX/MX symbols (imported lazily: the core does not need CasADi)."""
    import casadi as ca

    return Ops(
        name="casadi",
        sqrt=ca.sqrt,
        sin=ca.sin,
        cos=ca.cos,
        abs=ca.fabs,
        maximum=ca.fmax,
        minimum=ca.fmin,
        stack=lambda items: ca.vertcat(*items),
        where=ca.if_else,
    )


def jax_ops() -> Ops:
    """Ops over ``jax.numpy`` arrays (imported lazily), with the vectorisable sine and
    cosine of :mod:`vhmpc_jax.trig` (XLA's CPU backend calls the C library's per element)."""
    import jax.numpy as jnp

    from vhmpc_jax import trig

    return Ops(
        name="jax",
        sqrt=jnp.sqrt,
        sin=trig.sin,
        cos=trig.cos,
        abs=jnp.abs,
        maximum=jnp.maximum,
        minimum=jnp.minimum,
        stack=lambda items: jnp.stack(items),
        where=jnp.where,
    )
