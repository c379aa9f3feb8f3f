"""Unicycle kinematics and the classic RK4 integrator.

Notation
--------
x : state (3,) = [px, py, theta] in m, m, rad
u : control (2,) = [v, omega] in m/s, rad/s
dt : integration step in s

Every function takes an :class:`~vhmpc_jax.ops.Ops` so the same code builds CasADi
expressions for IPOPT and evaluates NumPy (or JAX) arrays for the plant.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np

from vhmpc_jax.ops import NUMPY, Ops

Dynamics = Callable[[Ops, Any, Any], Any]


def unicycle(ops: Ops, x: Any, u: Any) -> Any:
    """Time derivative of the state, (3,): [v cos θ, v sin θ, ω]."""
    return ops.stack([u[0] * ops.cos(x[2]), u[0] * ops.sin(x[2]), u[1]])


def rk4_step(ops: Ops, x: Any, u: Any, dt: Any, f: Dynamics = unicycle) -> Any:
    """One classic Runge-Kutta step of ``x' = f(x, u)`` over ``dt`` with ``u`` held."""
    k1 = f(ops, x, u)
    k2 = f(ops, x + (dt / 2) * k1, u)
    k3 = f(ops, x + (dt / 2) * k2, u)
    k4 = f(ops, x + dt * k3, u)
    return x + (dt / 6) * (k1 + 2 * k2 + 2 * k3 + k4)


def unicycle_rk4_step(ops: Ops, x: Any, u: Any, dt: Any) -> Any:
    """The model's step: :func:`rk4_step` of :func:`unicycle`, written out.

    Under the held control θ' = ω is constant, so RK4's four stages see the headings θ,
    b = θ + ωΔt/2 (the second and the third alike) and c = θ + ωΔt, and the step is
    px + (Δt/6)·v·(cos θ + 4 cos b + cos c), py + (Δt/6)·v·(sin θ + 4 sin b + sin c),
    θ + ωΔt: the same map as the classic step (tests/test_dynamics.py: equal to rounding
    on drawn states and controls), with two of its eight sines and cosines fewer and, what
    the JAX solver's derivatives gain from, none of its intermediate stage states. Every
    solver, plant and simulated robot of the project steps with this function
    (docs/method.md, "RK4, written out")."""
    th, v, w = x[2], u[0], u[1]
    b = th + (dt / 2) * w
    c = th + dt * w
    k = (dt / 6) * v
    return ops.stack(
        [
            x[0] + k * (ops.cos(th) + 4 * ops.cos(b) + ops.cos(c)),
            x[1] + k * (ops.sin(th) + 4 * ops.sin(b) + ops.sin(c)),
            c,
        ]
    )


def integrate(x: np.ndarray, u: np.ndarray, duration: float, max_step: float) -> np.ndarray:
    """Plant: hold ``u`` for ``duration`` seconds, in RK4 steps no longer than ``max_step``.

    Returns the state (3,) after ``duration``. In the fixed plant mode ``duration`` equals
    the MPC period, so the plant and the prediction model agree exactly.
    """
    x = np.asarray(x, dtype=float)
    u = np.asarray(u, dtype=float)
    if duration <= 0.0:
        return x.copy()
    steps = max(1, int(np.ceil(duration / max_step - 1e-9)))
    dt = duration / steps
    for _ in range(steps):
        x = unicycle_rk4_step(NUMPY, x, u, dt)
    return x


def unicycle_exact(x: np.ndarray, u: np.ndarray, t: float) -> np.ndarray:
    """Closed-form unicycle motion under constant (v, ω) for ``t`` seconds (tests, checks)."""
    px, py, th = (float(c) for c in x)
    v, w = (float(c) for c in u)
    # v/ω·(sin(θ + ωt) − sin θ) = v·t·cos(θ + ωt/2)·sinc(ωt/2), and likewise for y: the
    # same arc without the cancellation that v/ω·(…) suffers for small ω (hypothesis found
    # ω = 1e-12 off by 4e-5 m).
    half = 0.5 * w * t
    chord = v * t * np.sinc(half / np.pi)  # np.sinc(x) = sin(πx)/(πx)
    return np.array([px + chord * np.cos(th + half), py + chord * np.sin(th + half), th + w * t])
