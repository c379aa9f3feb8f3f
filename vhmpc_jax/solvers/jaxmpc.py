"""Batched MPC in JAX: a primal-dual interior-point method on the single-shooting problem.

Notation
--------
N      : N_max, the static padded horizon; n (traced) is the horizon in use, n ≤ N
x_k    : state (3,), k = 0..N;  u_k : control (2,), k = 0..N−1;  u = vec(U) (2N,)
m_k    : stage mask, k < n; stages k ≥ n carry no cost and no constraint
t_k    : terminal mask, k == n (the terminal cost sits on x_n)
τ      : the relaxed horizon's temperature (Options.temperature; 0, the default, is the
         paper's integer horizon). For τ > 0 the horizon ν is a real number and
         m_k = σ((ν − k − ½)/τ), t_k = m_{k−1} − m_k (m_{−1} = 1, m_N = 0); stage k's
         constraint rows are m_k·c + (1 − m_k)·ρ (ρ = Options.relax). As τ → 0 these
         tend to the hard masks of n = round(ν).
C      : obstacle capacity (static); ``valid`` (C,) masks the padding slots
c_jk   : obstacle_constraint of :mod:`vhmpc_jax.problem` at stage k for obstacle j, a
         function of (x_k, u_k) since x_{k+1} = RK4(x_k, u_k); feasible when ≥ 0
s, z   : slacks and duals of the inequalities g(u) = [c (N·C), u − u_min, u_max − u] ≥ 0
μ      : barrier parameter

The problem is the reference's, written once in :mod:`vhmpc_jax.problem`; the decision
variables are the controls, the states follow by the RK4 rollout, so the dynamics hold
exactly. The method is IPOPT's (a log barrier on slacked inequalities, Newton steps on
the perturbed KKT conditions with the Lagrangian's exact Hessian, inertia correction,
fraction-to-the-boundary, μ driven to ~0), condensed onto the 2N controls. Iteration
counts are static; horizon, obstacles, weights and γ are traced, so one compilation
serves every horizon, every obstacle layout up to the capacity, plain and CBF constraints.

Why this method: during development an augmented Lagrangian around box-DDP and one around
projected Newton both reached IPOPT's optimum on easy problems, but near the training
box's corner, from the shifted warm start whose padded tail enters the obstacle, they
stalled infeasible or in zig-zag local minima. The interior-point method follows IPOPT's
path from the same start; ``python -m vhmpc_jax.fidelity`` measures how closely.

Everything here is for one problem; batching is ``jax.vmap`` at the edge.
"""

from __future__ import annotations

import contextlib
import dataclasses
import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from vhmpc_jax import problem
from vhmpc_jax.dynamics import unicycle_rk4_step
from vhmpc_jax.ops import jax_ops

# Agreement with IPOPT to its tolerance needs float64 (the terminal weight 1000 against
# metre-scale errors loses float32's digits); the JAX parts of the project run in x64.
jax.config.update("jax_enable_x64", True)

OPS = jax_ops()


def _materialized(v):
    """v, computed once into a buffer of its own: a reduction is never fused into its
    consumers, so XLA cannot recompute v inside them (it does so for every output element
    of a fused stage Hessian, each sin/cos 25 times); v + 0 = v."""
    return jnp.sum(jnp.stack([v, jnp.zeros_like(v)]), axis=0)


@jax.custom_jvp
def _sin(a):
    return _materialized(OPS.sin(a))


@jax.custom_jvp
def _cos(a):
    return _materialized(OPS.cos(a))


_sin.defjvp(lambda primals, tangents: (_sin(primals[0]), _cos(primals[0]) * tangents[0]))
_cos.defjvp(lambda primals, tangents: (_cos(primals[0]), -_sin(primals[0]) * tangents[0]))
# The same functions for the stage model's derivatives (every order of them materialized)
DERIV_OPS = dataclasses.replace(OPS, sin=_sin, cos=_cos)
FEASIBLE_TOL = 1e-4  # m, the constraint violation a feasible solution may keep (IPOPT's default)
BOX_TOL = 1e-9  # how far outside its box a feasible solution's control may lie


class Weights(NamedTuple):
    """Robot and cost parameters as arrays (traced)."""

    q: jax.Array  # (3,)
    r: jax.Array  # (2,)
    p: jax.Array  # (3,)
    u_min: jax.Array  # (2,)
    u_max: jax.Array  # (2,)
    period: jax.Array  # ()
    radius: jax.Array  # ()
    gamma: jax.Array  # () CBF γ; 1.0 gives the plain constraint


@functools.partial(
    jax.tree_util.register_dataclass, data_fields=["codes", "params", "valid"], meta_fields=["kind", "plain"]
)
@dataclasses.dataclass(frozen=True)
class Obstacles:
    """Obstacles padded to a static capacity C (see :func:`vhmpc_jax.obstacles.pack`).

    ``kind`` is static: None evaluates every slot as the kind its (traced) code names,
    which computes both distances and selects one; ``"box"`` or ``"circle"`` evaluates
    every slot as that kind and ignores the codes, for obstacle sets of one kind
    (:func:`vhmpc_jax.obstacles.one_kind`; the runners check the codes against it).
    ``plain`` is static too: True gives every slot the plain constraint c(x_{k+1}) ≥ 0
    whatever ``Weights.gamma`` is (the CBF term's clearance at x_k left out), for
    problems without CBF (γ = 1, where that term is 0).
    """

    codes: jax.Array  # (C,) int32
    params: jax.Array  # (C, 4)
    valid: jax.Array  # (C,) bool
    kind: str | None = None
    plain: bool = False

    def slot_kind(self, code):
        """What the obstacle functions get as a slot's kind: the static kind, else its code."""
        return code if self.kind is None else self.kind


class Solution(NamedTuple):
    X: jax.Array  # (N+1, 3)
    U: jax.Array  # (N, 2)
    lam: jax.Array  # (N, C) multipliers, to warm-start the next solve
    cost: jax.Array  # () the MPC objective (without penalty terms)
    violation: jax.Array  # () largest constraint violation over active stages, m
    ok: jax.Array  # () bool: a finite solution (the loop falls back to its guess otherwise)
    # () bool: ok, obstacle/CBF rows of the active stages violated by at most FEASIBLE_TOL
    # (IPOPT's constr_viol_tol) and every control inside its box (a stalled solve may
    # leave either); the loop records it per step
    feasible: jax.Array | bool = True
    # max |Δu| of a Newton step at the solution (Options.differentiable only, else 0): the
    # derivatives are those of a solution only where it is small; above diff_tol they are 0
    residual: jax.Array | float = 0.0
    iterations: jax.Array | int = 0  # () interior-point iterations taken (Options.iters when "fixed")
    # (N, 4) the input box's multipliers [lower v, lower ω, upper v, upper ω] per stage, to
    # warm-start the next solve's (see solve's ``zb0``)
    lam_box: jax.Array | float = 0.0


def step(w: Weights, x, u, ops=None):
    """x_{k+1} = RK4(x, u) over the period (``ops``: :data:`OPS` by default, :data:`DERIV_OPS`
    where it is differentiated)."""
    return unicycle_rk4_step(ops or OPS, x, u, w.period)


# A few functions that the pool's program calls at many sites are jitted where they are
# defined (``_traced_once``). A jit inside a jit is inlined by XLA, so the compiled program
# is the same (at batch 50 its results were equal to the bit); what changes is that JAX
# traces each of these once per argument shapes instead of once per call site (the
# riccati recursion alone has some 28 sites in a pool's program: the inertia search's
# trial shifts at each width). That cuts the pool's tracing by about two fifths
# (docs/speed.md, "Tracing once"; ``python -m experiments.compile_parts``).
_TRACED_ONCE: dict[str, tuple[str, ...]] = {}  # name → its static arguments


def _traced_once(*static):
    def wrap(fn):
        _TRACED_ONCE[fn.__name__] = static
        return jax.jit(fn, static_argnames=static)

    return wrap


@contextlib.contextmanager
def fresh_traces():
    """Within: each ``_traced_once`` function is a new jit of a new function object that
    calls the same code, so that what is traced here is traced anew. For the experiments
    that patch what these functions call (``_mm``, ``OPS``): JAX caches a trace by the
    Python function (a second ``jax.jit`` of the same function shares it) and does not
    see such a patch, so it would hand the patched trace to the code outside, or the
    unpatched one inside. The jits outside are left as they were."""
    here = globals()
    saved = {name: here[name] for name in _TRACED_ONCE}
    for name, static in _TRACED_ONCE.items():
        fn = saved[name].__wrapped__
        here[name] = jax.jit(functools.wraps(fn)(lambda *a, fn=fn, **k: fn(*a, **k)), static_argnames=static)
    try:
        yield
    finally:
        here.update(saved)


@_traced_once()
def rollout(w: Weights, x0, U):
    """States (N+1, 3) of the RK4 rollout of controls U (N, 2) from x0."""

    def body(x, u):
        x1 = step(w, x, u)
        return x1, x1

    _, xs = jax.lax.scan(body, x0, U)
    return jnp.concatenate([x0[None], xs])


def stage_constraints(w: Weights, obs: Obstacles, x, x1):
    """c_j for every obstacle slot (C,): the problem's constraint between x_k = x and
    x_{k+1} = x1 = RK4(x_k, u_k) (the rollout's next state)."""

    def one(code, params):
        gamma = None if obs.plain else w.gamma
        return problem.obstacle_constraint(OPS, obs.slot_kind(code), params, x, x1, w.radius, gamma)

    return jax.vmap(one)(obs.codes, obs.params)


def masks(n, n_max: int, temperature: float = 0.0):
    """Stage mask m (N,) and terminal mask t (N+1,): booleans (τ = 0) or weights (τ > 0)."""
    if temperature == 0.0:
        k = jnp.arange(n_max)
        return (k < n), (jnp.arange(n_max + 1) == n)
    m = jax.nn.sigmoid((n - jnp.arange(n_max) - 0.5) / temperature)
    t = jnp.concatenate([jnp.ones(1, m.dtype), m]) - jnp.concatenate([m, jnp.zeros(1, m.dtype)])
    return m, t


def activity(m, valid):
    """Which constraint slots (N, C) are in the problem: active stages' valid slots (hard
    masks) or every valid slot (relaxed masks, which relax the constraint instead)."""
    if m.dtype == jnp.bool_:
        return m[:, None] & valid[None, :]
    return jnp.broadcast_to(valid[None, :], (m.shape[0], valid.shape[0]))


@_traced_once("temperature")
def objective(w: Weights, X, U, goal, n, temperature: float = 0.0):
    """The MPC cost of :mod:`vhmpc_jax.problem` over the first n stages, terminal on x_n."""
    m, t = masks(n, U.shape[0], temperature)
    stage = jax.vmap(lambda x, u: problem.stage_cost(OPS, x, u, goal, w.q, w.r))(X[:-1], U)
    term = jax.vmap(lambda x: problem.terminal_cost(OPS, x, goal, w.p))(X)
    return jnp.sum(_weigh(m, stage)) + jnp.sum(_weigh(t, term))


def _weigh(mask, v):
    """v under a mask: selected (boolean masks, so padded stages' values never leak) or
    weighted (relaxed masks)."""
    return jnp.where(mask, v, 0.0) if mask.dtype == jnp.bool_ else mask * v


@_traced_once("temperature", "relax")
def constraint_values(w: Weights, obs: Obstacles, X, U, n, temperature: float = 0.0, relax: float = 1.0):
    """Constraint values (N, C) and their activity mask (stage < n and slot valid)."""
    c = jax.vmap(lambda x, x1: stage_constraints(w, obs, x, x1))(X[:-1], X[1:])
    m, _ = masks(n, U.shape[0], temperature)
    return _relaxed(c, m, relax), activity(m, obs.valid)


def _relaxed(c, m, relax):
    """Stage k's constraint rows m_k·c + (1 − m_k)·ρ: the constraint at m_k = 1, the hard
    path's inactive row (the constant 1 at ρ = 1, no Jacobian) at m_k = 0. The feasible
    set is c ≥ −ρ(1 − m_k)/m_k. (An additive relaxation with that offset would describe
    the same set, but its rows keep their Jacobian and values of order ρ/m_k, which
    steer the interior-point path and swamp the merit's precision: the iterates would
    not tend to the hard problem's as τ → 0.)"""
    if m.dtype == jnp.bool_:
        return c
    return m[:, None] * c + (relax * (1.0 - m))[:, None]


class StageModel(NamedTuple):
    """The problem's local model at one control sequence, stage by stage (y_k = (x_k, u_k))."""

    f: jax.Array  # () the objective
    c: jax.Array  # (N, C) constraint values, inactive slots set to 1 (always satisfied)
    Cy: jax.Array  # (N, C, 5) their derivatives in y_k, inactive slots 0
    A: jax.Array  # (N, 3, 3) ∂RK4/∂x
    B: jax.Array  # (N, 3, 2) ∂RK4/∂u
    gy: jax.Array  # (N, 5) ∂f/∂y_k (stage cost, and the terminal cost where it sits at k < N)
    H: jax.Array  # (N, 5, 5) ∇² of the Lagrangian's stage term, dynamics curvature included
    gN: jax.Array  # (3,) ∂f/∂x_N (terminal cost at n = N)
    HN: jax.Array  # (3, 3) its Hessian
    gl: jax.Array  # (N, 2) ∂(f − zᵀc)/∂u_k through the rollout: the condensed ∇f − Jᵀz


def stage_model(
    w: Weights, obs: Obstacles, x0, goal, n, U, z, temperature: float = 0.0, relax: float = 1.0
) -> StageModel:
    """First and second derivatives of the single-shooting problem, stage by stage.

    The multipliers z (N, C) enter the Lagrangian f − zᵀc. Differentiating through the
    whole rollout (``jax.jacfwd``/``jax.hessian`` of f and c) would cost one rollout per
    control; the stage structure gives the same numbers from per-stage derivatives of
    y_k = (x_k, u_k) ↦ (RK4, c_k, ℓ_k), each with 5 inputs. The adjoint
    p_N = t_N ∇φ(x_N), p_k = ∂_x(m_k ℓ_k − z_k·c_k) + t_k ∇φ(x_k) + A_kᵀ p_{k+1}
    carries the dynamics' curvature into H_k = ∇²(m_k ℓ_k − z_k·c_k + p_{k+1}·RK4)(y_k)
    (+ t_k ∇²φ on x_k). With the sensitivities S_k = ∂x_k/∂u and Z_k = [S_k; E_k] the
    condensed quantities are J = Cy_k Z_k, ∇f = Σ Z_kᵀ gy_k + S_Nᵀ gN and
    ∇²L = Σ Z_kᵀ H_k Z_k + S_Nᵀ HN S_N (:func:`derivatives`); the Riccati step of
    :func:`solve` uses the stage blocks directly.
    """
    N = U.shape[0]
    m, t = masks(n, N, temperature)
    act = activity(m, obs.valid)
    zm = jnp.where(act, z, 0.0)
    X = rollout(w, x0, U)
    Y = jnp.concatenate([X[:-1], U], axis=1)  # (N, 5)
    dt = Y.dtype
    # the rows' scale m_k under relaxed masks (see _relaxed), 1 under hard ones
    cm = jnp.ones(N, dt) if m.dtype == jnp.bool_ else m
    mk = m.astype(dt)
    kprev = 1.0 - w.gamma  # c = clearance(x_{k+1}) − (1 − γ)·clearance(x_k): problem.obstacle_constraint

    def dyn(y):
        return step(w, y[:3], y[3:], DERIV_OPS)

    def clearances(pos):
        """problem.clearance (C,) of every slot at a position (it reads only px, py)."""
        x = jnp.concatenate([pos, jnp.zeros(1, dt)])
        one = lambda code, prm: problem.clearance(OPS, obs.slot_kind(code), prm, x, w.radius)  # noqa: E731
        return jax.vmap(one)(obs.codes, obs.params)

    def cost(y):
        return problem.stage_cost(OPS, y[:3], y[3:], goal, w.q, w.r)

    def first(y, x1):
        """∂RK4/∂y (3, 5), ∂c/∂y (C, 5), ∂ℓ/∂y (5,) and the clearances' gradients at
        x_{k+1} (C, 2), at y = (x_k, u_k) with x_{k+1} = RK4(y) from the rollout."""
        F, D = _rk4_derivatives(dyn, y)
        G1 = jax.jacfwd(clearances)(x1[:2])  # (C, 2) at x_{k+1}
        Cy = G1 @ F[:2]
        if not obs.plain:
            G0 = jax.jacfwd(clearances)(y[:2])  # (C, 2) at x_k
            Cy = Cy - kprev * jnp.concatenate([G0, jnp.zeros((G0.shape[0], 3), dt)], axis=1)
        return F, Cy, jax.grad(cost)(y), G1, D

    c = constraint_values(w, obs, X, U, n, temperature, relax)[0]  # (N, C)
    Fy, Cy, Ly, G1, D = jax.vmap(first)(Y, X[1:])  # (N,3,5), (N,C,5), (N,5), (N,C,2), RK4's curvature
    Cy = jnp.where(act[:, :, None], cm[:, None, None] * Cy, 0.0)

    def terminal(x):
        return problem.terminal_cost(OPS, x, goal, w.p)

    phi_x = jax.vmap(jax.grad(terminal))(X)  # (N+1, 3)
    phi_xx = jax.hessian(terminal)(X[-1])  # constant: the terminal cost is quadratic
    tk = t.astype(dt)
    gy = m[:, None] * Ly + jnp.concatenate([tk[:-1, None] * phi_x[:-1], jnp.zeros((N, 2), dt)], axis=1)
    ly = gy - jnp.einsum("kc,kcy->ky", zm, Cy)
    A, B = Fy[:, :, :3], Fy[:, :, 3:]

    def back(p_next, inp):
        a, lx = inp
        return lx + _mm(a.T, p_next), p_next

    _, p_next = jax.lax.scan(back, tk[-1] * phi_x[-1], (A, ly[:, :3]), reverse=True)
    gl = ly[:, 3:] + jnp.einsum("kxu,kx->ku", B, p_next)

    def hessian(y, x1, m_k, zk, pk, F, G1, D):
        """∇² of m_k ℓ − z_k·c_k + p_{k+1}·RK4 at y_k by the chain rule: the clearances'
        2 × 2 Hessians at x_{k+1} (through RK4's Jacobian) and at x_k, and RK4's own
        curvature weighted by p_{k+1} − ∂(z·clearance)/∂x_{k+1}; tests/test_jax.py checks
        it against the Hessian through the whole rollout. (Forward-over-forward through
        the whole stage function, 25 directions through RK4 and every slot's distances,
        cost 3× the arithmetic and ~1.5× the time.) The clearances' 2 × 2 Hessians are
        forward over forward (:func:`_position_hessian`)."""

        def weighted(pos):
            return jnp.dot(zk, clearances(pos))

        g1 = zk @ G1  # ∂(z·clearance)/∂(px, py) at x_{k+1}
        D1 = _position_hessian(weighted)(x1[:2])
        wv = pk - jnp.concatenate([g1, jnp.zeros(1, dt)])
        H = _rk4_curvature(dyn, y, D, wv) + m_k * jax.hessian(cost)(y) - F[:2].T @ D1 @ F[:2]
        if obs.plain:
            return H
        return H.at[:2, :2].add(kprev * _position_hessian(weighted)(y[:2]))

    H = jax.vmap(hessian)(Y, X[1:], mk, cm[:, None] * zm, p_next, Fy, G1, D)  # (N, 5, 5)
    H = H.at[:, :3, :3].add(tk[:-1, None, None] * phi_xx)
    return StageModel(
        f=objective(w, X, U, goal, n, temperature),
        c=jnp.where(act, c, 1.0),
        Cy=Cy,
        A=A,
        B=B,
        gy=gy,
        H=H,
        gN=tk[-1] * phi_x[-1],
        HN=tk[-1] * phi_xx,
        gl=gl,
    )


def _position_hessian(f):
    """The Hessian of a function of a position (2,) in the stage model, forward over
    forward: 0.98 of the wall time of ``jax.hessian`` (forward over reverse, as before
    2026-12-24's seventh session) at batch 2000 (``experiments.pool_ab --variant
    position_hessian``; docs/speed.md, "The tolerance, the clearances' Hessians, and the
    recursions with the lanes last")."""
    return jax.jacfwd(jax.jacfwd(f))


def _rk4_derivatives(dyn, y):
    """RK4's Jacobian ∂x_{k+1}/∂y (3, 5) at y = (px, py, θ, v, ω), ``dyn`` the RK4 step,
    and its second derivatives in (θ, v, ω) (3, 3, 3), from one forward-over-forward pass
    of the step in two directions, (θ, ω), at v = 1 (the Jacobian is the inner pass's
    value). Three facts of the unicycle's step (:func:`vhmpc_jax.dynamics.unicycle_rk4_step`)
    give the rest:

    - the position enters x_{k+1} as itself, so its columns of the Jacobian are [I₂; 0]
      and every second derivative involving it is zero;
    - the position's increments are v times a function m(θ, ω) (the step's (Δt/6)·v), so
      ∂/∂v = m, ∂/∂θ = v ∂_θ m, ∂²/∂v² = 0, ∂²/∂v∂θ = ∂_θ m and ∂²/∂θ² = v ∂²_θ m, and
      likewise for ω;
    - the heading does not depend on v.

    Before 2026-12-24's second session the pass ran in the three directions (θ, v, ω)
    (``experiments.pool_ab --variant unit_speed``'s base, 1.01-1.04× the wall time at
    batch 2000: docs/speed.md, "Two candidates, and the longest episode's solves"), and
    before 2026-12-20's sixth session the Jacobian was ``jax.jacfwd`` in all five
    directions and the curvature ``jax.hessian`` of the weighted step (``--variant
    derivatives``). tests/test_jax.py holds this form to the three-direction pass and to
    the closed form on drawn stages, and its stage-model test holds the stage model to the
    Hessian through the rollout."""
    dt = y.dtype
    unit = jnp.ones((), dt)

    def at_unit_speed(t):
        return dyn(jnp.stack([y[0], y[1], t[0], unit, t[1]]))

    def jacobian(t):
        J = jax.jacfwd(at_unit_speed)(t)
        return J, (J, at_unit_speed(t))

    # D1[i, a, b] = ∂²x_{k+1,i}/∂t_a∂t_b and J1[i, a] = ∂x_{k+1,i}/∂t_a at v = 1, t = (θ, ω)
    D1, (J1, x1) = jax.jacfwd(jacobian, has_aux=True)(jnp.stack([y[2], y[4]]))
    v, zero = y[3], jnp.zeros((), dt)
    m = x1[:2] - y[:2]  # the position's increments at v = 1: ∂(px, py)'/∂v
    moved = jnp.stack([v * J1[:2, 0], m, v * J1[:2, 1]], axis=1)
    heading = jnp.stack([J1[2, 0], zero, J1[2, 1]])
    J = jnp.concatenate([jnp.eye(3, 2, dtype=dt), jnp.concatenate([moved, heading[None]])], axis=1)

    def curvature(Di, Ji, scale):
        """A row's (3, 3) in (θ, v, ω): scale·Di on (θ, ω), its mixed v-terms Ji."""
        return jnp.stack(
            [
                jnp.stack([scale * Di[0, 0], Ji[0], scale * Di[0, 1]]),
                jnp.stack([Ji[0], zero, Ji[1]]),
                jnp.stack([scale * Di[1, 0], Ji[1], scale * Di[1, 1]]),
            ]
        )

    still = jnp.zeros(2, dt)  # the heading's mixed v-terms
    D = jnp.stack([curvature(D1[0], J1[0], v), curvature(D1[1], J1[1], v), curvature(D1[2], still, unit)])
    return J, D


def _rk4_curvature(dyn, y, D, wv):
    """∇²(wv · dyn)(y) (5, 5), dyn the RK4 step at y, from its second derivatives ``D`` in
    (θ, v, ω) (:func:`_rk4_derivatives`). ``dyn`` and ``y`` are unused here; they are
    what ``experiments.pool_ab``'s earlier versions of this function take the Hessian of."""
    block = sum(wv[i] * D[i] for i in range(D.shape[0]))
    return jnp.zeros((5, 5), y.dtype).at[2:, 2:].set(block)


class Derivatives(NamedTuple):
    """The condensed (dense, in the 2N controls) derivatives at one control sequence."""

    c: jax.Array  # (N·C,) constraint values, inactive rows set to 1 (always satisfied)
    J: jax.Array  # (N·C, 2N) their Jacobian, inactive rows 0
    f: jax.Array  # () the objective
    grad_f: jax.Array  # (2N,)
    hess_l: jax.Array  # (2N, 2N) Hessian of f − zᵀc, the Lagrangian's


def condense(sm: StageModel) -> Derivatives:
    """The dense condensed derivatives from the stage model (sensitivities S_k, Z_k)."""
    N, C = sm.c.shape
    dt = sm.A.dtype
    E = jnp.eye(2 * N, dtype=dt).reshape(N, 2, 2 * N)

    def fwd(S, inp):
        a, b, e = inp
        return a @ S + b @ e, S

    S_N, S = jax.lax.scan(fwd, jnp.zeros((3, 2 * N), dt), (sm.A, sm.B, E))
    Z = jnp.concatenate([S, E], axis=1)  # (N, 5, 2N)
    hess = jnp.einsum("kyi,kyj->ij", Z, jnp.einsum("kyz,kzj->kyj", sm.H, Z)) + S_N.T @ sm.HN @ S_N
    grad_f = jnp.einsum("kyi,ky->i", Z, sm.gy) + S_N.T @ sm.gN
    J = jnp.einsum("kcy,kyj->kcj", sm.Cy, Z).reshape(N * C, 2 * N)
    return Derivatives(sm.c.reshape(-1), J, sm.f, grad_f, hess)


def derivatives(
    w: Weights, obs: Obstacles, x0, goal, n, U, z, temperature: float = 0.0, relax: float = 1.0
) -> Derivatives:
    """Condensed derivatives of the problem at U (see :func:`stage_model`)."""
    return condense(stage_model(w, obs, x0, goal, n, U, z, temperature, relax))


def _inv2(M):
    """Inverse and determinant of a symmetric 2×2 matrix (safe where singular)."""
    det = M[0, 0] * M[1, 1] - M[0, 1] * M[1, 0]
    safe = jnp.where(jnp.abs(det) > 1e-300, det, 1e-300)
    adj = jnp.array([[M[1, 1], -M[0, 1]], [-M[1, 0], M[0, 0]]])
    return adj / safe, det


def _mm(a, b):
    """a @ b for small matrices (b a matrix or a vector) as a sum of elementwise products
    over the contracted index: no dot and no reduction, so XLA fuses it with its
    neighbours (a recursion step's products were a kernel each)."""
    if b.ndim == 1:
        return sum(a[:, j] * b[j] for j in range(a.shape[1]))
    return sum(a[:, j, None] * b[None, j, :] for j in range(a.shape[1]))


@_traced_once()
def riccati(A, B, Q, q, PN, pN, delta):
    """Backward Riccati recursion of the LQ model with δ added to every u-block.

    min Σ_k ½ y_kᵀ Q_k y_k + q_kᵀ y_k + ½ x_Nᵀ PN x_N + pNᵀ x_N, x_{k+1} = A_k x_k + B_k u_k,
    x_0 = 0, with y_k = (x_k, u_k). The 2×2 pivots H_uu,k are the block pivots of the
    condensed Hessian's LDLᵀ (eliminating u_{N−1} first), so by Sylvester's law of inertia
    the number of their negative eigenvalues is the number of eigenvalues of the condensed
    K + δI below zero. Returns the gains (N, 2, 3), feed-forwards (N, 2) and that count.
    """
    I2 = jnp.eye(2, dtype=A.dtype)

    def back(carry, inp):
        P, p, neg = carry
        a, b, Qk, qk = inp
        PA, PB = _mm(P, a), _mm(P, b)
        Huu = Qk[3:, 3:] + delta * I2 + _mm(b.T, PB)
        Hux = Qk[3:, :3] + _mm(b.T, PA)
        Hxx = Qk[:3, :3] + _mm(a.T, PA)
        inv, det = _inv2(Huu)
        tr = Huu[0, 0] + Huu[1, 1]
        neg = neg + jnp.where(det <= 0.0, 1, jnp.where(tr < 0.0, 2, 0))
        K = -_mm(inv, Hux)
        k = -_mm(inv, qk[3:] + _mm(b.T, p))
        P = Hxx + _mm(Hux.T, K)
        return (0.5 * (P + P.T), qk[:3] + _mm(a.T, p) + _mm(Hux.T, k), neg), (K, k)

    (_, _, neg), (K, k) = jax.lax.scan(back, (PN, pN, jnp.asarray(0)), (A, B, Q, q), reverse=True)
    return K, k, neg


def first_definite(negatives, shifts, group: int):
    """(index, found) of the first of the increasing ``shifts`` at which the shifted system
    has no negative eigenvalue (``negatives(shift) == 0``; index 0 where none has, as
    ``argmax`` of all-false), in two rounds of recursions: the last shift of each group of
    ``group``, then the others of the first group that ends definite. The count cannot
    rise with the shift (K + δI ≻ 0 for every δ > −λ_min), so this is the first of the
    whole grid, from about n/group + group recursions instead of n; ``group`` 1 or ≥ n
    tests the grid in one round."""
    n = shifts.shape[0]
    if group <= 1 or group >= n:
        zero = jax.vmap(negatives)(shifts) == 0
        return jnp.argmax(zero), jnp.any(zero)
    heads = jnp.minimum(jnp.arange(group - 1, n + group - 1, group), n - 1)
    zero_h = jax.vmap(negatives)(shifts[heads]) == 0
    g = jnp.argmax(zero_h)
    inside = jnp.minimum(g * group + jnp.arange(group - 1), n - 1)
    zero_i = jax.vmap(negatives)(shifts[inside]) == 0
    found = jnp.any(zero_h)
    index = jnp.where(jnp.any(zero_i), inside[jnp.argmax(zero_i)], heads[g])
    return jnp.where(found, index, 0), found


def lq_forward(K, k, A, B):
    """Forward pass of the Riccati solution from x_0 = 0: states x_0..x_{N−1} (N, 3) and
    controls (N, 2) (x_N: A_{N−1} x_{N−1} + B_{N−1} u_{N−1})."""

    def fwd(x, inp):
        Kk, kk, a, b = inp
        u = _mm(Kk, x) + kk
        return _mm(a, x) + _mm(b, u), (x, u)

    _, (xs, us) = jax.lax.scan(fwd, jnp.zeros(3, A.dtype), (K, k, A, B))
    return xs, us


# The values each string field of :class:`Options` takes (the bench's --solver-option checks them).
CHOICES = {
    "mu_strategy": ("monotone", "fixed", "probing"),
    "linear_solver": ("riccati", "dense"),
    "inertia_test": ("ipopt", "floor"),
    "box_dual_estimate": ("every", "first", "off"),
}


class Options(NamedTuple):
    """Static settings of the primal-dual interior-point solver (:func:`solve`)."""

    n_max: int = 20
    # The iteration budget of a solve ("monotone": its cap; "fixed": its trip count). 60:
    # the solves after Algorithm 1 lengthens the horizon near the box (2 → up to 20
    # stages, the new stages' controls at rest) take up to about 40 iterations where
    # IPOPT takes 14–26; a cap of 30 ended some unconverged and infeasible, which moved
    # the tuner's safeFun by up to 2.5 % from IPOPT's (docs/jax.md, "The solver").
    iters: int = 60
    mu0: float = 1e-2
    # μ to start from when the solve is warm-started from the previous step's plan and
    # multipliers (None: mu0 as from a cold start). IPOPT's own start here is mu_init = 1e-4.
    mu0_warm: float | None = None
    # μ to start from when Algorithm 1 has lengthened the horizon since the previous step
    # (solve's ``grown``; None: as any warm start). The grown stages start at rest, far
    # from their solution; from μ = 1e-2 the fraction to the boundary of the input box
    # cut the first Newton steps to a fraction of a per cent, and those solves took about
    # 40 iterations; from 0.3 about 32, and the closed loops keep closer to IPOPT's
    # (docs/speed.md, "The lengthened-horizon solves"; 1.0 parted the real-world loop).
    mu0_grown: float | None = 0.3
    # The closed loops (vhmpc_jax.loop) start a lengthened-horizon solve from the plan of
    # the last solve whose horizon was above n_min, unshifted, as a warm start (μ as warm),
    # where the state is within recall_tol of that solve's (max-norm over x, y, θ; m and
    # rad) and its horizon at least the new one; otherwise from the previous plan shifted
    # with its grown stages at rest, as the reference. A robot that stalls with Algorithm 1
    # lengthening its horizon every other step (the episodes that time out) meets the same
    # problem again. None: never (docs/jax.md, "The solver").
    recall_tol: float | None = 1e-3
    mu_factor: float = 0.5
    mu_min: float = 1e-9
    slack0: float = 1e-3  # a violated constraint starts from this slack
    tau: float = 0.995  # fraction to the boundary
    nu: float = 1.0  # weight of the constraint residual in the line-search merit (its floor)
    # Each iteration raises the weight (never lowers it) to nu_dual × max z, so the merit
    # is exact, and to the least value making the Newton step a descent direction, capped
    # at nu_max (see _merit_weight). With a fixed weight a solve whose obstacle dual grows
    # past it (the N = 2 robot meeting the training box at full speed: z ≈ 1.2e4) stalls,
    # every trial step rejected, 1.8 cm inside the clearance (docs/jax.md). nu_dual = 0
    # and nu_max = 0 fix the weight at nu.
    nu_dual: float = 2.0
    nu_max: float = 1e10  # cap of the descent rule's weight (see _merit_weight)
    # True: the closed loops (vhmpc_jax.loop) warm-start the input box's multipliers from
    # the previous solve's, as the obstacles', where the warm start keeps clear of every
    # obstacle (see solve's zb0 and _start); False (the default): they restart at μ/s, as
    # the reference's IPOPT restarts its. Measured (docs/jax.md): 11 % fewer iterations
    # over the bench's population, but 2 of its 500 episodes more end in a timeout.
    warm_box_duals: bool = False
    # The box rows' duals from the stationarity estimate of the model at the iterate,
    # max(z, ±(∇f − J_cᵀ z_c)) (see _estimated_box_duals). Restarted at μ/s, those duals
    # are ~1e3 too small where the robot cruises at v_max: a warm start's first Newton
    # step then leaves the box and is cut to ~1 %; and where the iterations press a
    # control against its bound (the solves after a lengthened horizon) their Newton
    # steps are cut likewise, iteration after iteration (docs/speed.md, "The first
    # iteration and the barrier's pace"). "every" (the default since 2026-12-24's third
    # session): at every iterate, on the rows within box_estimate_rows of their bound;
    # "first": at a warm start's first iterate only, where it keeps clear of every
    # obstacle (as for warm_box_duals), on the rows whose controls sit on their bound
    # (value ≤ slack0); "off": the solver before.
    box_dual_estimate: str = "every"
    box_estimate_rows: float = 0.5
    slack_reset: bool = True  # see _iteration: s ← max(s + αΔs, g(u + αΔu)) on trial points
    # "fixed": μ ← max(mu_factor·μ, mu_min) after every iteration, `iters` of them (the
    # default; a static trip count, so reverse-mode autodiff can go through the solve).
    # "monotone": IPOPT's Fiacco–McCormick rule: μ ← max(mu_min, min(κ_μ μ, μ^θ_μ)) once
    # the barrier problem's scaled KKT error E_μ is ≤ κ_ε μ; the solve ends when E_0 ≤ tol,
    # when every trial step is rejected at mu_min, or after `iters` iterations (a while
    # loop: under vmap the batch runs until its last member is done, the others frozen).
    # "probing": as "monotone", but each iteration's μ is Mehrotra's probing choice
    # (IPOPT's mu_oracle=probing, :func:`_probing_mu`), at the cost of a second Riccati
    # recursion; measured, it takes no fewer iterations along the bench's closed loops
    # (docs/speed.md, "Large batches"), so it is not the default.
    # Reverse-mode autodiff through the iterations needs "fixed" (or differentiable=True).
    mu_strategy: str = "monotone"
    # The monotone rule lowers μ once E_μ ≤ kappa_eps·μ: 100 since 2026-12-24's third
    # session (IPOPT's barrier_tol_factor, 10, before): along the closed loops the kept
    # solves then take 3 Newton steps instead of 4, to the same solutions (docs/speed.md,
    # "The first iteration and the barrier's pace").
    kappa_eps: float = 100.0
    kappa_mu: float = 0.2
    theta_mu: float = 1.5
    # E_0 at which a solve ends: 1e-5 since 2026-12-24's seventh session (IPOPT's default
    # acceptable_tol, 1e-6, before; the released code sets IPOPT's to 1e-4), not its tol
    # (1e-8, which the reference's IPOPT solves use). Along the bench's closed loops the
    # two decades from 1e-8 to 1e-6 cost about one iteration in seven, the one from 1e-6 to
    # 1e-5 about one in thirty-seven; every fidelity figure stays far inside its target
    # (docs/jax.md, "Deviation: the tolerance"; 1e-4 does not). tol=1e-8 gives IPOPT's end.
    tol: float = 1e-5
    # the shift of the differentiated step at a solution (Options.differentiable, the
    # "plain" step), and the floor on λ_min of inertia_test="floor"
    reg: float = 1e-6
    reg_indefinite: float = 10.0
    alphas: tuple[float, ...] = (1.0, 0.5, 0.25, 0.1, 0.02)
    # "riccati": the Newton step by a Riccati recursion over the stages, the inertia by
    # Sylvester's law on its pivots; "dense": the condensed 2N × 2N system, eigvalsh and an
    # LU solve (the first implementation, kept as the check of the other).
    linear_solver: str = "riccati"
    inertia_coarse: int = 36  # shifts 1e-4·2^j that bracket −λ_min
    inertia_fine: int = 16  # then evenly inside the bracket: λ_min to 1/16 of it
    # each grid searched in two rounds of recursions (first_definite): the group sizes of
    # the coarse and the fine grid; a size ≥ the grid's tests it in one round
    inertia_groups: tuple[int, int] = (6, 4)
    # The inertia test of a Newton step: "ipopt" (the default since 2026-12-19), IPOPT's
    # first trial: no shift where the system K is positive definite (one Riccati
    # recursion, at 0); "floor", the rule before: a shift of max(0, reg − λ_min) where K
    # is positive definite (three recursions, at −reg, 0 and reg). An indefinite (or
    # singular) K is shifted by reg_indefinite − λ_min under both (corrected_gains).
    inertia_test: str = "ipopt"
    # Name of the vmap axis the solve runs under, if any: the bracketing of λ_min (needed in
    # in rare iterations) then runs only when some problem of the batch needs it.
    batch_axis: str | None = None
    # The relaxed horizon (see the notation above): 0 is the paper's integer horizon.
    temperature: float = 0.0
    relax: float = 1.0  # ρ, m: a stage with mask ½ has its constraints relaxed by ρ
    # True: derivatives of the solution with respect to the problem's data (x0, goal, the
    # horizon, weights, obstacles) by one-step differentiation: the iterations run without
    # gradients, then one Newton step at the solution is differentiated. At a solution
    # the Newton map's derivative in (u, s, z) vanishes, so this is the implicit-function
    # derivative of the barrier problem at the final μ; the values are unchanged.
    differentiable: bool = False
    # max |Δu| of that step (m/s, rad/s) below which its derivatives are kept. The
    # iterations can end near, not at, a solution (at the iteration cap; under the
    # "fixed" schedule steps of up to ~1e-2 remained in ordinary solves, whose one-step
    # derivatives agree with finite differences to ~1e-3, tests/test_policy.py); stalled
    # solves leave steps of order one.
    diff_tol: float = 0.05


def solve(
    w: Weights,
    obs: Obstacles,
    x0,
    goal,
    n,
    U0,
    z0,
    opt: Options | None = None,
    warm=False,
    zb0=None,
    grown=False,
) -> Solution:
    """Primal-dual interior point on the single-shooting problem (IPOPT's method, condensed).

    Inequalities g(u) ≥ 0 are the obstacle/CBF constraints of active stages and the input
    box; each gets a slack s > 0 and a dual z > 0. Each iteration solves the condensed
    Newton system (∇²L + Jᵀ S⁻¹Z J) Δu = −∇f + Jᵀ(μ/s − S⁻¹Z (g − s)) with the Lagrangian's
    exact Hessian (eigenvalues floored), keeps s, z inside by the fraction-to-boundary
    rule, picks the best of several steps on an ℓ1 merit, and lowers μ geometrically.
    ``z0`` (N, C) warm-starts the obstacle duals, ``zb0`` (N, 4) (a previous
    :attr:`Solution.lam_box`, shifted as ``z0``) the input box's where U0 keeps clear of
    every obstacle; each dual starts from at least μ/s. Without ``zb0`` (or where U0 enters
    an obstacle) the box duals start from μ/s. ``grown``: the horizon is longer than the
    previous step's (μ starts from :attr:`Options.mu0_grown` where that is set).
    """
    opt = opt or Options()
    N = U0.shape[0]
    pb = _Problem(w, obs, x0, goal, n, opt, N)
    if opt.differentiable:
        # the iterations see constants only: no tangents through the loop
        nodiff = jax.tree.map(jax.lax.stop_gradient, (w, obs, x0, goal, n, U0, z0, zb0))
        u, s, z, mu, its = _iterate(
            _Problem(*nodiff[:5], opt, N), nodiff[5], nodiff[6], warm, nodiff[7], grown
        )
        du = pb.newton(u, s, z, mu, plain=True)[2]
        # over the stages in use: a padded stage's control has no cost, a near-singular
        # block (only the bounds' barrier) and no effect on the plan's first control
        m, _ = masks(jax.lax.stop_gradient(n), N, opt.temperature)
        residual = jnp.max(m[:, None] * jnp.abs(jax.lax.stop_gradient(du)).reshape(N, 2))
        # the value of u, the derivative of the step (none where the iterations stalled)
        u = u + jnp.where(residual < opt.diff_tol, du - jax.lax.stop_gradient(du), 0.0)
    else:
        u, s, z, mu, its = _iterate(pb, U0, z0, warm, zb0, grown)
        residual = jnp.zeros((), u.dtype)
    return _solution(pb, u, z, its, residual)


def _solution(pb: _Problem, u, z, its, residual=0.0) -> Solution:
    """The :class:`Solution` at the final iterate (u, z) after ``its`` iterations."""
    w, opt, N = pb.w, pb.opt, pb.N
    U = u.reshape(N, 2)
    X = rollout(w, pb.x0, U)
    c, actm = constraint_values(w, pb.obs, X, U, pb.n, opt.temperature, opt.relax)
    violation = jnp.max(jnp.where(actm, jnp.maximum(-c, 0.0), 0.0), initial=0.0)
    cost = objective(w, X, U, pb.goal, pb.n, opt.temperature)
    lam = jnp.where(actm, z[: N * c.shape[1]].reshape(N, -1), 0.0)
    ok = jnp.all(jnp.isfinite(U)) & jnp.isfinite(cost)
    in_box = jnp.all((U >= w.u_min - BOX_TOL) & (U <= w.u_max + BOX_TOL))
    feasible = ok & (violation <= FEASIBLE_TOL) & in_box
    residual = jnp.asarray(residual, u.dtype)
    box = z[N * c.shape[1] :].reshape(2, N, 2)  # the lower rows, then the upper
    lam_box = jnp.concatenate([box[0], box[1]], axis=1)
    return Solution(
        X, U, lam, cost, violation, ok, feasible=feasible, residual=residual, iterations=its, lam_box=lam_box
    )


class RiccatiSystem(NamedTuple):
    """One Newton step's LQ system (the barrier's stage blocks) and the gains of its
    inertia test (:attr:`Options.inertia_test`)."""

    Q: jax.Array  # (N, 5, 5) stage blocks: the Lagrangian's Hessian plus the barrier's
    q: jax.Array  # (N, 5)
    K: jax.Array  # (N, 2, 3) the gains where the system needs no inertia correction
    k: jax.Array  # (N, 2)
    definite: jax.Array  # () bool: K is positive definite (else corrected_gains applies)


def corrected_gains(opt: Options, A, B, Q, q, HN, gN):
    """The gains (K, k) of the LQ system (:func:`riccati`'s arguments) shifted by
    reg_indefinite − λ_min, the inertia correction of an indefinite system: λ_min
    bracketed on a geometric grid of shifts and refined evenly inside the bracket (all the
    trial recursions of a round at once, :func:`first_definite`). No gradient through
    the shift."""
    dt = q.dtype
    sg = jax.lax.stop_gradient
    As, Bs, Qs, qs, HNs, gNs = (sg(a) for a in (A, B, Q, q, HN, gN))

    def negatives(delta):
        return riccati(As, Bs, Qs, qs, HNs, gNs, delta)[2]

    coarse = 1e-4 * 2.0 ** jnp.arange(opt.inertia_coarse, dtype=dt)
    j, found = first_definite(negatives, coarse, opt.inertia_groups[0])
    upper = jnp.where(found, coarse[j], 2.0 * coarse[-1])
    lower = jnp.where(j > 0, coarse[jnp.maximum(j - 1, 0)], 0.0)
    fine = lower + (upper - lower) * jnp.arange(1, opt.inertia_fine + 1, dtype=dt) / opt.inertia_fine
    i, _ = first_definite(negatives, fine, opt.inertia_groups[1])
    minus_lmin = jnp.where(found, fine[i], upper)
    return riccati(A, B, Q, q, HN, gN, opt.reg_indefinite + minus_lmin)[:2]


class _Problem:
    """One problem's functions for :func:`solve`: objective, inequalities, merit, Newton step."""

    def __init__(self, w: Weights, obs: Obstacles, x0, goal, n, opt: Options, N: int):
        self.w, self.obs, self.x0, self.goal, self.n, self.opt, self.N = w, obs, x0, goal, n, opt, N
        self.lo = jnp.tile(w.u_min, N)
        self.hi = jnp.tile(w.u_max, N)
        m, _ = masks(n, N, opt.temperature)
        self.act = activity(m, obs.valid).reshape(-1)
        self.d_rows = N * obs.codes.shape[0]

    def f(self, u):
        return self.f_and_g(u)[0]

    def g(self, u):
        return self.f_and_g(u)[1]

    def f_and_g(self, u):
        """The objective and the inequalities g(u) ≥ 0 from one rollout."""
        U = u.reshape(self.N, 2)
        X = rollout(self.w, self.x0, U)
        c, _ = constraint_values(self.w, self.obs, X, U, self.n, self.opt.temperature, self.opt.relax)
        c = jnp.where(self.act, c.reshape(-1), 1.0)  # inactive rows: constant, always satisfied
        f = objective(self.w, X, U, self.goal, self.n, self.opt.temperature)
        return f, jnp.concatenate([c, u - self.lo, self.hi - u])

    @staticmethod
    def merit(f, g, s, mu, nu):
        """The ℓ1 merit f − μ Σ log s + ν ‖g − s‖₁ at a point with objective f, inequalities g."""
        return f - mu * jnp.sum(jnp.log(s)) + nu * jnp.sum(jnp.abs(g - s))

    def newton(self, u, s, z, mu, plain=False):
        """(f, g, Δu, Δs, ∇f·Δu) at (u, s, z, μ); ``plain``: no inertia correction (a
        solution's system is positive definite), for the differentiated step."""
        f, gu, _, model = self.linearize(u, z)
        return (f, gu, *self.step(model, gu, u, s, z, mu, plain))

    def linearize(self, u, z):
        """(f, g, ∇_u L, model) at (u, z): the objective, the inequalities, the gradient of
        the Lagrangian f − zᵀg in the controls (box rows included) and the linear solver's
        model of the problem (:class:`StageModel` or :class:`Derivatives`)."""
        w, obs, x0, goal, n, opt, N = self.w, self.obs, self.x0, self.goal, self.n, self.opt, self.N
        zs = z[: self.d_rows].reshape(N, -1)
        box = z[self.d_rows : -2 * N] - z[-2 * N :]  # the box rows' duals: ∇(u − lo) = I, ∇(hi − u) = −I
        if opt.linear_solver == "riccati":
            sm = stage_model(w, obs, x0, goal, n, u.reshape(N, 2), zs, opt.temperature, opt.relax)
            c, f, gl = sm.c.reshape(-1), sm.f, sm.gl.reshape(-1) - box
            model = sm
        else:
            d = derivatives(w, obs, x0, goal, n, u.reshape(N, 2), zs, opt.temperature, opt.relax)
            c, f, gl, model = d.c, d.f, d.grad_f - d.J.T @ z[: self.d_rows] - box, d
        return f, jnp.concatenate([c, u - self.lo, self.hi - u]), gl, model

    def step(self, model, gu, u, s, z, mu, plain=False):
        """The Newton step (Δu, Δs) at (u, s, z, μ) from the model of :meth:`linearize`, and
        the objective's slope ∇f·Δu along it (for the merit weight, :func:`_merit_weight`)."""
        if self.opt.linear_solver == "riccati":
            return self._riccati_step(model, gu, s, z, mu, plain)
        return self._dense_step(model, gu, u, s, z, mu, plain)

    def kkt_error(self, gl, gu, s, z, mu):
        """IPOPT's scaled error E_μ of the barrier problem's KKT conditions (E_0: the
        problem's): max(‖∇L‖∞/s_d, ‖g − s‖∞, ‖Sz − μ‖∞/s_d), s_d = max(1, ‖z‖₁/(100 m))."""
        sd = jnp.maximum(1.0, jnp.sum(z) / (100.0 * z.shape[0]))
        return jnp.maximum(
            jnp.maximum(jnp.max(jnp.abs(gl)) / sd, jnp.max(jnp.abs(gu - s))),
            jnp.max(jnp.abs(s * z - mu)) / sd,
        )

    def _dense_step(self, d: Derivatives, gu, u, s, z, mu, plain):
        opt, N = self.opt, self.N
        eye = jnp.eye(2 * N, dtype=u.dtype)
        J = jnp.concatenate([d.J, eye, -eye])
        W = d.hess_l  # the bound rows are linear: no Hessian term from their duals
        sig = z / s
        K = W + J.T @ (sig[:, None] * J)
        # Inertia correction: an indefinite system (far from a solution, e.g. from a cold
        # start at v = 0) is shifted well into the positive definite range, a damped step;
        # a positive definite one only by a small floor, keeping Newton's convergence.
        # The shift is a safeguard, not part of the solution map: no gradient through it
        # (eigvalsh's derivative is undefined at the repeated eigenvalues of padded stages).
        if plain:
            shift = opt.reg
        else:
            lmin = jax.lax.stop_gradient(jnp.linalg.eigvalsh(K)[0])
            if opt.inertia_test == "ipopt":
                shift = jnp.where(lmin <= 0.0, opt.reg_indefinite - lmin, 0.0)
            else:
                shift = jnp.where(lmin < 0.0, opt.reg_indefinite - lmin, jnp.maximum(0.0, opt.reg - lmin))
        K = K + shift * eye
        rhs = -d.grad_f + J.T @ (mu / s - sig * (gu - s))
        du = jnp.linalg.solve(K, rhs)
        return du, J @ du + (gu - s), d.grad_f @ du

    def _riccati_step(self, sm: StageModel, gu, s, z, mu, plain):
        """The Newton step by the Riccati recursion over the stages, with the inertia
        correction as in the dense method (:attr:`Options.inertia_test`; an indefinite
        system: :func:`corrected_gains`, which runs only where some problem of the batch
        needs it)."""
        opt = self.opt
        if plain:
            Q, q = self._blocks(sm, gu, s, z, mu)
            return self._lq_step(sm, gu, s, *riccati(sm.A, sm.B, Q, q, sm.HN, sm.gN, opt.reg)[:2])
        sys = self.riccati_system(sm, gu, s, z, mu)
        system = (sm.A, sm.B, sys.Q, sys.q, sm.HN, sm.gN)
        if opt.batch_axis is None:
            Kc, kc = corrected_gains(opt, *system)
        else:
            # A collective over the batch gives an unbatched predicate, so this is a real
            # branch under vmap, not a select that computes both sides.
            anyone = jax.lax.pmax((~sys.definite).astype(jnp.int32), opt.batch_axis) > 0
            unshifted = (sys.K, sys.k)  # not used where no problem is indefinite
            Kc, kc = jax.lax.cond(anyone, lambda: corrected_gains(opt, *system), lambda: unshifted)
        return self.riccati_finish(sm, gu, s, sys, Kc, kc)

    def riccati_system(self, sm: StageModel, gu, s, z, mu) -> RiccatiSystem:
        """The step's system at (s, z, μ) (:meth:`_blocks`) and its inertia test's
        recursions (see :class:`RiccatiSystem`)."""
        Q, q = self._blocks(sm, gu, s, z, mu)
        if self.opt.inertia_test == "ipopt":
            K, k, neg = riccati(sm.A, sm.B, Q, q, sm.HN, sm.gN, 0.0)
            return RiccatiSystem(Q, q, K, k, neg == 0)
        # "floor": one recursion over the shifts (−reg, 0, reg) gives both tests and the
        # steps at 0 (K − reg·I positive definite) and at reg (only K is) together.
        deltas = jnp.asarray([-self.opt.reg, 0.0, self.opt.reg], s.dtype)
        Ks, ks, negs = jax.vmap(lambda d: riccati(sm.A, sm.B, Q, q, sm.HN, sm.gN, d))(deltas)
        floor = negs[0] == 0
        K, k = jnp.where(floor, Ks[1], Ks[2]), jnp.where(floor, ks[1], ks[2])
        return RiccatiSystem(Q, q, K, k, negs[1] == 0)

    def _blocks(self, sm: StageModel, gu, s, z, mu):
        """The condensed system K Δu = −∇f + Jᵀr of the step at (s, z, μ), stage by stage:
        the LQ model's blocks (Q, q) (:func:`riccati`)."""
        N, d_rows, nu_ = self.N, self.d_rows, 2 * self.N
        sig = z / s
        r = mu / s - sig * (gu - s)
        sc, slo, shi = sig[:d_rows].reshape(N, -1), sig[d_rows:-nu_].reshape(N, 2), sig[-nu_:].reshape(N, 2)
        rc, rlo, rhi = r[:d_rows].reshape(N, -1), r[d_rows:-nu_].reshape(N, 2), r[-nu_:].reshape(N, 2)
        # The barrier adds Cyᵀ diag(σ) Cy to each stage block and σ_lo + σ_hi to its u-diagonal.
        Q = sm.H + jnp.einsum("kcy,kc,kcz->kyz", sm.Cy, sc, sm.Cy)
        Q = Q.at[:, 3:, 3:].add(jax.vmap(jnp.diag)(slo + shi))
        q = sm.gy - jnp.einsum("kcy,kc->ky", sm.Cy, rc)
        return Q, q.at[:, 3:].add(-(rlo - rhi))

    def riccati_finish(self, sm: StageModel, gu, s, sys: RiccatiSystem, Kc, kc):
        """The step from the system's gains where it is positive definite, else from the
        corrected gains (Kc, kc) (:func:`corrected_gains`)."""
        K = jnp.where(sys.definite, sys.K, Kc)
        k = jnp.where(sys.definite, sys.k, kc)
        return self._lq_step(sm, gu, s, K, k)

    def _lq_step(self, sm: StageModel, gu, s, K, k):
        """(Δu, Δs, ∇f·Δu) from the Riccati gains (K, k) of the shifted system. The forward
        pass's states are the rollout's tangent along Δu (x_0 fixed), so the slope is
        Σ_k gy_k·(Δx_k, Δu_k) + gN·Δx_N with no further pass through the dynamics."""
        dX, dU = lq_forward(K, k, sm.A, sm.B)
        du = dU.reshape(-1)
        dY = jnp.concatenate([dX, dU], axis=1)
        dc = jnp.einsum("kcy,ky->kc", sm.Cy, dY).reshape(-1)
        dxN = sm.A[-1] @ dX[-1] + sm.B[-1] @ dU[-1]
        slope = jnp.sum(sm.gy * dY) + jnp.dot(sm.gN, dxN)
        return du, jnp.concatenate([dc, du, -du]) + (gu - s), slope


class _State(NamedTuple):
    """The interior-point iterate: controls, slacks, duals, barrier parameter, merit weight."""

    u: jax.Array
    s: jax.Array
    z: jax.Array
    mu: jax.Array
    nu: jax.Array
    done: jax.Array | bool = False  # E_0 ≤ tol (the "monotone" strategy's end), then frozen
    first: jax.Array | bool = False  # the box duals are estimated at this iterate (Options.box_dual_estimate)


def prefix_rows(N: int, Nk: int, C: int) -> np.ndarray:
    """The inequality rows of an N-stage problem (C obstacle slots per stage) that belong
    to its first Nk stages, in order: the rows of the Nk-stage problem's inequalities
    (obstacle rows stage by stage, then the box's lower and upper rows stage by stage)."""
    if not 1 <= Nk <= N:
        raise ValueError(f"prefix_rows: expected 1 ≤ Nk ≤ N, got Nk {Nk}, N {N}")
    return np.concatenate([np.arange(Nk * C), N * C + np.arange(2 * Nk), N * C + 2 * N + np.arange(2 * Nk)])


def truncated(st: _State, N: int, Nk: int) -> _State:
    """An N-stage iterate's first Nk stages: an iterate of the Nk-stage problem (the same
    problem wherever the horizon is ≤ Nk: a stage's rows depend on the controls up to it).
    Under ``vmap`` or on one iterate."""
    C = (st.z.shape[-1] - 4 * N) // N
    rows = prefix_rows(N, Nk, C)
    return st._replace(u=st.u[..., : 2 * Nk], s=st.s[..., rows], z=st.z[..., rows])


def extended(full: _State, part: _State, N: int, Nk: int) -> _State:
    """``full`` (N stages) with its first Nk stages replaced by ``part``'s (the inverse of
    :func:`truncated`; the later stages keep ``full``'s values)."""
    C = (full.z.shape[-1] - 4 * N) // N
    rows = prefix_rows(N, Nk, C)
    return part._replace(
        u=full.u.at[..., : 2 * Nk].set(part.u),
        s=full.s.at[..., rows].set(part.s),
        z=full.z.at[..., rows].set(part.z),
    )


def _start(pb: _Problem, U0, z0, warm, zb0=None, grown=False) -> _State:
    """The first iterate from the warm start (U0, z0, zb0, grown: see :func:`solve`)."""
    opt, N = pb.opt, pb.N
    u = jnp.clip(U0.reshape(-1), pb.lo, pb.hi)
    g = pb.g(u)
    s = jnp.maximum(g, opt.slack0)
    zc = jnp.where(pb.act, z0.reshape(-1), 0.0)
    zb = jnp.zeros(4 * N, u.dtype)
    if zb0 is not None:
        # the previous solve's box multipliers, where the warm start keeps clear of every
        # obstacle: a start that enters one (the shifted plan's tail) is far from that
        # solution, and its multipliers then steer the first steps into the box (docs/jax.md)
        clear = jnp.min(g[: pb.d_rows], initial=jnp.inf) >= -FEASIBLE_TOL
        zb = jnp.where(clear, jnp.concatenate([zb0[:, :2].reshape(-1), zb0[:, 2:].reshape(-1)]), 0.0)
    z = jnp.concatenate([zc, zb])
    mu = jnp.where(warm, opt.mu0 if opt.mu0_warm is None else opt.mu0_warm, opt.mu0).astype(u.dtype)
    if opt.mu0_grown is not None:
        mu = jnp.where(warm & grown, jnp.asarray(opt.mu0_grown, u.dtype), mu)
    z = jnp.maximum(z, mu / s)
    first = jnp.asarray(False)
    if opt.box_dual_estimate == "first":
        first = jnp.asarray(warm) & (jnp.min(g[: pb.d_rows], initial=jnp.inf) >= -FEASIBLE_TOL)
    return _State(u, s, z, mu, jnp.asarray(opt.nu, u.dtype), jnp.asarray(False), first)


def _merit_weight(pb: _Problem, s, z, mu, gu, slope, ds):
    """The least ℓ1 weight for the Newton step (Δu, Δs) (``slope``: ∇f·Δu): above the
    duals (the merit is exact) and large enough for the step to decrease the merit by at
    least ρ·ν·‖g − s‖₁ to first order (Nocedal & Wright, eq. 18.36, without the curvature
    term): ∇φᵀd ≤ (1 − ρ) ν ‖g − s‖₁ with φ the barrier objective, ρ = 0.1."""
    opt = pb.opt
    dphi = slope - mu * jnp.sum(ds / s)
    res = jnp.sum(jnp.abs(gu - s))
    need = jnp.where((dphi > 0) & (res > 0), dphi / (0.9 * jnp.where(res > 0, res, 1.0)), 0.0)
    return jnp.maximum(opt.nu_dual * jnp.max(z), jnp.minimum(need, opt.nu_max))


def _monotone_mu(pb: _Problem, gl, gu, s, z, mu):
    """IPOPT's monotone barrier update at the current iterate: while E_μ ≤ κ_ε μ (at most
    twice per iteration), μ ← max(mu_min, min(κ_μ μ, μ^θ_μ))."""
    opt = pb.opt
    for _ in range(2):
        solved = (pb.kkt_error(gl, gu, s, z, mu) <= opt.kappa_eps * mu) & (mu > opt.mu_min)
        mu = jnp.where(solved, jnp.maximum(opt.mu_min, jnp.minimum(opt.kappa_mu * mu, mu**opt.theta_mu)), mu)
    return mu


class Linearized(NamedTuple):
    """An iteration's start: the problem's model at the iterate (:meth:`_Problem.linearize`),
    whether the iterate already solves it, and the barrier parameter of its step."""

    f0: jax.Array
    gu: jax.Array
    gl: jax.Array
    model: StageModel | Derivatives
    mu: jax.Array
    done: jax.Array
    z: jax.Array  # the iteration's duals: the iterate's, or with its box rows' estimated


def _estimated_box_duals(pb: _Problem, st: _State, gu, gl):
    """(z, ∇_u L) with the box rows' duals raised to the stationarity estimate
    (:attr:`Options.box_dual_estimate`): under "every" on the rows within
    box_estimate_rows of their bound, under "first" at a first iterate (``st.first``) on
    the rows whose controls sit on their bound (value ≤ slack0: the warm start clipped
    there). The box rows enter ∇_u L as −(z_lo − z_hi), so r = ∇_u L + z_lo − z_hi is
    ∇f − J_cᵀ z_c and stationarity asks z_lo − z_hi = r. A dual far below it (a
    restarted one, μ/s, where the robot cruises on a bound) lets the Newton step leave
    the box, and the fraction to the boundary cuts the step to a fraction of a per cent.
    At a solution the estimate is the multiplier of an active bound and below the dual
    of an inactive one: it changes the path, not the solution."""
    opt = pb.opt
    d, n2 = pb.d_rows, 2 * pb.N
    zlo, zhi = st.z[d : d + n2], st.z[d + n2 :]
    r = gl + (zlo - zhi)
    on, near = (True, opt.box_estimate_rows) if opt.box_dual_estimate == "every" else (st.first, opt.slack0)
    at_lo = on & (gu[d : d + n2] <= near)
    at_hi = on & (gu[d + n2 :] <= near)
    zlo = jnp.where(at_lo, jnp.maximum(zlo, r), zlo)
    zhi = jnp.where(at_hi, jnp.maximum(zhi, -r), zhi)
    return jnp.concatenate([st.z[:d], zlo, zhi]), r - (zlo - zhi)


def _linearized(pb: _Problem, st: _State) -> Linearized:
    """The first part of an iteration: the model at the iterate, the end test (E_0 ≤ tol)
    and the barrier rule's μ (the monotone rule's, or Mehrotra's probing). The rest of the
    iteration takes its duals from the result's ``z`` (:func:`at_duals`)."""
    opt = pb.opt
    f0, gu, gl, model = pb.linearize(st.u, st.z)
    z = st.z
    if opt.box_dual_estimate not in CHOICES["box_dual_estimate"]:
        raise ValueError(
            f"Options.box_dual_estimate {opt.box_dual_estimate!r}: expected one of "
            + ", ".join(CHOICES["box_dual_estimate"])
        )
    if opt.box_dual_estimate != "off":
        z, gl = _estimated_box_duals(pb, st, gu, gl)
    done, mu = jnp.asarray(False), st.mu
    if opt.mu_strategy in ("monotone", "probing"):
        done = pb.kkt_error(gl, gu, st.s, z, 0.0) <= opt.tol
        mu = _monotone_mu(pb, gl, gu, st.s, z, mu)
    if opt.mu_strategy == "probing":
        mu = _probing_mu(pb, model, gu, st._replace(z=z), mu)
    return Linearized(f0, gu, gl, model, mu, done, z)


def at_duals(st: _State, lin: Linearized) -> _State:
    """The iterate with the duals of its iteration (:attr:`Linearized.z`)."""
    return st._replace(z=lin.z)


# The probing rule's largest μ: mu0_grown's, the largest a solve starts from.
PROBING_MU_MAX = 0.3


def _probing_mu(pb: _Problem, model, gu, st: _State, fallback):
    """Mehrotra's probing: the affine-scaling step (μ = 0) from the same system (a second
    Riccati recursion), the mean complementarity it would reach at its fractions to the
    boundary, and μ = σ·sᵀz/m with σ = min((μ_aff / μ_now)³, 100) (IPOPT's
    mu_oracle=probing), within [mu_min, PROBING_MU_MAX]; ``fallback`` where the system is
    indefinite. The Riccati solver only."""
    opt = pb.opt
    if opt.linear_solver != "riccati":
        raise ValueError("Options.mu_strategy 'probing': needs linear_solver 'riccati'")
    s, z = st.s, st.z
    sys = pb.riccati_system(model, gu, s, z, 0.0)
    _, ds, _ = pb.riccati_finish(model, gu, s, sys, sys.K, sys.k)
    dz = _dual_step(s, z, ds, 0.0)
    ap, ad = _to_boundary(s, ds, 1.0), _to_boundary(z, dz, 1.0)
    now = jnp.mean(s * z)
    aff = jnp.mean((s + ap * ds) * (z + ad * dz))
    sigma = jnp.minimum((aff / now) ** 3, 100.0)
    mu = jnp.clip(sigma * now, opt.mu_min, PROBING_MU_MAX)
    return jnp.where(sys.definite & jnp.isfinite(mu), mu, fallback)


def _iteration(pb: _Problem, st: _State):
    """One interior-point iteration: the next iterate, and (step length taken, accepted)."""
    return _newton_stepped(pb, st, _linearized(pb, st))


def _newton_stepped(pb: _Problem, st: _State, lin: Linearized):
    """The rest of an iteration from its start ``lin``: the Newton step, then :func:`_stepped`."""
    st = at_duals(st, lin)
    return _stepped(pb, st, lin, pb.step(lin.model, lin.gu, st.u, st.s, st.z, lin.mu))


class Trial(NamedTuple):
    """What an iteration's trial points need once its Newton step is known (:func:`_trial`)."""

    du: jax.Array  # the Newton step in the controls
    ds: jax.Array  # and in the slacks
    dz: jax.Array  # and in the duals
    a_s: jax.Array  # the fraction to the boundary of the slacks
    a_z: jax.Array  # and of the duals
    nu: jax.Array  # the merit weight of this iteration
    m0: jax.Array  # the merit at the iterate


def _dual_step(s, z, ds, mu):
    """The duals' Newton step from the slacks' ``ds`` at barrier parameter ``mu``:
    Δz = μ/s − z − (z/s)·Δs."""
    return mu / s - z - (z / s) * ds


def _to_boundary(v, dv, tau):
    """The largest α ≤ 1 with v + α·dv ≥ (1 − τ)·v (the fraction to the boundary; 1 where
    no entry of dv is negative). Safe denominators: jnp.where differentiates both branches,
    so 1/0 must not appear."""
    return jnp.min(jnp.where(dv < 0, -tau * v / jnp.where(dv < 0, dv, -1.0), 1.0), initial=1.0)


def _trial(pb: _Problem, st: _State, lin: Linearized, step) -> Trial:
    """From an iteration's start ``lin`` and its Newton step ``step`` = (Δu, Δs, ∇f·Δu)
    (:meth:`_Problem.step`): the merit weight, the duals' step, the fraction to the
    boundary and the merit at the iterate."""
    opt = pb.opt
    s, z, nu = st.s, st.z, st.nu
    mu = lin.mu
    du, ds, slope = step
    nu = jnp.maximum(nu, jax.lax.stop_gradient(_merit_weight(pb, s, z, mu, lin.gu, slope, ds)))
    dz = _dual_step(s, z, ds, mu)
    a_s, a_z = _to_boundary(s, ds, opt.tau), _to_boundary(z, dz, opt.tau)
    m0 = pb.merit(lin.f0, lin.gu, s, mu, nu)
    return Trial(du, ds, dz, jnp.clip(a_s, 0.0, 1.0), jnp.clip(a_z, 0.0, 1.0), nu, m0)


def _candidate(pb: _Problem, st: _State, mu, tr: Trial, alpha):
    """The trial point at ``alpha`` times the fraction to the boundary (barrier parameter
    ``mu``): (u, s, merit), the merit +inf where it is not finite."""
    a = alpha * tr.a_s
    un = st.u + a * tr.du
    # slack reset: a row satisfied beyond its linearisation (a convex distance's
    # linearisation underestimates it) takes its slack up to its value, which lowers
    # both the barrier and the residual; without it the curvature of a constraint far
    # from active makes the ℓ1 residual reject the steps that decrease the cost
    fn, gn = pb.f_and_g(un)
    sn = jnp.maximum(st.s + a * tr.ds, gn) if pb.opt.slack_reset else st.s + a * tr.ds
    m = pb.merit(fn, gn, sn, mu, tr.nu)
    return un, sn, jnp.where(jnp.isfinite(m), m, jnp.inf)


def _stepped(pb: _Problem, st: _State, lin: Linearized, step):
    """The rest of an iteration from its start ``lin`` and the Newton step
    ``step`` = (Δu, Δs, ∇f·Δu) (:meth:`_Problem.step`): the merit weight, the fraction to
    the boundary, the line search and μ: (the next iterate, (step length taken, accepted))."""
    tr = _trial(pb, st, lin, step)
    alphas = jnp.asarray(pb.opt.alphas, st.u.dtype)
    return _chosen(pb, st, lin, tr, *jax.vmap(lambda a: _candidate(pb, st, lin.mu, tr, a))(alphas))


def first_accepted(ms, m0):
    """Whether the line search's first trial point (the whole step, cut by the fraction to
    the boundary) decreases the merit: then it is the step taken (:func:`_chosen`)."""
    return ms[0] < m0


def _chosen(pb: _Problem, st: _State, lin: Linearized, tr: Trial, us, ss, ms):
    """The next iterate from the trial points (u, s, merit) at every ``Options.alphas``
    (``us``, ``ss``, ``ms``: a leading axis over them): the first where it decreases the
    merit, as IPOPT's backtracking takes the first acceptable step; otherwise the one of
    least merit, kept where that decreases the merit. Where the first decreases it the
    others are not read (:mod:`vhmpc_jax.loop.pool` evaluates them only where it does
    not). Then μ: (the next iterate, (step length taken, accepted))."""
    opt = pb.opt
    u, s, z, mu, done = st.u, st.s, st.z, lin.mu, lin.done
    b = jnp.where(first_accepted(ms, tr.m0), 0, jnp.argmin(ms))
    keep = ms[b] < tr.m0
    alpha = jnp.asarray(opt.alphas, u.dtype)[b]
    u = jnp.where(keep, us[b], u)
    s = jnp.where(keep, ss[b], s)
    z = jnp.where(keep, z + alpha * tr.a_z * tr.dz, z)
    if opt.mu_strategy == "fixed":
        mu = jnp.maximum(mu * opt.mu_factor, opt.mu_min)
        stalled = jnp.asarray(False)
    else:
        # Every trial step rejected at the final μ: the next iteration would compute the
        # same step from the same iterate (and the same merit weight), so the solve ends
        # here, as it would after any number of further iterations (E_0 stays a little
        # above tol where rounding limits the merit's decrease).
        stalled = ~keep & (mu <= opt.mu_min)
    new = _State(u, s, z, mu, tr.nu, done | stalled)
    # a converged iterate stays as it is (only its flag is set)
    new = jax.tree.map(lambda a, b: jnp.where(done, a, b), st._replace(done=done), new)
    return new, (alpha * tr.a_s, keep & ~done)


def _iterate(pb: _Problem, U0, z0, warm, zb0=None, grown=False):
    """The interior-point iterations from the warm start (U0, z0, zb0, grown): the final
    (u, s, z, μ) and the number of iterations."""
    opt = pb.opt
    st0 = _start(pb, U0, z0, warm, zb0, grown)
    if opt.mu_strategy == "fixed":
        st = jax.lax.fori_loop(0, opt.iters, lambda i, st: _iteration(pb, st)[0], st0)
        its = jnp.asarray(opt.iters)
    elif opt.mu_strategy in ("monotone", "probing"):
        # Each trip takes a step and then the model at the new iterate, whose end test
        # decides whether another trip follows: the iteration that finds E_0 ≤ tol needs no
        # Newton step (an iteration of _iteration would compute one and discard it). It
        # still counts as one of the solve's iterations, as a pass of the pool's
        # (vhmpc_jax.loop.pool) does, so that both loops report the same counts.

        def trip(c):
            k, st, lin = c
            st = _newton_stepped(pb, st, lin)[0]
            return k + 1, st, _linearized(pb, st)

        st0 = st0._replace(done=jnp.asarray(False))
        k, st, lin = jax.lax.while_loop(
            lambda c: (c[0] < opt.iters) & ~c[1].done & ~c[2].done,
            trip,
            (jnp.asarray(0), st0, _linearized(pb, st0)),
        )
        # stalled (st.done) or at the budget: no iteration found E_0 ≤ tol
        found = lin.done & ~st.done & (k < opt.iters)
        its = k + found.astype(k.dtype)
        # the duals the end test saw (the box rows' estimated: Options.box_dual_estimate),
        # as the iteration that finds E_0 ≤ tol keeps them (_chosen; the pool's lanes too)
        st = jax.tree.map(lambda a, b: jnp.where(found, a, b), at_duals(st, lin), st)
    else:
        raise ValueError(
            f"Options.mu_strategy {opt.mu_strategy!r}: expected 'fixed', 'monotone' or 'probing'"
        )
    return st.u, st.s, st.z, st.mu, its
