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

import math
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


def expanded_horizon(rule: HorizonRule, size: float, n_max: int) -> int:
    """min(ceil(largeHorizon · size), N_max) for an obstacle of ``size`` m."""
    return min(int(math.ceil(rule.large_per_size * size - _CEIL_SLACK)), n_max)


def select_horizon(
    rule: HorizonRule,
    dist: Sequence[float],
    prev_dist: Sequence[float] | None,
    sizes: Sequence[float],
    n_min: int,
    n_max: int,
) -> int:
    """Algorithm 1: the horizon for this step.

    ``dist`` and ``prev_dist`` are the robot centre's distances to each obstacle now and
    at the previous control step (``None`` at the first step: nothing is approaching).
    """
    if prev_dist is None:
        return n_min
    chosen: int | None = None
    for d, d_prev, s in zip(dist, prev_dist, sizes, strict=True):
        if d <= rule.k * s and d < d_prev:
            n_j = max(n_min, expanded_horizon(rule, s, n_max))
            if rule.multi_obstacle == "last" or chosen is None:
                chosen = n_j
            else:
                chosen = max(chosen, n_j)
    return n_min if chosen is None else chosen


def shift(plan: Plan, steps: int = 1) -> Plan:
    """Advance a plan by ``steps`` periods, repeating its last state and control."""
    if steps <= 0:
        return Plan(plan.X.copy(), plan.U.copy())
    steps = min(steps, plan.horizon)
    X = np.concatenate([plan.X[steps:], np.repeat(plan.X[-1:], steps, axis=0)])
    U = np.concatenate([plan.U[steps:], np.repeat(plan.U[-1:], steps, axis=0)])
    return Plan(X, U)


def resize(plan: Plan, n: int) -> Plan:
    """Fit a plan to horizon ``n``: shorter keeps the front, longer pads with the last element."""
    m = plan.horizon
    if n <= m:
        return Plan(plan.X[: n + 1].copy(), plan.U[:n].copy())
    pad = n - m
    X = np.concatenate([plan.X, np.repeat(plan.X[-1:], pad, axis=0)])
    U = np.concatenate([plan.U, np.repeat(plan.U[-1:], pad, axis=0)])
    return Plan(X, U)


def cold_start(x0: np.ndarray, n: int) -> Plan:
    """The released code's cold start: zero controls and the state repeated."""
    x0 = np.asarray(x0, dtype=float)
    return Plan(np.repeat(x0[None, :], n + 1, axis=0), np.zeros((n, 2)))


def warm_start(prev: Plan | None, x0: np.ndarray, n: int, steps: int) -> Plan:
    """Initial guess for this step: the previous plan shifted, resized to ``n``, with X_0 = x0."""
    if prev is None:
        return cold_start(x0, n)
    guess = resize(shift(prev, steps), n)
    guess.X[0] = x0
    return guess
