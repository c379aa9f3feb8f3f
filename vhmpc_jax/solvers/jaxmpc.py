"""Batched MPC in JAX: a primal-dual interior-point method on the single-shooting problem.

Notation
--------
N      : N_max, the static padded horizon; n (traced) is the horizon in use, n ≤ N
x_k    : state (3,), k = 0..N;  u_k : control (2,), k = 0..N−1;  u = vec(U) (2N,)
m_k    : stage mask, k < n; stages k ≥ n carry no cost and no constraint
t_k    : terminal mask, k == n (the terminal cost sits on x_n)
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

from typing import NamedTuple

import jax
import jax.numpy as jnp

from vhmpc_jax import problem
from vhmpc_jax.dynamics import rk4_step
from vhmpc_jax.ops import jax_ops

# Agreement with IPOPT to its tolerance needs float64 (the terminal weight 1000 against
# metre-scale errors loses float32's digits); the JAX parts of the project run in x64.
jax.config.update("jax_enable_x64", True)

OPS = jax_ops()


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


class Obstacles(NamedTuple):
    """Obstacles padded to a static capacity C (see :func:`vhmpc_jax.obstacles.pack`)."""

    codes: jax.Array  # (C,) int32
    params: jax.Array  # (C, 4)
    valid: jax.Array  # (C,) bool


class Solution(NamedTuple):
    X: jax.Array  # (N+1, 3)
    U: jax.Array  # (N, 2)
    lam: jax.Array  # (N, C) multipliers, to warm-start the next solve
    cost: jax.Array  # () the MPC objective (without penalty terms)
    violation: jax.Array  # () largest constraint violation over active stages, m
    ok: jax.Array  # () bool: a finite solution (the violation is reported, not judged, here)


def step(w: Weights, x, u):
    return rk4_step(OPS, x, u, w.period)


def rollout(w: Weights, x0, U):
    """States (N+1, 3) of the RK4 rollout of controls U (N, 2) from x0."""

    def body(x, u):
        x1 = step(w, x, u)
        return x1, x1

    _, xs = jax.lax.scan(body, x0, U)
    return jnp.concatenate([x0[None], xs])


def stage_constraints(w: Weights, obs: Obstacles, x, u):
    """c_j(x, u) for every obstacle slot (C,): the problem's constraint at x_{k+1} = RK4(x, u)."""
    x1 = step(w, x, u)

    def one(code, params):
        return problem.obstacle_constraint(OPS, code, params, x, x1, w.radius, w.gamma)

    return jax.vmap(one)(obs.codes, obs.params)


def masks(n, n_max: int):
    k = jnp.arange(n_max)
    return (k < n), (jnp.arange(n_max + 1) == n)


def objective(w: Weights, X, U, goal, n):
    """The MPC cost of :mod:`vhmpc_jax.problem` over the first n stages, terminal on x_n."""
    m, t = masks(n, U.shape[0])
    stage = jax.vmap(lambda x, u: problem.stage_cost(OPS, x, u, goal, w.q, w.r))(X[:-1], U)
    term = jax.vmap(lambda x: problem.terminal_cost(OPS, x, goal, w.p))(X)
    return jnp.sum(jnp.where(m, stage, 0.0)) + jnp.sum(jnp.where(t, term, 0.0))


def constraint_values(w: Weights, obs: Obstacles, X, U, n):
    """Constraint values (N, C) and their activity mask (stage < n and slot valid)."""
    c = jax.vmap(lambda x, u: stage_constraints(w, obs, x, u))(X[:-1], U)
    m, _ = masks(n, U.shape[0])
    return c, m[:, None] & obs.valid[None, :]


class Derivatives(NamedTuple):
    """First and second derivatives of the single-shooting problem at one control sequence."""

    c: jax.Array  # (N·C,) constraint values, inactive rows set to 1 (always satisfied)
    J: jax.Array  # (N·C, 2N) their Jacobian, inactive rows 0
    f: jax.Array  # () the objective
    grad_f: jax.Array  # (2N,)
    hess_l: jax.Array  # (2N, 2N) Hessian of f − zᵀc, the Lagrangian's


def derivatives(w: Weights, obs: Obstacles, x0, goal, n, U, z) -> Derivatives:
    """Stage-wise derivatives of the problem at U, the multipliers z (N, C) in the Lagrangian.

    Differentiating through the whole rollout (``jax.jacfwd``/``jax.hessian`` of f and c)
    costs one rollout per control; the problem's stage structure gives the same numbers
    from per-stage derivatives of (x_k, u_k) ↦ (RK4, c_k, ℓ_k), each with 5 inputs:

    - sensitivities S_k = ∂x_k/∂u by S_0 = 0, S_{k+1} = A_k S_k + B_k E_k (E_k selects u_k),
      and Z_k = [S_k; E_k], so the constraint Jacobian is ∂c_k/∂(x,u) · Z_k;
    - the adjoint p_N = t_N ∇φ(x_N), p_k = ∇_x ℓ^L_k + t_k ∇φ(x_k) + A_kᵀ p_{k+1}, with
      ℓ^L_k = m_k ℓ_k − z_k·c_k, gives ∇_{u_k}(f − zᵀc) = ∇_u ℓ^L_k + B_kᵀ p_{k+1};
    - the exact Hessian of the Lagrangian in the controls is
      Σ_k Z_kᵀ ∇²(ℓ^L_k + p_{k+1}·RK4)(x_k, u_k) Z_k + S_nᵀ ∇²φ S_n.
    """
    N = U.shape[0]
    C = obs.codes.shape[0]
    m, t = masks(n, N)
    act = m[:, None] & obs.valid[None, :]
    zm = jnp.where(act, z, 0.0)
    X = rollout(w, x0, U)
    Y = jnp.concatenate([X[:-1], U], axis=1)  # (N, 5)

    def parts(y):
        x, u = y[:3], y[3:]
        return step(w, x, u), stage_constraints(w, obs, x, u), problem.stage_cost(OPS, x, u, goal, w.q, w.r)

    def terminal(x):
        return problem.terminal_cost(OPS, x, goal, w.p)

    c = jax.vmap(lambda y: parts(y)[1])(Y)  # (N, C)
    Fy, Cy, Ly = jax.vmap(jax.jacfwd(parts))(Y)  # (N,3,5), (N,C,5), (N,5)
    phi_x = jax.vmap(jax.grad(terminal))(X)  # (N+1, 3)
    ly = m[:, None] * Ly - jnp.einsum("kc,kcy->ky", zm, Cy)  # ∇ℓ^L_k (N, 5)
    A, B = Fy[:, :, :3], Fy[:, :, 3:]

    def back(p_next, inp):
        a, lx, tk, px = inp
        return lx + tk * px + a.T @ p_next, p_next

    _, p_next = jax.lax.scan(back, t[-1] * phi_x[-1], (A, ly[:, :3], t[:-1], phi_x[:-1]), reverse=True)
    grad_l = (ly[:, 3:] + jnp.einsum("kij,ki->kj", B, p_next)).reshape(-1)

    def stage_lagrangian(y, mk, zk, pk):
        f1, ck, lk = parts(y)
        return mk * lk - jnp.dot(zk, ck) + jnp.dot(pk, f1)

    H = jax.vmap(jax.hessian(stage_lagrangian))(Y, m.astype(Y.dtype), zm, p_next)  # (N, 5, 5)
    E = jnp.eye(2 * N, dtype=Y.dtype).reshape(N, 2, 2 * N)

    def fwd(S, inp):
        a, b, e = inp
        return a @ S + b @ e, S

    S_last, S = jax.lax.scan(fwd, jnp.zeros((3, 2 * N), Y.dtype), (A, B, E))
    Z = jnp.concatenate([S, E], axis=1)  # (N, 5, 2N)
    S_all = jnp.concatenate([S, S_last[None]])  # (N+1, 3, 2N)
    S_t = jnp.einsum("k,kij->ij", t.astype(Y.dtype), S_all)
    x_t = t.astype(Y.dtype) @ X
    hess = jnp.einsum("kyi,kyj->ij", Z, jnp.einsum("kyz,kzj->kyj", H, Z))
    hess = hess + S_t.T @ jax.hessian(terminal)(x_t) @ S_t
    J = jnp.where(act[:, :, None], jnp.einsum("kcy,kyj->kcj", Cy, Z), 0.0).reshape(N * C, 2 * N)
    grad_f = grad_l + J.T @ zm.reshape(-1)
    f = objective(w, X, U, goal, n)
    return Derivatives(jnp.where(act, c, 1.0).reshape(-1), J, f, grad_f, hess)


class Options(NamedTuple):
    """Static settings of the primal-dual interior-point solver (:func:`solve`)."""

    n_max: int = 20
    iters: int = 30
    mu0: float = 1e-2
    mu_factor: float = 0.5
    mu_min: float = 1e-9
    slack0: float = 1e-3  # a violated constraint starts from this slack
    tau: float = 0.995  # fraction to the boundary
    nu: float = 1e4  # weight of the constraint residual in the line-search merit
    reg: float = 1e-6
    reg_indefinite: float = 10.0
    alphas: tuple[float, ...] = (1.0, 0.5, 0.25, 0.1, 0.02)


def solve(w: Weights, obs: Obstacles, x0, goal, n, U0, z0, opt: Options | None = None) -> Solution:
    """Primal-dual interior point on the single-shooting problem (IPOPT's method, condensed).

    Inequalities g(u) ≥ 0 are the obstacle/CBF constraints of active stages and the input
    box; each gets a slack s > 0 and a dual z > 0. Each iteration solves the condensed
    Newton system (∇²L + Jᵀ S⁻¹Z J) Δu = −∇f + Jᵀ(μ/s − S⁻¹Z (g − s)) with the Lagrangian's
    exact Hessian (eigenvalues floored), keeps s, z inside by the fraction-to-boundary
    rule, picks the best of several steps on an ℓ1 merit, and lowers μ geometrically.
    ``z0`` (N, C) warm-starts the obstacle duals (the bound duals restart at μ/s).
    """
    opt = opt or Options()
    N = U0.shape[0]
    nu_ = 2 * N
    lo = jnp.tile(w.u_min, N)
    hi = jnp.tile(w.u_max, N)
    m, _ = masks(n, N)
    act = (m[:, None] & obs.valid[None, :]).reshape(-1)

    def f(u):
        U = u.reshape(N, 2)
        return objective(w, rollout(w, x0, U), U, goal, n)

    def g(u):
        U = u.reshape(N, 2)
        c, _ = constraint_values(w, obs, rollout(w, x0, U), U, n)
        c = jnp.where(act, c.reshape(-1), 1.0)  # inactive rows: constant, always satisfied
        return jnp.concatenate([c, u - lo, hi - u])

    u = jnp.clip(U0.reshape(-1), lo, hi)
    g0 = g(u)
    s = jnp.maximum(g0, opt.slack0)
    zc = jnp.where(act, z0.reshape(-1), 0.0)
    z = jnp.concatenate([zc, jnp.zeros(2 * nu_)])
    z = jnp.maximum(z, opt.mu0 / s)
    mu = jnp.asarray(opt.mu0, u.dtype)
    d_rows = N * obs.codes.shape[0]
    eye = jnp.eye(nu_, dtype=u.dtype)

    def merit(u, s, mu):
        return f(u) - mu * jnp.sum(jnp.log(s)) + opt.nu * jnp.sum(jnp.abs(g(u) - s))

    def body(i, carry):
        u, s, z, mu = carry
        d = derivatives(w, obs, x0, goal, n, u.reshape(N, 2), z[:d_rows].reshape(N, -1))
        gu = jnp.concatenate([d.c, u - lo, hi - u])
        J = jnp.concatenate([d.J, eye, -eye])
        grad_f = d.grad_f
        W = d.hess_l  # the bound rows are linear: no Hessian term from their duals
        sig = z / s
        K = W + J.T @ (sig[:, None] * J)
        # Inertia correction: an indefinite system (far from a solution, e.g. from a cold
        # start at v = 0) is shifted well into the positive definite range, a damped step;
        # a positive definite one only by a small floor, keeping Newton's convergence.
        # The shift is a safeguard, not part of the solution map: no gradient through it
        # (eigvalsh's derivative is undefined at the repeated eigenvalues of padded stages).
        lmin = jax.lax.stop_gradient(jnp.linalg.eigvalsh(K)[0])
        shift = jnp.where(lmin < 0.0, opt.reg_indefinite - lmin, jnp.maximum(0.0, opt.reg - lmin))
        K = K + shift * eye
        rhs = -grad_f + J.T @ (mu / s - sig * (gu - s))
        du = jnp.linalg.solve(K, rhs)
        ds = J @ du + (gu - s)
        dz = mu / s - z - sig * ds
        # fraction to the boundary for s and z
        # Safe denominators: jnp.where differentiates both branches, so 1/0 must not appear.
        a_s = jnp.min(jnp.where(ds < 0, -opt.tau * s / jnp.where(ds < 0, ds, -1.0), 1.0), initial=1.0)
        a_z = jnp.min(jnp.where(dz < 0, -opt.tau * z / jnp.where(dz < 0, dz, -1.0), 1.0), initial=1.0)
        a_s = jnp.clip(a_s, 0.0, 1.0)
        a_z = jnp.clip(a_z, 0.0, 1.0)

        def cand(alpha):
            a = alpha * a_s
            un, sn = u + a * du, s + a * ds
            return un, sn, merit(un, sn, mu)

        us, ss, ms = jax.vmap(cand)(jnp.asarray(opt.alphas, u.dtype))
        ms = jnp.where(jnp.isfinite(ms), ms, jnp.inf)
        b = jnp.argmin(ms)
        m0 = d.f - mu * jnp.sum(jnp.log(s)) + opt.nu * jnp.sum(jnp.abs(gu - s))
        keep = ms[b] < m0
        alpha = jnp.asarray(opt.alphas, u.dtype)[b]
        u = jnp.where(keep, us[b], u)
        s = jnp.where(keep, ss[b], s)
        z = jnp.where(keep, z + alpha * a_z * dz, z)
        mu = jnp.maximum(mu * opt.mu_factor, opt.mu_min)
        return u, s, z, mu

    u, s, z, mu = jax.lax.fori_loop(0, opt.iters, body, (u, s, z, mu))
    U = u.reshape(N, 2)
    X = rollout(w, x0, U)
    c, actm = constraint_values(w, obs, X, U, n)
    violation = jnp.max(jnp.where(actm, jnp.maximum(-c, 0.0), 0.0), initial=0.0)
    cost = objective(w, X, U, goal, n)
    lam = jnp.where(actm, z[: N * c.shape[1]].reshape(N, -1), 0.0)
    ok = jnp.all(jnp.isfinite(U)) & jnp.isfinite(cost)
    return Solution(X, U, lam, cost, violation, ok)
