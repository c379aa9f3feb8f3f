"""The bench's pool with and without one code change, timed in turn in one process
(docs/jax.md).

    python -m experiments.pool_ab --variant products [--batch 2000]
                                  [--order base,new,new,base,base,new] [--ipopt-check K]
                                  [--evaluator] [--out DIR]

The machines these figures come from change speed by up to 1.5x within the hour, and two
bench runs one after the other differ by that much: a change of 10 % is not seen that
way. Here the bench's population at ``--batch`` (drawn as ``python -m vhmpc_jax.bench``
draws it) runs through two sharing pools compiled in the one process, ``base`` (the code
as it was before the change) and ``new`` (as it is), in ``--order``; each run's wall
time, episodes/s and work (interior-point iterations per episode, lane passes, passes
per device) are printed and written to ``pool_ab.json`` under ``--out``, with the best
and the mean of ``new`` over ``base``, and which fields of the two first calls' Traces
are equal to the bit (``same_fields``; the largest difference of the others). With
``--ipopt-check K`` (for a variant that changes outcomes) the IPOPT reference then runs
the K episodes whose base and new paths part most, and each one's Hausdorff distance
to IPOPT's path under both is printed (``ipopt_check``). Both pools are unclassed at
:func:`vhmpc_jax.loop.pool.default_lanes`; with ``--evaluator`` both take the layout the
bench and the tuner's evaluator take (:func:`vhmpc_jax.loop.pool.evaluator_layout`:
horizon classes at batch 2000). Variants (``--variant``):

- ``products``: ``base`` multiplies the small matrices of the loops over the stages (the
  Riccati recursions, the LQ forward pass, the stage model's adjoint) with ``@`` (one dot
  kernel each), ``new`` with :func:`vhmpc_jax.solvers.jaxmpc._mm`.
- ``trig``: ``base`` takes sin and cos from ``jnp.sin``/``jnp.cos`` (the C library's),
  ``new`` from :mod:`vhmpc_jax.trig` (:func:`experiments.profile_pool.libm_trig`).
- ``correction``: ``base`` runs the inertia correction in one round of gathered lanes
  where they fit and in every lane otherwise (:func:`all_or_gathered`), ``new`` in as
  many rounds of gathered lanes as it takes (:func:`vhmpc_jax.loop.pool.corrected`),
  both at the current width (:func:`vhmpc_jax.loop.pool.correction_width`: 2 of 64 lanes
  since 2026-12-21, 8 of 64 when docs/jax.md's figures for this variant were taken).
- ``curvature``: ``base`` takes RK4's Jacobian and its curvature in a stage Hessian in
  all five of y_k = (x_k, u_k), as before 2026-12-20's fifth session; ``new`` is the
  code as it is (since 2026-12-20's sixth session with the ``derivatives`` change too; the figures of
  docs/speed.md's "RK4's curvature in three directions" compare it with 3b8c56d's code).
- ``derivatives``: ``base`` takes RK4's Jacobian in five directions and the weighted
  step's Hessian in (θ, v, ω) apart from it, ``new`` both from one forward-over-forward
  pass in (θ, v, ω) (:func:`vhmpc_jax.solvers.jaxmpc._rk4_derivatives`).
- ``trials``: ``base`` takes the line search's trial point of least merit and evaluates
  all of them in every lane; ``new`` takes the first that decreases the merit and
  evaluates the others only in the lanes where it does not
  (:func:`vhmpc_jax.loop.pool.other_trials`).
- ``width``: ``base`` runs the inertia correction in one lane in 8 of a pass's (as
  before 2026-12-21), ``new`` in one in :data:`vhmpc_jax.loop.pool.CORRECTION_SHARE`.
- ``lanes``: ``base`` runs up to 128 lanes per device, ``new`` up to
  :data:`vhmpc_jax.loop.pool.CPU_LANES_MAX` (64; at batch 2000 the pool's widths are
  each device's 128 and 16 lanes against 64 and 8).
- ``closed_rk4`` (a candidate; here ``base`` is the one not in the code): ``base`` takes
  RK4's Jacobian and curvature in closed form (:func:`closed_form_rk4_derivatives`),
  ``new`` by forward-over-forward AD as the code does (of the written-out step since
  2026-12-24, ``rk4_form``, in two directions since that day's second session,
  ``unit_speed``); a mean above 1 would favour the closed form.
- ``rk4_form``: ``base`` steps the model by the classic four-stage RK4, ``new`` by
  :func:`vhmpc_jax.dynamics.unicycle_rk4_step`, the same map written out (both
  differentiated by AD).
- ``unit_speed``: ``base`` takes RK4's Jacobian and curvature by forward-over-forward AD
  of the step in three directions (θ, v, ω), as before 2026-12-24's second session
  (:func:`three_direction_rk4_derivatives`), ``new`` in two, (θ, ω) at v = 1, as the code
  does (:func:`vhmpc_jax.solvers.jaxmpc._rk4_derivatives`).
- ``prefix_rollout`` (a candidate, likewise): ``base`` computes the rollout as prefix sums
  of the step's headings and increments (:func:`prefix_sum_rollout`), ``new`` as the
  code's loop over the stages.
- ``ends``: ``base`` runs the ends of control steps in every lane of a pass where one
  ends (``pool.ENDS_SHARE=1``), ``new`` gathered into a quarter of the lanes
  (:func:`vhmpc_jax.loop.pool.ends_width`).
- ``loads``: ``base`` starts a loaded lane's first step in every lane
  (``pool.load_width`` = all lanes), ``new`` in the gathered lanes
  (:func:`vhmpc_jax.loop.pool.load_width`).
- ``position_hessian``: ``base`` takes the stage model's clearance Hessians forward over
  reverse (``jax.hessian``), as before 2026-12-24's seventh session; ``new`` forward over
  forward (:func:`vhmpc_jax.solvers.jaxmpc._position_hessian`).
- ``kinds``: ``base`` evaluates both obstacle distances in every slot and selects one by
  its code (``Static.obstacle_kind=None``), ``new`` the training scenario's one kind, the
  box's (as the bench's setup sets it).
- ``plain``: ``base`` computes the CBF term's clearance at x_k, which γ = 1 multiplies by
  zero (``Static.plain_only=False``), ``new`` leaves it out (as the bench's setup does).
- ``grown``: ``base`` starts a solve after a lengthened horizon from the warm starts' μ
  (``Options.mu0_grown=None``), ``new`` from ``Options.mu0_grown`` (0.3).
- ``barrier``: ``base`` is the solver before 2026-12-24's third session: a warm start's
  box duals restarted at μ/s and left to the Newton steps (``Options.box_dual_estimate
  ="off"``) and IPOPT's barrier_tol_factor (``kappa_eps=10``); ``new`` estimates the box
  rows' duals (at every iterate, the default) and lowers μ once E_μ ≤ 100 μ.
- ``box_every``: ``base`` estimates the box rows' duals at a warm start's first iterate
  only (``Options.box_dual_estimate="first"``), ``new`` at every iterate (the default).
- ``recall``: ``base`` starts every lengthened-horizon solve from the previous plan
  shifted, its grown stages at rest (``Options.recall_tol=None``), ``new`` from the last
  long plan where the robot is back at its state (the default, 1e-3).
- ``tolerance``: ``base`` ends a solve at E_0 ≤ 1e-6 (``Options.tol``, as before
  2026-12-24's seventh session), ``new`` at 1e-5 (the default).

The first fifteen change code (a context manager around ``base``'s tracing), the last seven
the pool's :class:`vhmpc_jax.loop.batched.Static` (:func:`base_of`).

A diagnostic, not a test.
"""

from __future__ import annotations

import argparse
import contextlib
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from experiments.profile_pool import libm_trig
from vhmpc_jax import bench, dynamics
from vhmpc_jax.io.machine import describe
from vhmpc_jax.io.results import write_json
from vhmpc_jax.loop import batched, pool
from vhmpc_jax.solvers import jaxmpc


@contextlib.contextmanager
def dot_products():
    """Within: the recursions trace their small products as ``a @ b`` (as before ``_mm``)."""
    saved = jaxmpc._mm
    jaxmpc._mm = lambda a, b: a @ b
    try:
        with jaxmpc.fresh_traces():  # the jitted recursions traced anew, with these products
            yield
    finally:
        jaxmpc._mm = saved


def all_or_gathered(every, system, plain, need):
    """:func:`vhmpc_jax.loop.pool.corrected` as it was before 2026-12-20: the lanes in need
    gathered into one round of :func:`pool.correction_width` lanes where they fit, else
    the correction in every lane (a second copy of it in the program)."""
    L = need.shape[0]
    W = pool.correction_width(L)
    if W >= L:
        return jax.lax.cond(jnp.any(need), lambda: every(*system), lambda: plain)

    def gathered():
        at = jnp.nonzero(need, size=W, fill_value=L)[0]
        Kw, kw = every(*(a[jnp.minimum(at, L - 1)] for a in system))
        return plain[0].at[at].set(Kw, mode="drop"), plain[1].at[at].set(kw, mode="drop")

    def either():
        return jax.lax.cond(jnp.sum(need) <= W, gathered, lambda: every(*system))

    # the pool then skipped the correction in the passes where no lane needed it
    return jax.lax.cond(jnp.any(need), either, lambda: plain)


def separate_derivatives(dyn, y):
    """:func:`vhmpc_jax.solvers.jaxmpc._rk4_derivatives` as it was before 2026-12-20's sixth session: RK4's
    Jacobian by ``jax.jacfwd`` in all five of y_k, and no second derivatives (the stage
    Hessian then takes the weighted step's Hessian, :func:`curvature_in_three` or
    :func:`curvature_in_five`)."""
    return jax.jacfwd(dyn)(y), None


def curvature_in_three(dyn, y, D, wv):
    """:func:`vhmpc_jax.solvers.jaxmpc._rk4_curvature` as it was from 2026-12-20's fifth
    session to its sixth: the Hessian of wv · RK4 in (θ, v, ω), apart from the Jacobian."""

    def weighted(t):
        return jnp.dot(wv, dyn(jnp.concatenate([y[:2], t])))

    return jnp.zeros((5, 5), y.dtype).at[2:, 2:].set(jax.hessian(weighted)(y[2:]))


def curvature_in_five(dyn, y, D, wv):
    """:func:`vhmpc_jax.solvers.jaxmpc._rk4_curvature` as it was before 2026-12-20's fifth
    session: the Hessian of wv · RK4 in all five of y_k."""
    return jax.hessian(lambda v: jnp.dot(wv, dyn(v)))(y)


@contextlib.contextmanager
def patched(**functions):
    """Within: jaxmpc's functions named by the keywords replaced, traced anew."""
    saved = {name: getattr(jaxmpc, name) for name in functions}
    for name, fn in functions.items():
        setattr(jaxmpc, name, fn)
    try:
        with jaxmpc.fresh_traces():
            yield
    finally:
        for name, fn in saved.items():
            setattr(jaxmpc, name, fn)


def closed_form_rk4_derivatives(dyn, y):
    """A candidate for :func:`vhmpc_jax.solvers.jaxmpc._rk4_derivatives`, not in the code:
    the unicycle's RK4 step in closed form. θ moves linearly under the held ω, so the
    step's stages 2 and 3 are one, at the angles θ, b = θ + hω/2 and c = θ + hω:
    px' = px + (h/6)·v·C, py' = py + (h/6)·v·S, θ' = θ + hω with C = cos θ + 4 cos b +
    cos c and S likewise, whose derivatives in (θ, v, ω) are written out below. The step
    h is read from ``dyn`` itself (θ' − θ at v = 0, ω = 1), so that the form needs only
    what the AD one gets. tests/test_jax.py holds it to the AD form."""
    dt = y.dtype
    h = dyn(jnp.concatenate([y[:3], jnp.asarray([0.0, 1.0], dt)]))[2] - y[2]
    th, v, om = y[2], y[3], y[4]
    angles = jnp.stack([th, th + 0.5 * h * om, th + h * om])
    sn = jaxmpc._materialized(jaxmpc.OPS.sin(angles))
    cs = jaxmpc._materialized(jaxmpc.OPS.cos(angles))
    k = h / 6.0
    C, S = cs[0] + 4 * cs[1] + cs[2], sn[0] + 4 * sn[1] + sn[2]  # the step's sums
    Cw, Sw = 2 * cs[1] + cs[2], 2 * sn[1] + sn[2]  # their ω-derivatives over h, up to sign
    Cww, Sww = cs[1] + cs[2], sn[1] + sn[2]  # and the second ones' over h²
    zero, one = jnp.zeros((), dt), jnp.ones((), dt)
    J = jnp.stack(
        [
            jnp.stack([one, zero, -k * v * S, k * C, -k * v * h * Sw]),
            jnp.stack([zero, one, k * v * C, k * S, k * v * h * Cw]),
            jnp.stack([zero, zero, one, zero, h * one]),
        ]
    )
    Dx = jnp.stack(
        [
            jnp.stack([-k * v * C, -k * S, -k * v * h * Cw]),
            jnp.stack([-k * S, zero, -k * h * Sw]),
            jnp.stack([-k * v * h * Cw, -k * h * Sw, -k * v * h * h * Cww]),
        ]
    )
    Dy = jnp.stack(
        [
            jnp.stack([-k * v * S, k * C, -k * v * h * Sw]),
            jnp.stack([k * C, zero, k * h * Cw]),
            jnp.stack([-k * v * h * Sw, k * h * Cw, -k * v * h * h * Sww]),
        ]
    )
    return J, jnp.stack([Dx, Dy, jnp.zeros((3, 3), dt)])


def three_direction_rk4_derivatives(dyn, y):
    """:func:`vhmpc_jax.solvers.jaxmpc._rk4_derivatives` as it was before 2026-12-24's
    second session: RK4's Jacobian and second derivatives from one forward-over-forward
    pass of the step in the three directions (θ, v, ω) (the position's columns [I₂; 0]).
    tests/test_jax.py holds it to the code's two-direction pass."""

    def moved(t):
        return dyn(jnp.concatenate([y[:2], t]))

    def jacobian(t):
        J = jax.jacfwd(moved)(t)
        return J, J

    D, J = jax.jacfwd(jacobian, has_aux=True)(y[2:])  # D[i, j, k] = ∂²x_{k+1,i}/∂t_j∂t_k
    return jnp.concatenate([jnp.eye(3, 2, dtype=y.dtype), J], axis=1), D


def prefix_sum_rollout(w, x0, U):
    """A candidate for :func:`vhmpc_jax.solvers.jaxmpc.rollout`, not in the code: the
    unicycle's RK4 headings and position increments depend on the heading alone, so the
    rollout is three prefix sums (each a product with a lower-triangular matrix of ones)
    and one vectorised pass of the step's increments, instead of N dependent steps. The
    increments are the step's own arithmetic; only the sums' order differs
    (tests/test_jax.py: to 1e-12 of the loop's states)."""
    N = U.shape[0]
    dt = U.dtype
    tri = jnp.tril(jnp.ones((N, N), dt))
    # the step's heading and increments, from the shared step at each stage's heading
    dth = jax.vmap(lambda u: jaxmpc.step(w, jnp.zeros(3, dt), u)[2])(U)
    th = jnp.concatenate([x0[2:], x0[2] + tri @ dth])
    zero = jnp.zeros((), dt)
    inc = jax.vmap(lambda t, u: jaxmpc.step(w, jnp.stack([zero, zero, t]), u)[:2])(th[:-1], U)
    pos = x0[:2] + tri @ inc
    return jnp.concatenate([x0[None], jnp.concatenate([pos, th[1:, None]], axis=1)])


@contextlib.contextmanager
def classic_rk4():
    """Within: the model's step as the classic four-stage RK4 (:func:`vhmpc_jax.dynamics.rk4_step`),
    as before 2026-12-24, in the JAX solver and the JAX loop's plant."""

    def classic(ops, x, u, dt):
        return dynamics.rk4_step(ops, x, u, dt)

    saved = batched.unicycle_rk4_step
    batched.unicycle_rk4_step = classic
    try:
        with patched(unicycle_rk4_step=classic):
            yield
    finally:
        batched.unicycle_rk4_step = saved


def closed_form_rk4():
    """Within: RK4's Jacobian and curvature from :func:`closed_form_rk4_derivatives`."""
    return patched(_rk4_derivatives=closed_form_rk4_derivatives)


def three_directions():
    """Within: RK4's Jacobian and curvature from :func:`three_direction_rk4_derivatives`."""
    return patched(_rk4_derivatives=three_direction_rk4_derivatives)


def prefix_sums():
    """Within: the rollout as :func:`prefix_sum_rollout`."""
    return patched(rollout=jax.jit(prefix_sum_rollout))


def five_direction_curvature():
    """Within: RK4's Jacobian and curvature in the stage models as before 2026-12-20's fifth
    session (:func:`separate_derivatives`, :func:`curvature_in_five`)."""
    return patched(_rk4_derivatives=separate_derivatives, _rk4_curvature=curvature_in_five)


def separate_rk4_derivatives():
    """Within: RK4's Jacobian and curvature in the stage models as before 2026-12-20's sixth session: the
    Jacobian in five directions, the Hessian of the weighted step apart from it."""
    return patched(_rk4_derivatives=separate_derivatives, _rk4_curvature=curvature_in_three)


@contextlib.contextmanager
def every_trial_point():
    """Within: the line search as before 2026-12-20's sixth session: the trial point of
    least merit (:func:`jaxmpc.first_accepted` never true), every trial point evaluated in
    every lane (:func:`vhmpc_jax.loop.pool.other_trials` without the gathering)."""
    saved = jaxmpc.first_accepted, pool.other_trials
    jaxmpc.first_accepted = lambda ms, m0: jnp.zeros(jnp.shape(m0), bool)
    pool.other_trials = lambda fn, args, fill, need: fn(*args)
    try:
        yield
    finally:
        jaxmpc.first_accepted, pool.other_trials = saved


@contextlib.contextmanager
def two_corrections():
    """Within: the pool's inertia correction as :func:`all_or_gathered`."""
    saved = pool.corrected
    pool.corrected = all_or_gathered
    try:
        yield
    finally:
        pool.corrected = saved


def reverse_position_hessians():
    """Within: the stage model's clearance Hessians by ``jax.hessian`` (forward over
    reverse, as before 2026-12-24's seventh session)."""
    return patched(_position_hessian=jax.hessian)


@contextlib.contextmanager
def pool_constant(name: str, value):
    """Within: :mod:`vhmpc_jax.loop.pool`'s module constant ``name`` set to ``value`` (read
    when a pass is traced, or a runner's lanes chosen)."""
    saved = getattr(pool, name)
    setattr(pool, name, value)
    try:
        yield
    finally:
        setattr(pool, name, saved)


def wider_correction():
    """Within: the pool's inertia correction in one lane in 8 (as before 2026-12-21), not
    :data:`vhmpc_jax.loop.pool.CORRECTION_SHARE`."""
    return pool_constant("CORRECTION_SHARE", 8)


def wider_pools():
    """Within: up to 128 lanes per device (:data:`vhmpc_jax.loop.pool.CPU_LANES_MAX`: 64)."""
    return pool_constant("CPU_LANES_MAX", 128)


def timed_run(runner, params, batch: int, name: str) -> dict:
    """One timed run of a pool runner (:func:`pool.make_pool_runner`, compiled) over the
    population ``params`` of ``batch`` episodes: its wall time, episodes/s and work,
    printed and returned under ``name``."""
    t0 = time.perf_counter()
    trace, ran = runner(params, batch, stats=True)
    wall = time.perf_counter() - t0
    its = np.asarray(trace.iterations)
    run = {
        "code": name,
        "wall_s": wall,
        "episodes_per_s": batch / wall,
        "iterations_per_episode": float(its.sum(axis=1).mean()),
        "without_goal": int((~np.asarray(trace.reached_goal)).sum()),
        "lane_passes": ran["lane_passes"],
        "passes_per_device": ran["passes_per_device"],
        "class_lane_passes_per_device": ran["class_lane_passes_per_device"],
        "class_blocked_per_device": ran["class_blocked_per_device"],
    }
    print(
        f"{name}: {wall:.2f} s, {run['episodes_per_s']:.2f} episodes/s; iterations per episode "
        f"{run['iterations_per_episode']:.2f}, {run['without_goal']} without the goal, lane passes "
        f"{run['lane_passes']}, passes per device {run['passes_per_device']}; per class busy lanes "
        f"{run['class_lane_passes_per_device']}, blocked passes {run['class_blocked_per_device']}",
        flush=True,
    )
    return run


def same_trace(a, b, label: str = "base and new") -> dict:
    """Field by field, whether two Traces are equal to the bit (NaN equal to NaN), and the
    largest absolute difference of the fields that are not (printed after ``label``)."""
    out = {"same_fields": [], "max_abs_diff": {}}
    for name in a._fields:
        x, y = np.asarray(getattr(a, name)), np.asarray(getattr(b, name))
        if np.array_equal(x, y, equal_nan=True):
            out["same_fields"].append(name)
        else:
            out["max_abs_diff"][name] = float(np.nanmax(np.abs(x.astype(float) - y.astype(float))))
    print(
        f"{label} Traces: {len(out['same_fields'])} of {len(a._fields)} fields equal to the bit"
        + (f"; differences {out['max_abs_diff']}" if out["max_abs_diff"] else ""),
        flush=True,
    )
    return out


def paths(trace) -> list[np.ndarray]:
    """Each episode's recorded positions: every solve's state and the final state (as
    :attr:`vhmpc_jax.loop.reference.Episode.points`)."""
    x, act, xf = (np.asarray(a) for a in (trace.x, trace.active, trace.x_final))
    return [np.concatenate([x[e][act[e], :2], xf[e][None, :2]]) for e in range(x.shape[0])]


def ipopt_check(robot, train, pop, a, b, count: int) -> list[dict]:
    """The IPOPT reference on the ``count`` episodes whose paths under Traces ``a`` (base)
    and ``b`` (new) are farthest apart (Hausdorff over 1 cm): each one's Hausdorff distance
    to IPOPT's path under both, and the outcomes (printed)."""
    from vhmpc_jax.loop.reference import ControllerSpec, run_episode  # CasADi
    from vhmpc_jax.metrics import hausdorff

    pa, pb = paths(a), paths(b)
    apart = np.array([hausdorff(p, q) for p, q in zip(pa, pb, strict=True)])
    order = [int(e) for e in np.argsort(-apart) if apart[e] > 0.01][:count]
    print(f"{int((apart > 0.01).sum())} episodes whose base and new paths part by more than 1 cm", flush=True)
    rows = []
    for e in order:
        th, big = pop[e]
        ep = run_episode(train, robot.with_rule(float(th), int(big)), ControllerSpec(None))
        row = {
            "episode": e,
            "threshold_m": float(th),
            "large_horizon": int(big),
            "base_vs_new_m": float(apart[e]),
            "base_vs_ipopt_m": hausdorff(pa[e], ep.points),
            "new_vs_ipopt_m": hausdorff(pb[e], ep.points),
            "ipopt_reached_goal": bool(ep.reached_goal),
            "base_reached_goal": bool(np.asarray(a.reached_goal)[e]),
            "new_reached_goal": bool(np.asarray(b.reached_goal)[e]),
            "base_infeasible_solves": int(np.asarray(a.infeasible)[e].sum()),
            "new_infeasible_solves": int(np.asarray(b.infeasible)[e].sum()),
        }
        rows.append(row)
        print(
            f"  episode {e} (threshold {th:.3f} m, largeHorizon {int(big)}): base and new "
            f"{100 * row['base_vs_new_m']:.2f} cm apart; from IPOPT's path base "
            f"{100 * row['base_vs_ipopt_m']:.2f} cm, new {100 * row['new_vs_ipopt_m']:.2f} cm; "
            f"goal IPOPT {row['ipopt_reached_goal']}, base {row['base_reached_goal']}, "
            f"new {row['new_reached_goal']}; infeasible solves base "
            f"{row['base_infeasible_solves']}, new {row['new_infeasible_solves']}",
            flush=True,
        )
    return rows


def compare(runs: list[dict]) -> dict:
    """The best and the mean wall time of the ``new`` runs over the ``base`` runs (printed;
    empty where either is missing)."""
    walls = {k: [r["wall_s"] for r in runs if r["code"] == k] for k in ("base", "new")}
    if not (walls["base"] and walls["new"]):
        return {}
    summary = {
        "new_over_base_best": min(walls["new"]) / min(walls["base"]),
        "new_over_base_mean": float(np.mean(walls["new"]) / np.mean(walls["base"])),
    }
    print(
        f"new over base (wall time): best {summary['new_over_base_best']:.3f}, "
        f"mean {summary['new_over_base_mean']:.3f}",
        flush=True,
    )
    return summary


VARIANTS = {
    "products": dot_products,
    "trig": libm_trig,
    "correction": two_corrections,
    "curvature": five_direction_curvature,
    "derivatives": separate_rk4_derivatives,
    "trials": every_trial_point,
    "width": wider_correction,
    "lanes": wider_pools,
    "closed_rk4": closed_form_rk4,
    "rk4_form": classic_rk4,
    "unit_speed": three_directions,
    "prefix_rollout": prefix_sums,
    "ends": lambda: pool_constant("ENDS_SHARE", 1),
    "loads": lambda: pool_constant("load_width", lambda lanes: lanes),
    "position_hessian": reverse_position_hessians,
}
STATIC_VARIANTS = {
    "kinds": lambda st: st._replace(obstacle_kind=None),
    "plain": lambda st: st._replace(plain_only=False),
    "grown": lambda st: st._replace(solver=st.solver._replace(mu0_grown=None)),
    "barrier": lambda st: st._replace(solver=st.solver._replace(box_dual_estimate="off", kappa_eps=10.0)),
    "box_every": lambda st: st._replace(solver=st.solver._replace(box_dual_estimate="first")),
    "recall": lambda st: st._replace(solver=st.solver._replace(recall_tol=None)),
    "tolerance": lambda st: st._replace(solver=st.solver._replace(tol=1e-6)),
}


def base_of(variant: str, st):
    """(a context manager to trace ``base`` in, ``base``'s Static) for ``variant``."""
    if variant in STATIC_VARIANTS:
        return contextlib.nullcontext(), STATIC_VARIANTS[variant](st)
    return VARIANTS[variant](), st


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m experiments.pool_ab", description=__doc__.splitlines()[0])
    ap.add_argument("--variant", choices=sorted(VARIANTS | STATIC_VARIANTS), required=True)
    ap.add_argument("--batch", type=int, default=2000)
    ap.add_argument("--order", default="base,new,new,base,base,new", help="comma-separated runs: base or new")
    ap.add_argument(
        "--ipopt-check",
        type=int,
        default=0,
        metavar="K",
        help="run the IPOPT reference on the K episodes whose base and new paths part most",
    )
    ap.add_argument(
        "--evaluator", action="store_true", help="both pools in the evaluator's layout (horizon classes)"
    )
    ap.add_argument("--out", default="runs/pool_ab")
    args = ap.parse_args(argv)
    order = args.order.split(",")
    if args.batch < 1 or set(order) - {"base", "new"}:
        ap.error(f"--batch must be >= 1 and --order a list of base and new, got {args.batch}, {args.order!r}")
    robot, train, st = bench.training_setup([])
    pop = bench.draw_population(args.batch, 0)
    params = bench.population_params(robot, train, pop)
    runners, first, traces, lanes = {}, {}, {}, {}
    if args.evaluator:
        lay = pool.evaluator_layout(args.batch, robot.horizon_min, st.n_max)
    else:
        lay = pool.Layout(pool.default_lanes(args.batch, 1), None, None)
    for name in ("base", "new"):
        # each runner traces (and compiles) at its first call, under its variant's code
        ctx, st_run = base_of(args.variant, st) if name == "base" else (contextlib.nullcontext(), st)
        with ctx:
            lanes[name] = lay.lanes
            runners[name] = pool.make_pool_runner(
                robot, st_run, lay.lanes, share=True, classes=lay.classes, class_shares=lay.class_shares
            )
            t0 = time.perf_counter()
            traces[name] = jax.block_until_ready(runners[name](params, args.batch))
            first[name] = time.perf_counter() - t0
        print(f"{name}: first call (compile and run) {first[name]:.1f} s", flush=True)
    same = same_trace(traces["base"], traces["new"])
    runs = [timed_run(runners[name], params, args.batch, name) for name in order]
    summary = compare(runs)
    checked = (
        ipopt_check(robot, train, pop, traces["base"], traces["new"], args.ipopt_check)
        if args.ipopt_check
        else []
    )
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    write_json(
        {
            "variant": args.variant,
            "batch": args.batch,
            "lanes": {k: list(v) for k, v in lanes.items()},
            "evaluator_layout": args.evaluator,
            "first_call_s": first,
            "runs": runs,
            **summary,
            **same,
            "ipopt_check": checked,
            "machine": describe(),
        },
        out / "pool_ab.json",
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
