"""Algorithm 1 (the variable horizon) and the warm start across horizon changes.

Notation
--------
d_j      : distance from the robot centre to obstacle j's boundary (signed), m
d_j^prev : the same at the previous control step (None at the first step)
s_j      : size(obs_j), the box diagonal or circle diameter, m
k, L     : Algorithm 1's k and largeHorizon, per metre of size (HorizonRule.k, .large_per_size)
N        : the horizon, an integer in [N_min, N_max]
Plan     : X (N+1, 3) predicted states and U (N, 2) controls

Algorithm 1, as in the authors' released code: obstacle j triggers when
``d_j ≤ k·s_j`` and the robot is approaching it (``d_j < d_j^prev``); it asks for
``N_j = min(ceil(L·s_j), N_max)``. With several triggered obstacles the largest N_j wins
(``multi_obstacle = "max"``) or, as in the released code, the last one in file order
(``"last"``). Nothing triggered: N = N_min.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import NamedTuple

import numpy as np

from vhmpc_jax.config import HorizonRule

# ceil() of a product that is an integer in exact arithmetic (16/√2·√2) must not round up
# to the next integer because of floating point.
_CEIL_SLACK = 1e-9


class Plan(NamedTuple):
    """A predicted trajectory: X (N+1, 3) states and U (N, 2) controls."""

    X: np.ndarray
    U: np.ndarray

    @property
    def horizon(self) -> int:
        return int(self.U.shape[0])


def expanded_horizons(xp, large_per_size, sizes, n_min, n_max):
    """Horizon each obstacle asks for: clip(ceil(largeHorizon · size), N_min, N_max).

    ``xp`` is ``numpy`` or ``jax.numpy``; ``large_per_size`` may be a traced value.
    """
    return xp.clip(xp.ceil(large_per_size * sizes - _CEIL_SLACK), n_min, n_max).astype(xp.int32)


def expanded_horizon(rule: HorizonRule, size: float, n_max: int, n_min: int = 1) -> int:
    """min(ceil(largeHorizon · size), N_max) for one obstacle of ``size`` m (at least ``n_min``)."""
    return int(expanded_horizons(np, rule.large_per_size, np.asarray(size), n_min, n_max))


def algorithm1(xp, dist, prev_dist, sizes, valid, k, large_per_size, n_min, n_max, last=False):
    """Algorithm 1 on arrays (one definition for NumPy and JAX): the horizon for this step.

    ``dist``, ``prev_dist``, ``sizes`` and ``valid`` have one entry per obstacle slot
    (``valid`` False for padding) along their last axis; leading axes (broadcast, with
    ``k`` and ``large_per_size`` of shape (..., 1)) are independent problems. At the
    first step pass ``prev_dist = -inf``: nothing is approaching. ``k`` and
    ``large_per_size`` may be traced; ``last`` (static) picks the released code's rule
    (last triggered obstacle wins) instead of the largest horizon.
    """
    if dist.shape[-1] == 0:
        return xp.full(dist.shape[:-1], n_min, dtype=xp.int32)
    triggered = valid & (dist <= k * sizes) & (dist < prev_dist)
    n_j = xp.broadcast_to(expanded_horizons(xp, large_per_size, sizes, n_min, n_max), triggered.shape)
    if last:
        idx = xp.max(xp.where(triggered, xp.arange(dist.shape[-1]), -1), axis=-1)
        chosen = xp.take_along_axis(n_j, xp.maximum(idx, 0)[..., None], axis=-1)[..., 0]
    else:
        chosen = xp.max(xp.where(triggered, n_j, n_min), axis=-1)
    return xp.where(xp.any(triggered, axis=-1), chosen, n_min).astype(xp.int32)


def select_horizon(
    rule: HorizonRule,
    dist: Sequence[float],
    prev_dist: Sequence[float] | None,
    sizes: Sequence[float],
    n_min: int,
    n_max: int,
) -> int:
    """Algorithm 1 for the reference loop: the horizon for this step, a Python int.

    ``dist`` and ``prev_dist`` are the robot centre's distances to each obstacle now and
    at the previous control step (``None`` at the first step: nothing is approaching).
    """
    dist = np.asarray(dist, dtype=float)
    prev = np.full_like(dist, -np.inf) if prev_dist is None else np.asarray(prev_dist, dtype=float)
    n = algorithm1(
        np,
        dist,
        prev,
        np.asarray(sizes, dtype=float),
        np.ones(dist.shape, bool),
        rule.k,
        rule.large_per_size,
        n_min,
        n_max,
        last=rule.multi_obstacle == "last",
    )
    return int(n)


def carry_over_indices(xp, m, n_out, steps):
    """Gather indices of :func:`carry_over`: states (n_out + 1,) and stages (n_out,).

    Stage-indexed data other than controls (e.g. the JAX solver's multipliers) is carried
    over with the stage indices, the same way.
    """
    ix = xp.minimum(xp.arange(n_out + 1) + steps, m)
    iu = xp.minimum(xp.arange(n_out) + steps, m - 1)
    return ix, iu


def carry_over(xp, X, U, m, n_out, steps):
    """The previous plan (valid up to horizon ``m``) shifted by ``steps`` and fitted to ``n_out``.

    Entry i of the result is U[min(i + steps, m − 1)] and X[min(i + steps, m)]: shifting
    repeats the last element, a shorter horizon keeps the front, a longer one pads with
    the last element, exactly the paper's rule. One definition for NumPy (the reference,
    arrays of length ``n_out``) and JAX (padded arrays, ``n_out = N_max``, ``m`` traced).
    """
    ix, iu = carry_over_indices(xp, m, n_out, steps)
    return X[ix], U[iu]


def shift(plan: Plan, steps: int = 1) -> Plan:
    """Advance a plan by ``steps`` periods, repeating its last state and control."""
    return Plan(*carry_over(np, plan.X, plan.U, plan.horizon, plan.horizon, max(steps, 0)))


def resize(plan: Plan, n: int) -> Plan:
    """Fit a plan to horizon ``n``: shorter keeps the front, longer pads with the last element."""
    return Plan(*carry_over(np, plan.X, plan.U, plan.horizon, n, 0))


def cold_start(x0: np.ndarray, n: int) -> Plan:
    """The released code's cold start: zero controls and the state repeated."""
    x0 = np.asarray(x0, dtype=float)
    return Plan(np.repeat(x0[None, :], n + 1, axis=0), np.zeros((n, 2)))


def warm_start(prev: Plan | None, x0: np.ndarray, n: int, steps: int) -> Plan:
    """Initial guess for this step: the previous plan shifted, resized to ``n``, with X_0 = x0."""
    if prev is None:
        return cold_start(x0, n)
    X, U = carry_over(np, prev.X, prev.U, prev.horizon, n, max(steps, 0))
    X[0] = x0
    return Plan(X, U)
