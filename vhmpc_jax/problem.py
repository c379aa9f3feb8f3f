"""The MPC problem, written once for every solver.

Notation
--------
x_k : predicted state (3,) = [px, py, θ] in m, m, rad, k = 0..N (x_0 = measured state)
u_k : control (2,) = [v, ω] in m/s, rad/s, k = 0..N-1
g   : goal pose (3,); the state reference is the goal, the control reference is 0
Q (3,), R (2,), P (3,) : diagonals of the stage, control and terminal weights
r   : robot (safety) radius in m
c_j(x) = sd_j(px, py) − r : clearance of the robot disc from obstacle j in m

Problem (multiple shooting, as in the paper)::

    min  Σ_{k<N} (x_k−g)ᵀQ(x_k−g) + u_kᵀR u_k + (x_N−g)ᵀP(x_N−g)
    s.t. x_{k+1} = RK4(x_k, u_k, T),  x_0 = measured state,  u_min ≤ u_k ≤ u_max,
         plain:  c_j(x_{k+1}) ≥ 0                          k = 0..N−1, every j
         CBF:    c_j(x_{k+1}) ≥ (1 − γ) c_j(x_k)            k = 0..N−1, every j

The obstacle function is the exact signed Euclidean clearance (negative inside, so its
gradient pushes out everywhere) for both boxes and circles, and the CBF uses the same
function as h; see ``docs/method.md`` for how that differs from the released code.
All functions take an :class:`~vhmpc_jax.ops.Ops`, so IPOPT (CasADi symbols) and the JAX
solver evaluate exactly these expressions.
"""

from __future__ import annotations

import enum
from typing import Any

from vhmpc_jax.obstacles import Kind, signed_distance
from vhmpc_jax.ops import Ops


class SolveStatus(enum.IntEnum):
    """Outcome of one MPC step, recorded for every solve by every solver."""

    SOLVED = 0  # converged from the warm start
    COLD_RESTART = 1  # warm start failed, converged from a cold start
    FALLBACK = 2  # both failed: the shifted previous plan was applied
    STALL_RESTART = 3  # converged to u = 0 far from the goal; re-solved from the goal guess


def stage_cost(ops: Ops, x: Any, u: Any, goal: Any, q: Any, r: Any) -> Any:
    """(x−g)ᵀ diag(q) (x−g) + uᵀ diag(r) u, a scalar."""
    dx = [x[i] - goal[i] for i in range(3)]
    return (
        q[0] * dx[0] * dx[0]
        + q[1] * dx[1] * dx[1]
        + q[2] * dx[2] * dx[2]
        + r[0] * u[0] * u[0]
        + r[1] * u[1] * u[1]
    )


def terminal_cost(ops: Ops, x: Any, goal: Any, p: Any) -> Any:
    """(x_N−g)ᵀ diag(p) (x_N−g), a scalar."""
    dx = [x[i] - goal[i] for i in range(3)]
    return p[0] * dx[0] * dx[0] + p[1] * dx[1] * dx[1] + p[2] * dx[2] * dx[2]


def clearance(ops: Ops, kind: Kind, params: Any, x: Any, robot_radius: Any) -> Any:
    """c(x) = sd(px, py) − r: distance from the robot disc to the obstacle, in m."""
    return signed_distance(ops, kind, params, x[0], x[1]) - robot_radius


def obstacle_constraint(
    ops: Ops,
    kind: Kind,
    params: Any,
    x_prev: Any,
    x_next: Any,
    robot_radius: Any,
    cbf_gamma: Any | None,
) -> Any:
    """The stage constraint value, feasible when ≥ 0.

    ``cbf_gamma=None`` gives the plain constraint c(x_{k+1}) ≥ 0; a number γ gives the
    discrete CBF c(x_{k+1}) − (1 − γ) c(x_k) ≥ 0 (γ = 1 is the plain constraint).
    """
    c_next = clearance(ops, kind, params, x_next, robot_radius)
    if cbf_gamma is None:
        return c_next
    c_prev = clearance(ops, kind, params, x_prev, robot_radius)
    return c_next - (1.0 - cbf_gamma) * c_prev


def goal_error(x: Any, goal: Any) -> Any:
    """‖x − g‖ over the full state (θ included), the paper's termination measure."""
    s = 0.0
    for i in range(3):
        s = s + (x[i] - goal[i]) ** 2
    return s**0.5
