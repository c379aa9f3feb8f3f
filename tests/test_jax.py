"""The JAX solver and closed loop: shared definitions, masks, one trace, agreement with IPOPT."""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st

from vhmpc_jax import problem
from vhmpc_jax.horizon import algorithm1, carry_over, warm_start
from vhmpc_jax.loop import batched, pool
from vhmpc_jax.loop.reference import ControllerSpec, run_episode
from vhmpc_jax.metrics import hausdorff
from vhmpc_jax.obstacles import Obstacle, pack
from vhmpc_jax.ops import NUMPY
from vhmpc_jax.solvers import jaxmpc
from vhmpc_jax.solvers.ipopt import IpoptMPC

N_MAX, CAP = 20, 4


def _obs(scenario):
    codes, params, valid = pack(scenario.obstacles, CAP)
    return jaxmpc.Obstacles(jnp.asarray(codes), jnp.asarray(params), jnp.asarray(valid))


@settings(max_examples=100, deadline=None)
@given(
    # XLA flushes subnormal floats to zero on CPU; distances that small do not occur.
    d=st.lists(st.floats(-0.5, 3.0, allow_subnormal=False), min_size=3, max_size=3),
    dp=st.lists(st.floats(-0.5, 3.0, allow_subnormal=False), min_size=3, max_size=3),
    sizes=st.lists(st.floats(0.1, 3.0), min_size=3, max_size=3),
    valid=st.lists(st.booleans(), min_size=3, max_size=3),
    k=st.floats(0.1, 2.0),
    big=st.floats(1.0, 15.0),
    last=st.booleans(),
)
def test_algorithm1_is_one_function_for_numpy_and_jax(d, dp, sizes, valid, k, big, last):
    args = [np.array(d), np.array(dp), np.array(sizes), np.array(valid)]
    ref = algorithm1(np, *args, k, big, 2, 20, last=last)
    out = jax.jit(lambda *a: algorithm1(jnp, *a, k, big, 2, 20, last=last))(*map(jnp.asarray, args))
    assert int(out) == int(ref)


@settings(max_examples=60, deadline=None)
@given(m=st.integers(1, 20), n=st.integers(1, 20), steps=st.integers(0, 1), seed=st.integers(0, 99))
def test_padded_warm_start_equals_the_references(m, n, steps, seed):
    # The padded JAX carry-over (length N_MAX, traced m) holds the reference's guess in its
    # first n entries.
    rng = np.random.default_rng(seed)
    X, U = rng.normal(size=(N_MAX + 1, 3)), rng.normal(size=(N_MAX, 2))
    from vhmpc_jax.horizon import Plan

    ref = warm_start(Plan(X[: m + 1], U[:m]), X[0], n, steps)
    Xp, Up = jax.jit(lambda X, U, m: carry_over(jnp, X, U, m, N_MAX, steps))(X, U, m)
    assert np.array_equal(np.asarray(Up)[:n], ref.U)
    assert np.array_equal(np.asarray(Xp)[1 : n + 1], ref.X[1:])


@pytest.mark.parametrize("cbf", [False, True])
def test_masked_problem_equals_the_unpadded_one_for_every_horizon(evaluation, robot, cbf):
    w = batched.weights(robot, robot.cbf_gamma if cbf else 1.0)
    obs = _obs(evaluation)
    goal = np.array(evaluation.goal)
    gamma = robot.cbf_gamma if cbf else None
    rng = np.random.default_rng(5)
    U = rng.uniform(-0.5, 0.5, size=(N_MAX, 2))
    x0 = np.array([1.0, 1.0, 0.3])
    X = np.asarray(jaxmpc.rollout(w, jnp.asarray(x0), jnp.asarray(U)))
    obj = jax.jit(lambda n: jaxmpc.objective(w, jnp.asarray(X), jnp.asarray(U), jnp.asarray(goal), n))
    cons = jax.jit(lambda n: jaxmpc.constraint_values(w, obs, jnp.asarray(X), jnp.asarray(U), n))
    for n in range(2, N_MAX + 1):
        expected = sum(problem.stage_cost(NUMPY, X[k], U[k], goal, robot.q, robot.r) for k in range(n))
        expected += problem.terminal_cost(NUMPY, X[n], goal, robot.p)
        assert float(obj(n)) == pytest.approx(expected, rel=1e-12)
        c, act = map(np.asarray, cons(n))
        ref = [
            [
                problem.obstacle_constraint(
                    NUMPY, ob.kind, ob.params, X[k], X[k + 1], robot.robot_radius, gamma
                )
                for ob in evaluation.obstacles
            ]
            for k in range(n)
        ]
        assert np.allclose(c[:n, :3], ref, atol=1e-12)
        assert act[:n, :3].all() and not act[n:].any() and not act[:, 3].any()


@functools.cache  # one pair of jitted functions for the robot: its compilations are reused
def _autodiff_reference(robot):
    """c, J, ∇f and the Lagrangian's Hessian by differentiating through the whole rollout
    (``tau``: the relaxed horizon's temperature, static; 0 gives the hard masks). The
    obstacles and the goal are arguments: both scenarios share the compilations."""

    def ref(gamma, obs, goal, x0, n, U, z, tau):
        w = batched.weights(robot, gamma)
        m, _ = jaxmpc.masks(n, N_MAX, tau)
        act = jaxmpc.activity(m, obs.valid).reshape(-1)

        def f(u):
            Uk = u.reshape(N_MAX, 2)
            return jaxmpc.objective(w, jaxmpc.rollout(w, x0, Uk), Uk, goal, n, tau)

        def g(u):
            Uk = u.reshape(N_MAX, 2)
            c, _ = jaxmpc.constraint_values(w, obs, jaxmpc.rollout(w, x0, Uk), Uk, n, tau)
            return jnp.where(act, c.reshape(-1), 1.0)

        u, zz = U.reshape(-1), jnp.where(act, z.reshape(-1), 0.0)
        hess = jax.hessian(lambda v: f(v) - jnp.dot(zz, g(v)))(u)
        return g(u), jax.jacfwd(g)(u), f(u), jax.grad(f)(u), hess

    def fast(gamma, obs, goal, x0, n, U, z, tau):
        w = batched.weights(robot, gamma)
        return jaxmpc.derivatives(w, obs, x0, goal, n, U, z, tau)

    return jax.jit(ref, static_argnums=7), jax.jit(fast, static_argnums=7)


@settings(max_examples=40, deadline=None)
@given(
    seed=st.integers(0, 10_000),
    n=st.integers(1, N_MAX),
    cbf=st.booleans(),
    which=st.booleans(),
    relaxed=st.booleans(),
)
def test_stagewise_derivatives_equal_autodiff_through_the_rollout(
    train, evaluation, robot, seed, n, cbf, which, relaxed
):
    # The solver's Jacobian, gradient and exact Hessian come from per-stage derivatives
    # (the Hessian by the chain rule through RK4 and the clearances), the adjoint and the
    # sensitivities; they must be the derivatives of the whole problem, with hard masks
    # and relaxed ones (tolerance: float64 rounding of sums over 20 stages).
    scenario = evaluation if which else train
    ref, fast = _autodiff_reference(robot)
    obs, goal = _obs(scenario), jnp.asarray(scenario.goal)
    rng = np.random.default_rng(seed)
    x0 = jnp.asarray([rng.uniform(0.5, 6.0), rng.uniform(0.5, 6.0), rng.uniform(-3, 3)])
    U = jnp.asarray(rng.uniform(-0.6, 0.6, size=(N_MAX, 2)))
    z = jnp.asarray(rng.uniform(0.0, 5.0, size=(N_MAX, CAP)))
    gamma = robot.cbf_gamma if cbf else 1.0
    tau, nu = (0.7, n - 0.3) if relaxed else (0.0, n)
    d = fast(gamma, obs, goal, x0, nu, U, z, tau)
    want_all = ref(gamma, obs, goal, x0, nu, U, z, tau)
    for got, want in zip((d.c, d.J, d.f, d.grad_f, d.hess_l), want_all, strict=True):
        scale = 1.0 + float(jnp.max(jnp.abs(want)))
        assert float(jnp.max(jnp.abs(got - want))) <= 1e-12 * scale


@pytest.mark.parametrize("candidate", ["closed_form_rk4_derivatives", "three_direction_rk4_derivatives"])
@pytest.mark.parametrize("period", [0.1, 0.37])
def test_pool_abs_rk4_derivative_candidates_equal_the_solvers(robot, period, candidate):
    # experiments.pool_ab's closed_rk4 candidate writes the unicycle's RK4 derivatives out
    # by hand, and its unit_speed base differentiates the step in three directions (θ, v, ω)
    # where the code (jaxmpc._rk4_derivatives) takes two at v = 1; the comparisons mean
    # something only if both compute what the code does, and each holds the other: on 500 drawn
    # stages (any heading, controls beyond the box, two periods), the Jacobian and the
    # second derivatives agree to float64 rounding (1e-13 of their scale).
    from experiments import pool_ab

    cand = getattr(pool_ab, candidate)
    w = batched.weights(robot, 1.0)._replace(period=jnp.asarray(period))

    def dyn(y):
        return jaxmpc.step(w, y[:3], y[3:], jaxmpc.DERIV_OPS)

    rng = np.random.default_rng(7)
    ys = jnp.asarray(
        np.column_stack(
            [rng.uniform(-5, 5, 500), rng.uniform(-5, 5, 500), rng.uniform(-7, 7, 500)]
            + [rng.uniform(-2, 2, 500), rng.uniform(-6, 6, 500)]
        )
    )
    both = jax.jit(jax.vmap(lambda y: (jaxmpc._rk4_derivatives(dyn, y), cand(dyn, y))))
    (F, D), (Fc, Dc) = both(ys)
    for got, want in ((Fc, F), (Dc, D)):
        scale = 1.0 + float(jnp.max(jnp.abs(want)))
        assert float(jnp.max(jnp.abs(got - want))) <= 1e-13 * scale


def test_pool_abs_prefix_sum_rollout_equals_the_solvers(robot):
    # experiments.pool_ab's prefix_rollout candidate sums the shared step's headings and
    # increments as prefix sums; its timing means something only if its states are the
    # rollout's: on 200 drawn starts and control sequences per horizon (controls beyond
    # the box), to 1e-12 of the states' scale (the sums' order changes the rounding only).
    from experiments.pool_ab import prefix_sum_rollout

    w = batched.weights(robot, 1.0)
    rng = np.random.default_rng(11)
    for N in (1, 2, 9, N_MAX):
        x0 = jnp.asarray(rng.uniform(-5, 5, (200, 3)))
        U = jnp.asarray(rng.uniform(-2, 2, (200, N, 2)) * np.array([1.0, 3.0]))
        both = jax.jit(jax.vmap(lambda x, u: (jaxmpc.rollout(w, x, u), prefix_sum_rollout(w, x, u))))
        want, got = both(x0, U)
        assert got.shape == want.shape == (200, N + 1, 3)
        assert float(jnp.max(jnp.abs(got - want))) <= 1e-12 * (1.0 + float(jnp.max(jnp.abs(want))))


@functools.cache
def _longest_episode(recall: bool, steps: int = 90):
    """The bench population's longest episode (0.31431728 m / 18: it stalls at the box,
    Algorithm 1 lengthening its horizon every other step) through the JAX closed loop one
    step at a time (experiments.grown_solve.closed_loop), with Options.recall_tol at its
    default or off: (loop, static, steps)."""
    from experiments import grown_solve
    from vhmpc_jax import bench

    robot_b, train, stc = bench.training_setup([] if recall else ["recall_tol=none"])
    longest = np.array([[0.31431728, 18]])
    params = jax.tree.map(lambda a: a[0], bench.population_params(robot_b, train, longest))
    loop, out = grown_solve.closed_loop(robot_b, stc, params, steps=steps)
    return loop, stc, out


def test_grown_solve_replays_the_closed_loops_solves_iteration_by_iteration():
    # experiments.grown_solve prints a lengthened-horizon solve iteration by iteration with
    # the solver's own functions; what it prints is the solve only if the replay runs the
    # same iterations: on its default individual (the bench population's longest episode),
    # the replayed count of its first long lengthened-horizon solve and of a kept-horizon
    # solve equals the closed loop's, and the replay ends converged.
    from experiments import grown_solve

    loop, stc, steps = _longest_episode(True)
    its = [int(sol.iterations) for _, _, sol, _ in steps]
    long_ = [i for i, (_, _, _, g) in enumerate(steps) if g and its[i] >= 20]
    kept = [i for i, (_, _, _, g) in enumerate(steps) if not g and i > 0]
    assert long_ and kept
    for i in (long_[0], kept[-1]):
        c, q, sol, _ = steps[i]
        lines, count = grown_solve.replay(loop, stc, c, q)
        assert count == its[i] == len(lines)
        assert lines[-1].endswith("converged")


def test_a_stalled_robot_recalls_its_long_plan_with_the_same_closed_loop_and_fewer_iterations():
    # Options.recall_tol: where Algorithm 1 lengthens the horizon at the state the last
    # long plan was solved from (the stalled robot of the longest episode, whose horizon
    # goes 2 -> 18 every other step), the solve starts from that plan. The closed loop must
    # be the one without the recall (the same horizons, the states within 1e-6 m: the
    # solves end at the solver's tolerance from other starts), the recalled solves must
    # take at most half the iterations those steps take without it, and the carry's long
    # plan must be the last solve's with a horizon above n_min.
    _, stc, on = _longest_episode(True)
    _, _, off = _longest_episode(False)
    assert len(on) == len(off)
    assert [int(q.n) for _, q, _, _ in on] == [int(q.n) for _, q, _, _ in off]
    x_on = np.array([np.asarray(c.x) for c, *_ in on])
    x_off = np.array([np.asarray(c.x) for c, *_ in off])
    assert np.max(np.abs(x_on - x_off)) <= 1e-6
    recalled = [i for i, (_, q, _, _) in enumerate(on) if bool(q.recalled)]
    assert len(recalled) >= 5 and not any(bool(q.recalled) for _, q, _, _ in off)
    its_on = sum(int(on[i][2].iterations) for i in recalled)
    its_off = sum(int(off[i][2].iterations) for i in recalled)
    assert its_on <= 0.5 * its_off
    for i in range(1, len(on)):
        c, q = on[i - 1][0], on[i - 1][1]
        nxt = on[i][0]
        long_ = int(q.n) > stc.n_min
        assert int(nxt.n_long) == (int(q.n) if long_ else int(c.n_long))
        assert np.array_equal(np.asarray(nxt.x_long), np.asarray(c.x if long_ else c.x_long))
        if long_:
            assert np.array_equal(np.asarray(nxt.U_long), np.asarray(on[i - 1][2].U))


def test_a_step_recalls_the_long_plan_exactly_where_its_conditions_hold():
    # Loop.prepare with Options.recall_tol on drawn carries: the warm start is the carry's
    # long plan (its stages beyond the horizon zero) exactly where the horizon lengthens,
    # the long plan covers it and the state is within recall_tol of the long plan's, and
    # there the solve counts as a warm one (Loop.grown False: no mu0_grown); everywhere
    # else the step is the one without the recall, to the bit.
    from vhmpc_jax import bench

    robot_b, train, stc = bench.training_setup([])
    off_st = stc._replace(solver=stc.solver._replace(recall_tol=None))
    tol = stc.solver.recall_tol
    rng = np.random.default_rng(7)
    pop = np.column_stack([rng.uniform(0.2, 3.0, 60), rng.integers(3, 21, 60)])
    params = bench.population_params(robot_b, train, pop)

    def both(p, c):
        on, off = batched.Loop(robot_b, stc, p), batched.Loop(robot_b, off_st, p)
        q_on, q_off = on.prepare(c), off.prepare(c)
        return q_on, q_off, on.grown(c, q_on), off.grown(c, q_off)

    run = jax.jit(jax.vmap(both))
    N, C = stc.n_max, params.codes.shape[1]
    c0 = jax.vmap(lambda p: batched.Loop(robot_b, stc, p).init())(params)
    x = np.column_stack([rng.uniform(0, 8, 60), rng.uniform(0, 8, 60), rng.uniform(-3, 3, 60)])
    apart = rng.choice([0.0, 0.3 * tol, 3 * tol, 0.1], size=(60, 1)) * rng.uniform(-1, 1, (60, 3))
    c = c0._replace(
        x=jnp.asarray(x),
        prev_dist=jnp.full_like(c0.prev_dist, jnp.inf),  # approaching every obstacle
        U=jnp.asarray(rng.uniform(-0.5, 0.5, (60, N, 2))),
        lam=jnp.asarray(rng.uniform(0, 1, (60, N, C))),
        n_prev=jnp.asarray(rng.integers(2, 21, 60), jnp.int32),
        has_prev=jnp.asarray(rng.random(60) < 0.8),
        U_long=jnp.asarray(rng.uniform(-0.5, 0.5, (60, N, 2))),
        lam_long=jnp.asarray(rng.uniform(0, 1, (60, N, C))),
        lam_box_long=jnp.asarray(rng.uniform(0, 1, (60, N, 4))),
        x_long=jnp.asarray(x + apart),
        n_long=jnp.asarray(rng.integers(0, 21, 60), jnp.int32),
    )
    q_on, q_off, grown_on, grown_off = run(params, c)
    n = np.asarray(q_off.n)
    assert np.array_equal(np.asarray(q_on.n), n)
    near = np.max(np.abs(np.asarray(c.x) - np.asarray(c.x_long)), axis=1) <= tol
    want = np.asarray(c.has_prev) & (n > np.asarray(c.n_prev)) & (np.asarray(c.n_long) >= n) & near
    got = np.asarray(q_on.recalled)
    assert np.array_equal(got, want) and 0 < want.sum() < 60
    assert np.array_equal(np.asarray(grown_on), np.asarray(grown_off) & ~want)
    inside = np.arange(N)[None, :, None] < n[:, None, None]
    for field, long_ in (("Ug", "U_long"), ("lam_g", "lam_long")):
        a, b = np.asarray(getattr(q_on, field)), np.asarray(getattr(q_off, field))
        assert np.array_equal(a[want], np.where(inside, np.asarray(getattr(c, long_)), 0.0)[want])
        assert np.array_equal(a[~want], b[~want])
    for field in q_off._fields:
        if field not in ("Ug", "lam_g", "lam_box_g", "recalled"):
            assert np.array_equal(np.asarray(getattr(q_on, field)), np.asarray(getattr(q_off, field)))


@functools.cache
def _fast_derivatives(robot):
    return _autodiff_reference(robot)[1]


@settings(max_examples=60, deadline=None)
@given(
    seed=st.integers(0, 10_000),
    kind=st.sampled_from(["box", "circle"]),
    count=st.integers(1, CAP),
    n=st.integers(1, N_MAX),
    static=st.sampled_from([(True, False), (False, True), (True, True)]),
    cbf=st.booleans(),
)
def test_static_obstacle_kind_and_plain_constraints_give_the_general_derivatives(
    robot, seed, kind, count, n, static, cbf
):
    # Static.obstacle_kind: where every obstacle is of one kind the solver evaluates that
    # kind's distance alone; Static.plain_only: without CBF (γ = 1) it leaves out the
    # clearance at x_k that γ = 1 multiplies by 0. Either way the constraints and
    # derivatives must be the general program's (coded slots: both distances, one
    # selected; the CBF form). Tolerance: the same arithmetic, but XLA fuses the two
    # programs apart, so float64 rounding.
    one_kind, plain = static
    rng = np.random.default_rng(seed)
    obstacles = []
    for _ in range(count):
        c, h = rng.uniform(1.0, 6.0, size=2), rng.uniform(0.1, 0.8, size=2)
        box = Obstacle.box(tuple(c - h), tuple(c + h))
        obstacles.append(box if kind == "box" else Obstacle.circle(tuple(c), h[0]))
    codes, params, valid = (jnp.asarray(a) for a in pack(tuple(obstacles), CAP))
    fast = _fast_derivatives(robot)  # one compilation per static setting for every example
    x0 = jnp.asarray([rng.uniform(0.5, 6.0), rng.uniform(0.5, 6.0), rng.uniform(-3, 3)])
    U = jnp.asarray(rng.uniform(-0.6, 0.6, size=(N_MAX, 2)))
    z = jnp.asarray(rng.uniform(0.0, 5.0, size=(N_MAX, CAP)))
    goal, gamma = jnp.asarray([7.0, 7.0, 0.0]), robot.cbf_gamma if cbf and not plain else 1.0
    obs = jaxmpc.Obstacles(codes, params, valid, kind if one_kind else None, plain)
    got_all = fast(gamma, obs, goal, x0, n, U, z, 0.0)
    want_all = fast(gamma, jaxmpc.Obstacles(codes, params, valid), goal, x0, n, U, z, 0.0)
    for got, want in zip(got_all, want_all, strict=True):
        scale = 1.0 + float(jnp.max(jnp.abs(want)))
        assert float(jnp.max(jnp.abs(got - want))) <= 1e-13 * scale


def test_runners_refuse_episodes_that_do_not_meet_the_static_kind_or_plain_constraints(
    train, evaluation, robot
):
    # A program built for box obstacles only would take a circle for a box, one built for
    # plain constraints a CBF episode for a plain one: the batched runner and the pool
    # refuse such episodes, naming the slot or the episode, before they compile.
    def episodes(cbf):
        items = [
            batched.episode_params(s, robot, None, c, CAP)
            for s, c in zip((train, evaluation), cbf, strict=True)
        ]
        return jax.tree.map(jnp.asarray, batched.stack(items))

    refused = (
        ("obstacle_kind", "box", episodes((False, False)), r"slot \(1, 1\) is a circle.*box obstacles only"),
        ("plain_only", True, episodes((False, True)), r"episode 1 has the CBF constraint \(gamma 0\.\d+"),
    )
    for field, value, params, message in refused:
        st_one = _loop_static(robot)._replace(**{field: value})
        for run in (batched.make_runner(robot, st_one), pool.make_pool_runner(robot, st_one, (2,))):
            with pytest.raises(ValueError, match=message):
                run(params)
    with pytest.raises(ValueError, match="unknown static obstacle kind 'cone'"):
        batched.make_runner(robot, _loop_static(robot)._replace(obstacle_kind="cone"))(
            episodes((False, False))
        )


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 10_000), n=st.integers(1, N_MAX), delta=st.floats(-5.0, 50.0))
@example(seed=19, n=19, delta=37.56173226039553)  # indefinite, a stage pivot near zero
def test_riccati_step_and_inertia_equal_the_condensed_dense_system(evaluation, robot, seed, n, delta):
    # The solver's Newton step comes from a Riccati recursion over the stages: it must be
    # the solution of the condensed system (K + δI) Δu = −g, and the count of negative
    # pivots must be the number of eigenvalues of K + δI below 0 (Sylvester's law); the
    # slope ∇f·Δu the merit weight uses, taken from the forward pass's states, must be the
    # condensed gradient's (tolerance: rounding of sums over 20 stages).
    rng = np.random.default_rng(seed)
    w = batched.weights(robot, 1.0)
    x0 = jnp.asarray([rng.uniform(0.5, 6.0), rng.uniform(0.5, 6.0), rng.uniform(-3, 3)])
    U = jnp.asarray(rng.uniform(-0.6, 0.6, size=(N_MAX, 2)))
    z = jnp.asarray(rng.uniform(0.0, 5.0, size=(N_MAX, CAP)))
    sm = _stage_model(w, _obs(evaluation), x0, jnp.asarray(evaluation.goal), n, U, z)
    # a barrier-like term on every stage, as the solver adds
    extra = rng.uniform(0.0, 3.0, size=(N_MAX, 5))
    Q = sm.H + jax.vmap(jnp.diag)(jnp.asarray(extra))
    d = _condense(sm._replace(H=Q))
    K = np.asarray(d.hess_l) + delta * np.eye(2 * N_MAX)
    Kr, kr, neg = _riccati(Q, sm, delta)
    _, dU = _lq_forward(Kr, kr, sm.A, sm.B)
    eig = np.linalg.eigvalsh(K)
    assert int(neg) == int(np.sum(eig < 0))
    slope = _slope(sm, Kr, kr)
    want_slope = float(np.dot(np.asarray(d.grad_f), np.asarray(dU).reshape(-1)))
    scale = 1.0 + np.abs(np.asarray(d.grad_f)).max() * np.abs(dU).max()
    assert abs(float(slope) - want_slope) <= 1e-10 * scale
    # The step itself where the solver takes it: from a positive definite system (an
    # indefinite one is corrected first). On an indefinite one the recursion's 2×2 stage
    # pivots can pass near zero while K does not (a draw with 11 negative eigenvalues:
    # 5e-8 relative at δ = 37.5617 against 1e-14 at δ = 37.5), so there the step is not
    # compared; every draw is also shifted to a positive definite δ and compared there.
    lam_min = float(np.linalg.eigvalsh(np.asarray(d.hess_l)).min())
    pd_shift = max(delta, 0.0) + max(0.0, -lam_min) + 0.1  # K + shift·I positive definite
    for shift in (delta, pd_shift):
        K = np.asarray(d.hess_l) + shift * np.eye(2 * N_MAX)
        Kr, kr, neg = _riccati(Q, sm, shift)
        if shift == pd_shift:
            assert int(neg) == 0
        elif int(neg) > 0 or np.linalg.eigvalsh(K).min() <= 1e-6:
            continue
        _, dU = _lq_forward(Kr, kr, sm.A, sm.B)
        want = np.linalg.solve(K, -np.asarray(d.grad_f))
        assert np.allclose(np.asarray(dU).reshape(-1), want, rtol=1e-8, atol=1e-8 * np.abs(want).max())


@jax.jit
def _newton_steps(w, obs, x0, goal, n, u, s, z, mu):
    """The Newton step Δu of one problem by each linear solver under each inertia test
    ({(test, solver): Δu}) and the smallest eigenvalue of its condensed system K."""
    steps = {}
    for test in jaxmpc.CHOICES["inertia_test"]:
        for solver in jaxmpc.CHOICES["linear_solver"]:
            opt = jaxmpc.Options(linear_solver=solver, inertia_test=test)
            steps[test, solver] = jaxmpc._Problem(w, obs, x0, goal, n, opt, N_MAX).newton(u, s, z, mu)[2]
    pb = jaxmpc._Problem(w, obs, x0, goal, n, jaxmpc.Options(linear_solver="dense"), N_MAX)
    d = pb.linearize(u, z)[3]
    eye = jnp.eye(2 * N_MAX)
    J = jnp.concatenate([d.J, eye, -eye])
    K = d.hess_l + J.T @ ((z / s)[:, None] * J)
    return steps, jnp.linalg.eigvalsh(K)[0]


def _same_step(steps, a, b):
    return np.allclose(steps[a], steps[b], rtol=1e-8, atol=1e-8 * np.abs(steps[b]).max())


@settings(max_examples=60, deadline=None)
@given(m=st.integers(1, 5), k=st.integers(1, 5), n=st.integers(0, 5), seed=st.integers(0, 2**31 - 1))
def test_small_products_equal_matrix_products(m, k, n, seed):
    # jaxmpc._mm (the recursions' products as sums of elementwise products) must be a @ b
    # for a matrix or (n = 0) a vector b, also under vmap as the lanes run it. Tolerance
    # 1e-14 relative to the terms' size: the same products summed in another order.
    rng = np.random.default_rng(seed)
    a = rng.normal(size=(7, m, k)) * 10.0 ** rng.integers(-3, 4)
    b = rng.normal(size=(7, k, n) if n else (7, k))
    got = np.asarray(jax.vmap(jaxmpc._mm)(jnp.asarray(a), jnp.asarray(b)))
    want = a @ b if n else np.einsum("lij,lj->li", a, b)
    scale = np.abs(a).max() * np.abs(b).max() * k
    assert got.shape == want.shape
    assert np.abs(got - want).max() <= 1e-14 * scale


def test_fresh_traces_retrace_what_a_patch_changes_and_leave_the_jits_outside(monkeypatch):
    # jaxmpc.riccati is jitted where it is defined (traced once per shapes); the
    # experiments that patch what it calls (here its small products, as pool_ab's
    # "products" variant does) trace it within jaxmpc.fresh_traces(). Inside, the patch
    # must show in a new trace (a dot_general); before and after, the same call must give
    # the jit's own trace (no dot_general), with the same values throughout.
    N = 5
    rng = np.random.default_rng(0)
    args = tuple(
        jnp.asarray(rng.normal(size=s)) for s in ((N, 3, 3), (N, 3, 2), (N, 5, 5), (N, 5), (3, 3), (3,))
    ) + (0.1,)

    def prims():
        # a new lambda each time: make_jaxpr caches traces by the function it is given
        text = str(jax.make_jaxpr(lambda *a: jaxmpc.riccati(*a))(*args))
        return "dot_general" in text, np.asarray(jaxmpc.riccati(*args)[0])

    before, k_before = prims()
    monkeypatch.setattr(jaxmpc, "_mm", lambda a, b: a @ b)
    with jaxmpc.fresh_traces():
        inside, k_inside = prims()
    after, k_after = prims()
    assert (before, inside, after) == (False, True, False)
    assert np.allclose(k_inside, k_before, rtol=1e-12, atol=1e-12)
    assert np.array_equal(k_after, k_before)


def test_riccati_inertia_tests_decide_as_the_dense_system(evaluation, robot):
    # The Riccati step must take the dense method's decision under each inertia test
    # (Options.inertia_test): where K is positive definite, "ipopt" solves K Δu = r
    # unshifted (IPOPT's first trial) and "floor" shifts by max(0, reg − λ_min); where it
    # is indefinite both take the corrected step. Drawn interior-point iterates of the
    # evaluation scenario, every horizon; tolerance 1e-8 relative: rounding of the two
    # factorisations of a system whose condition number stays below about 1e6 here. (The
    # Riccati correction brackets λ_min to 1/16 of its grid cell where the dense method
    # takes it exactly, so on indefinite systems only each solver's two tests are compared.)
    w = batched.weights(robot, 1.0)
    obs, goal = _obs(evaluation), jnp.asarray(evaluation.goal)
    rng = np.random.default_rng(0)
    rows = N_MAX * CAP + 4 * N_MAX
    kinds = {"definite": 0, "near singular": 0, "indefinite": 0}
    for draw in range(45):
        # a third anywhere, with duals up to ten times central (mostly indefinite); the
        # others near the goal at small controls, at a large μ (definite) or at μ ≈ 1e-10,
        # where the padded stages' only curvature, the box barrier's, is about 1e-10
        near = draw % 3 != 0
        spread = 0.3 if near else 3.0
        xy = np.asarray(evaluation.goal[:2]) + rng.uniform(-spread, spread, 2)
        x0 = jnp.asarray([*xy, rng.uniform(-3, 3)])
        u = rng.uniform(-1, 1, size=2 * N_MAX) * np.tile([0.45, 1.5], N_MAX) * (0.05 if near else 1.0)
        u = jnp.asarray(u)
        s = jnp.asarray(rng.uniform(0.4, 1.0, size=rows) if near else 10.0 ** rng.uniform(-3, 0, size=rows))
        mu = 10.0 ** (rng.uniform(-9, -2) if not near else (-1.0 if draw % 3 == 1 else -10.0))
        z = jnp.asarray(mu / np.asarray(s) * 10.0 ** rng.uniform(-1, 1, size=rows))
        n = int(rng.integers(1, N_MAX + 1)) if not near else int(rng.integers(1, N_MAX))
        out, lmin = _newton_steps(w, obs, x0, goal, n, u, s, z, mu)
        lmin = float(lmin)
        same = functools.partial(_same_step, {key: np.asarray(v) for key, v in out.items()})

        assert same(("ipopt", "riccati"), ("ipopt", "dense")) or lmin <= 0.0
        if lmin > 1e-6:  # both tests: no shift
            kinds["definite"] += 1
            assert same(("floor", "riccati"), ("ipopt", "dense"))
            assert same(("floor", "dense"), ("ipopt", "dense"))
        elif lmin > 0.0:  # "floor" shifts by about reg, "ipopt" not at all
            kinds["near singular"] += 1
            assert not same(("floor", "dense"), ("ipopt", "dense"))
        else:
            kinds["indefinite"] += 1
            assert same(("floor", "riccati"), ("ipopt", "riccati"))
            assert same(("floor", "dense"), ("ipopt", "dense"))
    assert min(kinds.values()) > 0, kinds  # the draws reach every branch


_stage_model = jax.jit(jaxmpc.stage_model)
_riccati = jax.jit(lambda Q, sm, delta: jaxmpc.riccati(sm.A, sm.B, Q, sm.gy, sm.HN, sm.gN, delta))
# Jitted once: called eagerly, each call's scans would be traced and compiled anew
# (128 compilations, ~30 s of the suite, over the drawn examples).
_condense = jax.jit(jaxmpc.condense)
_lq_forward = jax.jit(jaxmpc.lq_forward)


@jax.jit
def _slope(sm, K, k):
    """The slope ∇f·Δu that ``jaxmpc._Problem._lq_step`` returns for the gains (K, k). The
    method reads no field of its problem, so none is built; the inequalities and slacks
    it also takes only enter its other outputs."""
    zeros = jnp.zeros(sm.c.size + 4 * sm.c.shape[0])
    return jaxmpc._Problem._lq_step(None, sm, zeros, zeros, K, k)[2]


def test_one_trace_serves_every_horizon_obstacle_layout_and_constraint_kind(train, evaluation, robot):
    traces = 0

    def f(x0, n, obs, gamma, U0):
        nonlocal traces
        traces += 1
        return jaxmpc.rollout(batched.weights(robot, gamma), x0, U0)

    g = jax.jit(f)
    for scenario in (train, evaluation):
        for n in (2, 9, 20):
            for gamma in (1.0, 0.3):
                g(jnp.zeros(3), jnp.int32(n), _obs(scenario), jnp.float64(gamma), jnp.zeros((N_MAX, 2)))
    assert traces == 1


# Problems per open-loop batch, the last repeated up to it: every open-loop test that
# solves with the default options (and the same vmap) runs one compiled program.
OPEN_LOOP_BATCH = 10


def _padded(probs: list, size: int = OPEN_LOOP_BATCH) -> list:
    assert 0 < len(probs) <= size, len(probs)
    return probs + probs[-1:] * (size - len(probs))


def _ipopt_problems(scenario, robot, n, cbf, every):
    """Problems along IPOPT's own closed loop, each with the warm start IPOPT used."""
    ep = run_episode(scenario, robot, ControllerSpec(n, cbf=cbf))
    solver = IpoptMPC(robot, scenario.obstacles, cbf=cbf)
    goal = np.array(scenario.goal)
    out, prev = [], None
    for i, x in enumerate(ep.x):
        guess = warm_start(prev, x, n, 1)
        res = solver.solve(x, goal, guess)
        prev = res.plan
        if i % every == 3:
            out.append((x, guess, res))
    return out


def test_open_loop_solutions_agree_with_ipopt(train, evaluation, robot):
    # The open-loop tolerances (cost gap median 0.5 %, 95th percentile 2 %,
    # violation 1 mm, first control 0.02) on a small sample: every problem must meet the
    # gap and violation bounds, and the first control must agree in all but one.
    opt = jaxmpc.Options()
    # One compilation for all three configurations (everything but the options is traced,
    # each batch padded to OPEN_LOOP_BATCH), the monotone-barrier test's default one too.
    solve_batch = jax.jit(
        jax.vmap(jaxmpc.solve, in_axes=(None, None, 0, None, None, 0, None, None)), static_argnums=7
    )
    rows = []
    for scenario, n, cbf in ((train, 10, False), (evaluation, 16, False), (evaluation, 10, True)):
        w = batched.weights(robot, robot.cbf_gamma if cbf else 1.0)
        obs = _obs(scenario)
        goal = jnp.asarray(scenario.goal)
        probs = _ipopt_problems(scenario, robot, n, cbf, every=25)
        batch = _padded(probs)
        x0 = jnp.asarray(np.array([p[0] for p in batch]))
        U0 = np.array([np.vstack([p[1].U, np.repeat(p[1].U[-1:], N_MAX - n, 0)]) for p in batch])
        sol = solve_batch(w, obs, x0, goal, jnp.int32(n), jnp.asarray(U0), jnp.zeros((N_MAX, CAP)), opt)
        for i, (_, _, res) in enumerate(probs):  # the distinct problems
            Xr = np.vstack([res.plan.X, np.repeat(res.plan.X[-1:], N_MAX - n, 0)])
            Ur = np.vstack([res.plan.U, np.zeros((N_MAX - n, 2))])
            j_ref = float(jaxmpc.objective(w, jnp.asarray(Xr), jnp.asarray(Ur), goal, n))
            rows.append(
                (
                    float(sol.cost[i]) / j_ref - 1,
                    float(sol.violation[i]),
                    np.abs(np.asarray(sol.U[i, 0]) - res.plan.U[0]).max(),
                )
            )
    gaps, viol, du = map(np.array, zip(*rows, strict=True))
    assert len(rows) >= 20
    assert np.median(np.abs(gaps)) <= 5e-3 and np.all(np.abs(gaps) <= 2e-2), gaps
    assert np.all(viol <= 1e-3), viol
    assert np.sum(du > 0.02) <= 1, du


def test_monotone_barrier_update_reaches_the_fixed_schedules_solutions_in_fewer_iterations(
    train, evaluation, robot
):
    # IPOPT's monotone μ rule ending each solve when its scaled KKT error is ≤ 1e-8 (IPOPT's
    # tol): the fixed schedule (μ halved 30 times) reaches the same solutions (tolerance:
    # 1e-6 on the first control, 1e-8 relative on the cost, both far below the issue's
    # 0.02 / 0.5 %), in fewer iterations on problems along IPOPT's loops. A converged
    # member is frozen while the batch's others iterate: the member that ends first,
    # solved in a batch of its own copies (the same program), ends at the same iteration
    # with bit for bit the same solution.
    # The default end, E_0 ≤ 1e-5, stops no later, within 1e-4 of the first control and
    # 1e-6 of the cost (relative): what the last three decades of E_0 move.
    solve_batch = jax.jit(
        jax.vmap(jaxmpc.solve, in_axes=(None, None, 0, None, None, 0, None, None)), static_argnums=7
    )
    fixed = jaxmpc.Options(mu_strategy="fixed", iters=30)
    mono = jaxmpc.Options(mu_strategy="monotone", tol=1e-8)
    default = jaxmpc.Options()
    assert default.mu_strategy == "monotone" and default.tol == 1e-5
    configs = ((train, 6, False), (evaluation, 12, True))
    cases = [(sc, n, cbf, _ipopt_problems(sc, robot, n, cbf, every=20)) for sc, n, cbf in configs]
    for scenario, n, cbf, probs in cases:  # one batch size (the last problem repeated): one compilation
        w = batched.weights(robot, robot.cbf_gamma if cbf else 1.0)
        probs = _padded(probs)
        x0 = jnp.asarray(np.array([p[0] for p in probs]))
        U0 = jnp.asarray(np.array([np.vstack([p[1].U, np.repeat(p[1].U[-1:], N_MAX - n, 0)]) for p in probs]))
        args = (w, _obs(scenario), x0, jnp.asarray(scenario.goal), jnp.int32(n), U0, jnp.zeros((N_MAX, CAP)))
        a, b, d = (solve_batch(*args, opt) for opt in (fixed, mono, default))
        assert np.all(np.asarray(a.iterations) == 30)
        assert np.all(np.asarray(b.feasible)) and np.all(np.asarray(a.feasible))
        assert np.abs(np.asarray(b.U[:, 0] - a.U[:, 0])).max() <= 1e-6
        assert np.abs(np.asarray(b.cost / a.cost - 1)).max() <= 1e-8
        its = np.asarray(b.iterations)
        assert its.mean() < 15 and its.max() < 30, its
        first = int(np.argmin(its))
        assert its[first] < its.max()  # it is frozen for some iterations of the others
        x1, U1 = (jnp.repeat(a[first : first + 1], len(probs), 0) for a in (x0, U0))
        alone = solve_batch(*args[:2], x1, *args[3:5], U1, args[6], mono)
        assert np.array_equal(np.asarray(alone.U[0]), np.asarray(b.U[first]))
        assert int(alone.iterations[0]) == its[first]
        assert np.all(np.asarray(d.feasible)) and np.all(np.asarray(d.iterations) <= its)
        assert np.abs(np.asarray(d.U[:, 0] - a.U[:, 0])).max() <= 1e-4
        assert np.abs(np.asarray(d.cost / a.cost - 1)).max() <= 1e-6


def test_box_multipliers_warm_start_a_solve_unless_the_start_enters_an_obstacle(train, robot):
    # Solution.lam_box are the input box's multipliers: re-solving a problem from its own
    # solution with them (zb0) takes fewer iterations than with the box's duals restarted,
    # to the same solution (each ends at E_0 ≤ 1e-5: the controls in use agree to 1e-4, far
    # below the 0.02; 2e-5 apart, measured). A warm start that enters an obstacle
    # ignores them: bit for bit the restarted solve. (Without the box duals' estimate,
    # which gives a restarted solve much of what they give: the test below.)
    n = 8
    w, obs, goal = batched.weights(robot, 1.0), _obs(train), jnp.asarray(train.goal)
    opt = jaxmpc.Options(box_dual_estimate="off")
    solve_batch = jax.jit(
        jax.vmap(
            lambda x, U, z, zb, warm: jaxmpc.solve(w, obs, x, goal, n, U, z, opt, warm=warm, zb0=zb),
            in_axes=(0, 0, 0, 0, None),
        )
    )
    probs = _ipopt_problems(train, robot, n, False, every=15)
    x0 = jnp.asarray(np.array([p[0] for p in probs]))
    U0 = jnp.asarray(np.array([np.vstack([p[1].U, np.repeat(p[1].U[-1:], N_MAX - n, 0)]) for p in probs]))
    zeros, zb_zeros = jnp.zeros((len(probs), N_MAX, CAP)), jnp.zeros((len(probs), N_MAX, 4))
    a = solve_batch(x0, U0, zeros, zb_zeros, False)
    assert np.all(np.asarray(a.feasible)) and float(jnp.max(a.lam_box)) > 1.0  # some bound is active

    # stationarity with them: ∇f − Jᵀλ = λ_lo − λ_hi on the controls in use
    def lagrangian_grad(x, U, lam):
        pb = jaxmpc._Problem(w, obs, x, goal, n, jaxmpc.Options(), N_MAX)
        return jax.grad(lambda u: pb.f(u) - jnp.dot(lam.reshape(-1), pb.g(u)[: pb.d_rows]))(U.reshape(-1))

    grads = np.asarray(jax.jit(jax.vmap(lagrangian_grad))(x0, a.U, a.lam))
    for i in range(len(probs)):
        box = np.asarray(a.lam_box[i])
        resid = grads[i].reshape(N_MAX, 2) - (box[:, :2] - box[:, 2:])
        # to the solve's end test: ‖∇L‖∞ ≤ tol·s_d (E_0's dual scaling), here at most 1 + max λ
        assert np.abs(resid[:n]).max() <= opt.tol * (1.0 + np.abs(box).max()), resid[:n]
    warm = solve_batch(x0, a.U, a.lam, a.lam_box, True)
    restarted = solve_batch(x0, a.U, a.lam, zb_zeros, True)
    # over the stages in use (a padded stage's control has no cost: any point of its box)
    assert np.abs(np.asarray(warm.U - a.U)[:, :n]).max() <= 1e-4
    assert np.abs(np.asarray(restarted.U - a.U)[:, :n]).max() <= 1e-4
    assert np.asarray(warm.iterations).mean() < np.asarray(restarted.iterations).mean()
    # full speed into the training box from just outside it: the start is infeasible
    box = next(o for o in train.obstacles if o.kind == "box")
    cx, cy, hx, _ = box.params
    # (as many copies as there are problems above: the same compilation)
    x_in = jnp.tile(jnp.asarray([cx - hx - robot.robot_radius - 0.05, cy, 0.0]), (len(probs), 1))
    U_in = jnp.tile(jnp.asarray([robot.v_max, 0.0]), (len(probs), N_MAX, 1))
    pb = jaxmpc._Problem(w, obs, x_in[0], goal, n, jaxmpc.Options(), N_MAX)
    assert float(jnp.min(pb.g(U_in[0].reshape(-1))[: pb.d_rows])) < -jaxmpc.FEASIBLE_TOL
    big = jnp.full((len(probs), N_MAX, 4), 1e3)
    got = solve_batch(x_in, U_in, zeros, big, True)
    want = solve_batch(x_in, U_in, zeros, zb_zeros, True)
    assert all(np.array_equal(np.asarray(g), np.asarray(h)) for g, h in zip(got, want, strict=True))


def test_probing_barrier_rule_reaches_the_monotone_rules_solutions(train, robot):
    # Mehrotra's probing μ (Options.mu_strategy="probing") changes the path, not the
    # solution: on problems along IPOPT's loop both end at E_0 ≤ 1e-8 within 1e-6 of each
    # other's first control and 1e-8 of the cost (relative), as the monotone rule does
    # against the fixed schedule above; and its μ is not the monotone rule's (the
    # iterations differ on some problem), so the option is not a no-op.
    solve_batch = jax.jit(
        jax.vmap(jaxmpc.solve, in_axes=(None, None, 0, None, None, 0, None, None)), static_argnums=7
    )
    n = 6
    probs = _padded(_ipopt_problems(train, robot, n, False, every=20))
    x0 = jnp.asarray(np.array([p[0] for p in probs]))
    U0 = jnp.asarray(np.array([np.vstack([p[1].U, np.repeat(p[1].U[-1:], N_MAX - n, 0)]) for p in probs]))
    args = (batched.weights(robot, 1.0), _obs(train), x0, jnp.asarray(train.goal), jnp.int32(n), U0)
    mono, probing = (
        solve_batch(*args, jnp.zeros((N_MAX, CAP)), jaxmpc.Options(mu_strategy=m, tol=1e-8))
        for m in ("monotone", "probing")
    )
    assert np.all(np.asarray(mono.feasible)) and np.all(np.asarray(probing.feasible))
    assert np.abs(np.asarray(probing.U[:, 0] - mono.U[:, 0])).max() <= 1e-6
    assert np.abs(np.asarray(probing.cost / mono.cost - 1)).max() <= 1e-8
    assert np.any(np.asarray(probing.iterations) != np.asarray(mono.iterations))


def test_unknown_mu_strategy_is_refused(robot, train):
    with pytest.raises(ValueError, match="mu_strategy 'adaptive'"):
        jaxmpc.solve(
            batched.weights(robot, 1.0),
            _obs(train),
            jnp.asarray(train.start),
            jnp.asarray(train.goal),
            4,
            jnp.zeros((N_MAX, 2)),
            jnp.zeros((N_MAX, CAP)),
            jaxmpc.Options(mu_strategy="adaptive"),
        )


def _loop_static(robot):
    """The closed-loop tests' settings: 300 steps, the default solver."""
    return batched.Static(
        steps=300,
        n_max=N_MAX,
        n_min=2,
        last_rule=False,
        goal_tolerance=robot.goal_tolerance,
        collision_tolerance=robot.collision_tolerance,
        solver=jaxmpc.Options(),
    )


@pytest.fixture(scope="module")
def runner(robot):
    return batched.make_runner(robot, _loop_static(robot))


def _multi_process_jobs(train, evaluation):
    """The closed-loop tests' three paper configurations (also tests/hosts_worker.py's)."""
    return (
        (train, ControllerSpec(None)),
        (evaluation, ControllerSpec(10, cbf=True)),
        (train, ControllerSpec(2)),
    )


def test_closed_loop_matches_ipopt_and_batch_members_do_not_interact(runner, train, evaluation, robot):
    # Three paper configurations, among them N = 2 on the training scenario, whose robot
    # meets the box face at full speed (the solve that needs the merit weight above the
    # obstacle's dual, see jaxmpc._merit_weight); each member's result is the same in
    # another position among other neighbours.
    jobs = _multi_process_jobs(train, evaluation)
    a, b, c = (batched.episode_params(s, robot, spec.horizon, spec.cbf, CAP) for s, spec in jobs)
    abc = runner(jax.tree.map(jnp.asarray, batched.stack([a, b, c])))
    cab = runner(jax.tree.map(jnp.asarray, batched.stack([c, a, b])))
    for field in ("x", "u", "horizon", "status", "steps"):
        for i in range(3):
            got, moved = np.asarray(getattr(abc, field))[i], np.asarray(getattr(cab, field))[(i + 1) % 3]
            assert np.array_equal(got, moved), (field, i)
    for i, (scenario, spec) in enumerate(jobs):
        ref = run_episode(scenario, robot, spec)
        active = np.asarray(abc.active[i])
        pts = np.vstack([np.asarray(abc.x[i])[active, :2], np.asarray(abc.x_final[i])[None, :2]])
        assert bool(abc.reached_goal[i]) and not bool(abc.collided[i]), i
        assert not np.any(np.asarray(abc.infeasible[i])), i
        assert hausdorff(pts, ref.points) <= 0.05
        assert abs(int(abc.steps[i]) - ref.summary["num_solves"]) <= 0.05 * ref.summary["num_solves"]
        assert sorted(set(np.asarray(abc.horizon[i])[active].tolist())) == sorted(
            set(ref.summary["horizons"])
        )


@pytest.fixture(scope="module")
def pool_runner(robot):
    """The pool of the pool tests (widths 4, 2; one compilation per number of episodes)."""

    return pool.make_pool_runner(robot, _loop_static(robot), (4, 2))


def _assert_same_episodes(got, ref, pairs, iterations_apart=0):
    """Episodes ``got[j]`` equal ``ref[i]`` for (j, i) in ``pairs``: the same solves,
    horizons, iterations and outcome, states and controls within 1e-6 (two pools that
    schedule differently round differently in float64; converged solves agree far below).
    ``iterations_apart``: at most that many solves per episode whose iteration counts
    differ, by at most 2 (a pass in another pool width runs code compiled for that width,
    and a last-digit difference can move a solve's convergence test by an iteration)."""
    for j, i in pairs:
        act = np.asarray(ref.active[i])
        assert np.array_equal(np.asarray(got.active[j]), act), j
        for field, tol in (("x", 1e-6), ("u", 1e-6)):
            diff = np.abs(np.asarray(getattr(got, field)[j]) - np.asarray(getattr(ref, field)[i]))[act]
            assert diff.max() <= tol, (field, j, diff.max())
        assert np.array_equal(np.asarray(got.horizon[j])[act], np.asarray(ref.horizon[i])[act]), j
        apart = np.abs(np.asarray(got.iterations[j]) - np.asarray(ref.iterations[i]))[act]
        assert np.count_nonzero(apart) <= iterations_apart and apart.max() <= 2, (j, apart.max())
        for field in ("steps", "reached_goal", "collided", "timed_out"):
            assert np.asarray(getattr(got, field)[j]) == np.asarray(getattr(ref, field)[i]), (field, j)
        assert np.abs(np.asarray(got.x_final[j]) - np.asarray(ref.x_final[i])).max() <= 1e-6


# the tests of pool_runner on six episodes share its compiled pool on one xdist worker
POOL_OF_SIX = pytest.mark.xdist_group("pool_of_six")


@POOL_OF_SIX
def test_pool_without_lockstep_gives_the_batched_loops_episodes(
    runner, pool_runner, train, evaluation, robot
):
    # Six episodes through a narrowing pool, widths (4, 2): two lanes per device on two
    # devices, so each device's three episodes take turns, then one lane once none waits
    # (the busy lane moves into the narrower pool). Every episode must be the batched
    # loop's, step for step (tolerance 1e-6 m / 1e-6 in the controls: the two batch
    # differently, so their float64 rounding differs; converged solves agree far below
    # that), with the same horizons, iterations, number of solves and outcome.
    jobs = _multi_process_jobs(train, evaluation)
    eps = [batched.episode_params(s, robot, spec.horizon, spec.cbf, CAP) for s, spec in jobs]
    ref = runner(jax.tree.map(jnp.asarray, batched.stack(eps)))
    order = [0, 1, 2, 2, 0, 1]
    params = jax.tree.map(jnp.asarray, batched.stack([eps[i] for i in order]))
    got = pool_runner(params)
    _assert_same_episodes(got, ref, enumerate(order))
    # Another priority (the last episodes take the lanes first): each device's episodes
    # run in another order, and each result must still come back to its own episode.
    # (Only the schedule differs, so at most a few solves' iterations, as between widths.)
    again = pool_runner(params, key=-np.arange(len(order)))
    _assert_same_episodes(again, ref, enumerate(order), iterations_apart=2)
    with pytest.raises(ValueError, match=r"key of shape \(5,\), expected \(6,\)"):
        pool_runner(params, key=np.zeros(5))


@functools.cache
def _unsolved_and_finished(robot, train):
    """A jitted (done, reached, at_goal, out_of_time, steps) → (Loop.unsolved's carry,
    Loop.finish's) for a step that does not solve, from the training scenario's first
    carry under Algorithm 1 with drawn controls and multipliers (no solve compiled)."""
    p = jax.tree.map(jnp.asarray, batched.episode_params(train, robot, None, False, CAP))
    loop = batched.Loop(robot, _loop_static(robot), p)
    c0 = loop.init()
    rng = np.random.default_rng(0)
    c0 = c0._replace(
        U=jnp.asarray(rng.uniform(-1, 1, c0.U.shape)),
        lam=jnp.asarray(rng.uniform(0, 2, c0.lam.shape)),
        has_prev=jnp.asarray(True),
        n_prev=jnp.asarray(8, c0.n_prev.dtype),
    )

    @jax.jit
    def both(done, reached, at_goal, out_of_time, steps):
        c = c0._replace(done=done, reached=reached, steps=steps)
        q = loop.prepare(c)._replace(solve_now=jnp.asarray(False), at_goal=at_goal, out_of_time=out_of_time)
        z = jnp.zeros(q.lam_g.size + 4 * N_MAX)
        sol = jaxmpc._solution(pool._problem(loop, c, q), q.Ug.reshape(-1), z, 7)
        return loop.unsolved(c, q), loop.finish(c, q, sol)[0]

    return both


@settings(max_examples=60, deadline=None)
@given(
    done=st.booleans(),
    reached=st.booleans(),
    at_goal=st.booleans(),
    out_of_time=st.booleans(),
    steps=st.integers(0, 299),
)
def test_a_step_that_does_not_solve_ends_as_finish_ends_it(
    done, reached, at_goal, out_of_time, steps, train, robot
):
    # Loop.unsolved (the pool's end flags where the next step does not solve) must give
    # the carry Loop.finish gives for such a step, every field exactly, whatever the
    # flags (they do not depend on the configuration: one carry of the training scenario).
    both = _unsolved_and_finished(robot, train)
    got, want = both(*(jnp.asarray(v) for v in (done, reached, at_goal, out_of_time)), jnp.int32(steps))
    for field, a, b in zip(batched.Carry._fields, got, want, strict=True):
        assert np.array_equal(np.asarray(a), np.asarray(b)), field


def test_pool_with_horizon_classes_gives_the_batched_loops_episodes(runner, train, evaluation, robot):
    # The three paper configurations, each twice, through a pool of three horizon classes
    # (2, 10 and 20 stages; 2 lanes each per device, then 1 each): N = 2 solves on 2
    # stages, the evaluation's N = 10 with the CBF on 10, and Algorithm 1 on the training
    # scenario moves between the classes at each switch of its horizon (2 and 16). Each
    # episode must be the batched loop's (n_max stages throughout): the same horizons,
    # solves and outcome, IPOPT's paths (as the closed-loop test), and the states and
    # controls within 1e-4 (the fewer padded stages enter the solver's scaled error and
    # step length, so converged solves differ at the level of its tolerance, 1e-6, not
    # the 1e-6 m of two schedules of the same problems; a lane solving the wrong horizon
    # or warm start differs by centimetres). And the classes' lanes run what an
    # unclassed pool runs: every episode's iterations within a few per cent. The pool shares
    # steps, as the tuner's evaluator runs it with classes (pool.evaluator_layout): each
    # configuration's two copies run as one group where they share a device, whose steps
    # both get.
    jobs = _multi_process_jobs(train, evaluation)
    eps = [batched.episode_params(s, robot, spec.horizon, spec.cbf, CAP) for s, spec in jobs]
    ref = runner(jax.tree.map(jnp.asarray, batched.stack(eps)))
    order = [0, 1, 2, 2, 0, 1]
    classed = pool.make_pool_runner(  # one block per device: the copies sorted side by side
        robot, _loop_static(robot), (12, 6), share=True, share_runs=1, classes=(2, 10, N_MAX)
    )
    got, ran = classed(jax.tree.map(jnp.asarray, batched.stack([eps[i] for i in order])), stats=True)
    for j, i in enumerate(order):
        act = np.asarray(ref.active[i])
        assert np.array_equal(np.asarray(got.active[j]), act), j
        assert np.array_equal(np.asarray(got.horizon[j])[act], np.asarray(ref.horizon[i])[act]), j
        for field in ("x", "u"):
            diff = np.abs(np.asarray(getattr(got, field)[j]) - np.asarray(getattr(ref, field)[i]))[act]
            assert diff.max() <= 1e-4, (field, j, diff.max())
        for field in ("steps", "reached_goal", "collided", "timed_out"):
            assert np.asarray(getattr(got, field)[j]) == np.asarray(getattr(ref, field)[i]), (field, j)
        assert not np.any(np.asarray(got.infeasible[j])), j
        its, its_ref = int(np.asarray(got.iterations[j]).sum()), int(np.asarray(ref.iterations[i]).sum())
        assert abs(its - its_ref) <= 0.05 * its_ref, (j, its, its_ref)
    horizons = np.asarray(got.horizon)[np.asarray(got.active)]
    assert {2, 10, 16} <= set(horizons.tolist())  # every class solved something
    # each configuration's iterations ran at least once, and copies on one device shared them
    its = [int(np.asarray(got.iterations[j]).sum()) for j in range(len(order))]
    assert sum(its[:3]) <= ran["lane_passes"] < sum(its), (ran["lane_passes"], its)
    # the per-class counts split the busy lanes; every class ran; a class is blocked in at
    # most every pass
    per = np.asarray(ran["class_lane_passes_per_device"])
    assert per.shape == (len(jax.devices()), 3) and per.sum() == ran["lane_passes"]
    assert np.all(per.sum(axis=0) > 0)
    blocked = np.asarray(ran["class_blocked_per_device"])
    assert np.all(blocked <= np.asarray(ran["passes_per_device"])[:, None])


def _run_processes(kind: str, out, count: int = 2) -> list[dict]:
    """tests/hosts_worker.py in ``count`` real processes of one jax.distributed run
    (loopback, one CPU device each); the result each process got."""
    import sys
    from pathlib import Path

    import jax_processes

    worker = Path(__file__).resolve().parent / "hosts_worker.py"
    jax_processes.run([[sys.executable, str(worker), str(out), kind]] * count, timeout=400)
    return [dict(np.load(out / f"{kind}-{i}.npz")) for i in range(count)]


def _assert_multi_process_run(results, ref):
    """Every process of the run got the whole batch, the same, equal to the one-process
    run's (_assert_same_episodes: the devices' blocks differ in size when this process
    has another number of devices, so the rounding may); a batch that differs on one
    process was refused on every process, by name."""
    for r in results:
        assert r["devices"].tolist() == [len(results), 1]
        assert "processes [1] hold another batch than process 0" in str(r["refused"]), str(r["refused"])
        for field in batched.Trace._fields:
            assert np.array_equal(r[field], results[0][field]), field
    got = batched.Trace(**{f: results[0][f] for f in batched.Trace._fields})
    _assert_same_episodes(got, ref, [(i, i) for i in range(3)], iterations_apart=2)


@pytest.mark.parametrize(
    "kind",
    ["batched", pytest.param("pool", marks=pytest.mark.slow)],  # two processes compiling the pool: ~1 min
)
def test_runner_uses_the_devices_of_several_processes(kind, runner, train, evaluation, robot, tmp_path):
    # jax.distributed, two processes on loopback (Gloo collectives): each passes the same
    # batch and gets every episode back (vhmpc_jax.hosts), from the batched loop or the pool.
    eps = [
        batched.episode_params(s, robot, sp.horizon, sp.cbf, CAP)
        for s, sp in _multi_process_jobs(train, evaluation)
    ]
    ref = runner(jax.tree.map(jnp.asarray, batched.stack(eps)))
    _assert_multi_process_run(_run_processes(kind, tmp_path), ref)


def test_gathered_inertia_correction_and_trial_points_give_every_lane_its_own_iteration(robot, train):
    # pool._advance_lanes runs two parts of an iteration only in the busy lanes that need
    # them, gathered into correction_width(L) lanes (rounds of them where more need it):
    # the inertia correction where the Newton system is indefinite, and the line search's
    # trial points after the first where the first does not decrease the merit. Each
    # lane's iteration must be the one the vmapped per-lane iteration gives it (which
    # corrects in every lane that needs it and evaluates every trial point), in passes
    # where no lane, a few lanes and more lanes than the width need each (all six must
    # occur below). Along the bench's loops the first trial point is rejected in about 4
    # of 10,000 lane-iterations, so the first here is twice the whole step, which the
    # merit often rejects (the search then falls back on the others, as in any lane whose
    # first is rejected). Tolerance 1e-9: the same arithmetic over batches of other sizes,
    # which XLA may round differently in the last digits; a lane given another lane's
    # correction or trial points, or none, differs by orders more.
    from vhmpc_jax import bench

    L = 8
    width = pool.correction_width(L)
    st_ = _loop_static(robot)
    solver = st_.solver._replace(batch_axis=batched.BATCH_AXIS, alphas=(2.0, 1.0, 0.5, 0.1, 0.02))
    st_ = st_._replace(solver=solver)
    params = bench.population_params(robot, train, bench.draw_population(L, seed=3))
    lanes = jax.jit(jax.vmap(lambda p, e: pool._start(robot, st_, p, e)))(params, jnp.arange(L))

    def needs_of(p, ln):
        pb = pool._problem(pool.Loop(robot, st_, p), ln.c, ln.q)
        lin = jaxmpc._linearized(pb, ln.it)
        it = jaxmpc.at_duals(ln.it, lin)
        indefinite = ~pool._lane_system(robot, st_, p, ln)[1].definite
        tr = jaxmpc._trial(pb, it, lin, pb.step(lin.model, lin.gu, it.u, it.s, it.z, lin.mu))
        m = jaxmpc._candidate(pb, it, lin.mu, tr, st_.solver.alphas[0])[2]
        rejected = ~lin.done & ~jaxmpc.first_accepted(m[None], tr.m0)
        return ln.busy & indefinite, ln.busy & rejected

    needs = jax.jit(jax.vmap(needs_of, axis_name=batched.BATCH_AXIS))
    passes = jax.jit(lambda p, ln: pool._pass(robot, st_, p, ln)[0])
    gathered = jax.jit(lambda p, ln: pool._advance_lanes(robot, st_, p, ln))
    alone = jax.jit(jax.vmap(lambda p, ln: pool._advance(robot, st_, p, ln), axis_name=batched.BATCH_AXIS))
    seen = set()
    for _ in range(300):
        counts = [int(np.sum(np.asarray(n))) for n in needs(params, lanes)]
        kinds = {(part, 0 if c == 0 else 1 if c <= width else 2) for part, c in enumerate(counts)}
        if not kinds <= seen:
            seen |= kinds
            (got, got_end), (ref, ref_end) = gathered(params, lanes), alone(params, lanes)
            assert np.array_equal(np.asarray(got_end), np.asarray(ref_end)), counts
            for a, b in zip(jax.tree.leaves(got.it), jax.tree.leaves(ref.it), strict=True):
                a, b = np.asarray(a, float), np.asarray(b, float)
                assert np.allclose(a, b, rtol=1e-9, atol=1e-9), (counts, np.abs(a - b).max())
        if len(seen) == 6:
            break
        lanes = passes(params, lanes)
    assert seen == {(part, kind) for part in (0, 1) for kind in (0, 1, 2)}, seen


def test_gathered_ends_of_steps_give_every_lane_the_end_it_has_in_every_lane(robot, train, monkeypatch):
    # pool._pass runs the ends of control steps (the solution, Algorithm 1, the warm start,
    # the next first iterate) only in the lanes whose step ends, gathered into
    # ends_width(L) lanes, in rounds where more end. Every output (the lanes, the steps'
    # records and rows, the episodes' ends and final carries) must be what the ends run in
    # every lane give (ENDS_SHARE = 1, as before 2026-12-24's fifth session), in passes
    # where no lane, at most the width and more than the width end (all three must occur
    # below). Exact: the same per-lane arithmetic; a lane given another lane's end, or
    # none, differs outright.
    from vhmpc_jax import bench

    L = 16
    monkeypatch.setattr(pool, "ENDS_GATHER_MIN", L)  # gathered at this width too (8 lanes)
    width = pool.ends_width(L)
    assert 1 <= width < L
    st_ = _loop_static(robot)
    st_ = st_._replace(solver=st_.solver._replace(batch_axis=batched.BATCH_AXIS))
    params = bench.population_params(robot, train, bench.draw_population(L, seed=4))
    lanes = jax.jit(jax.vmap(lambda p, e: pool._start(robot, st_, p, e)))(params, jnp.arange(L))
    gathered = jax.jit(lambda p, ln: pool._pass(robot, st_, p, ln))
    gathered(params, lanes)  # traced now, with the ends gathered
    monkeypatch.setattr(pool, "ENDS_SHARE", 1)
    every = jax.jit(lambda p, ln: pool._pass(robot, st_, p, ln))
    every(params, lanes)  # traced now, with the ends in every lane
    monkeypatch.undo()
    solved = jax.jit(lambda p, ln: pool._advance_lanes(robot, st_, p, ln)[1])
    seen = set()
    for _ in range(200):
        got, ref = gathered(params, lanes), every(params, lanes)
        some = np.asarray(lanes.busy & (~lanes.q.solve_now | solved(params, lanes)))
        ended = int(np.sum(some))
        seen.add(0 if ended == 0 else 1 if ended <= width else 2)
        # the lanes, rows and episode ends everywhere; a record where its row is ≥ 0 and a
        # final carry where its episode ended (elsewhere neither is read: -1 rows and
        # unended episodes are dropped by run_pool)
        every_lane = (jax.tree.leaves((g[0], g[2], g[3])) for g in (got, ref))
        for a, b in zip(*every_lane, strict=True):
            assert np.array_equal(np.asarray(a), np.asarray(b)), ended
        rows, over = np.asarray(ref[2]) >= 0, np.asarray(ref[3])
        for part, where in ((1, rows), (4, over)):
            for a, b in zip(jax.tree.leaves(got[part]), jax.tree.leaves(ref[part]), strict=True):
                assert np.array_equal(np.asarray(a)[where], np.asarray(b)[where]), (part, ended)
        if seen == {0, 1, 2}:
            break
        lanes = got[0]
    assert seen == {0, 1, 2}, seen


def test_ends_width_is_a_share_of_the_lanes_with_a_floor():
    # every width a pool can have on these machines, and more
    for lanes in range(1, 513):
        w = pool.ends_width(lanes)
        assert 1 <= w <= lanes, lanes
        assert w == lanes or w >= pool.ENDS_FLOOR, lanes
        assert w >= lanes // pool.ENDS_SHARE, lanes
        assert w == lanes or w <= max(pool.ENDS_FLOOR, lanes // pool.ENDS_SHARE), lanes
        assert (w < lanes) == (lanes >= pool.ENDS_GATHER_MIN), lanes  # gathered from that width on
        assert pool.load_width(lanes) == w, lanes


@functools.cache
def _chosen_fn():
    """jaxmpc._chosen on one 1-stage iterate (2 controls, 4 rows), five trial points."""

    class Pb:
        opt = jaxmpc.Options()

    def chosen(ms, m0):
        K = ms.shape[0]
        st_ = jaxmpc._State(jnp.full(2, -1.0), jnp.ones(4), jnp.ones(4), jnp.asarray(1e-2), jnp.asarray(1.0))
        lin = jaxmpc.Linearized(
            jnp.asarray(0.0), jnp.ones(4), jnp.zeros(2), None, jnp.asarray(1e-2), jnp.asarray(False), st_.z
        )
        tr = jaxmpc.Trial(
            jnp.ones(2), jnp.zeros(4), jnp.zeros(4), jnp.asarray(1.0), jnp.asarray(1.0), jnp.asarray(1.0), m0
        )
        us = jnp.arange(K, dtype=float)[:, None] * jnp.ones(2)  # trial point i: u = (i, i)
        new, (_, accepted) = jaxmpc._chosen(Pb, st_, lin, tr, us, jnp.ones((K, 4)), ms)
        return new.u[0], accepted

    return jax.jit(chosen)


@settings(max_examples=100, deadline=None)
@example(
    ms=[float("inf"), 0.0, 0.0, float("inf"), 0.0], m0=1e-300
)  # the first rejected: the least of the others
@given(
    # no subnormals: XLA's CPU code flushes them to zero (a merit of 2e-311 compares as 0)
    ms=st.lists(
        st.one_of(st.floats(-10, 10, allow_subnormal=False), st.just(float("inf"))), min_size=5, max_size=5
    ),
    m0=st.floats(-10, 10, allow_subnormal=False),
)
def test_line_search_takes_the_whole_step_where_it_decreases_the_merit_else_the_best(ms, m0):
    # jaxmpc._chosen: the first trial point (the whole step) where its merit is below the
    # iterate's, as IPOPT's backtracking takes the first acceptable step; otherwise the
    # trial point of least merit where that is below it; otherwise the iterate (u = −1).
    u, accepted = _chosen_fn()(jnp.asarray(ms), jnp.asarray(m0))
    if ms[0] < m0:
        want = 0.0
    elif min(ms) < m0:
        want = float(np.argmin(ms))
    else:
        want = -1.0
    assert float(u) == want and bool(accepted) == (want >= 0), (ms, m0, float(u))


@POOL_OF_SIX
def test_sharing_pool_gives_the_unshared_pools_episodes_with_less_work(pool_runner, train, evaluation, robot):
    # Six Algorithm 1 episodes: five of the training scenario (one class) and one of the
    # evaluation scenario (a class of its own). The training rules are chosen to share:
    # three equal ones, one with the same expanded horizon and a larger threshold (it
    # parts where the robot crosses one threshold but not the other), one with another
    # expanded horizon. The sharing pool must give every episode the unshared pool gives
    # it (the tolerances of _assert_same_episodes) and run fewer lane-iterations: the
    # two repeated episodes cost nothing, so at most 0.8 of the unshared pool's (0.65
    # measured).

    rules = [(1.0, 8), (1.0, 8), (1.3, 8), (2.0, 14), (1.0, 8)]
    eps = []
    for th, big in rules:
        r = robot.with_rule(th, big).horizon_rule
        eps.append(
            batched.with_rule(batched.episode_params(train, robot, None, False, CAP), r.k, r.large_per_size)
        )
    r = robot.with_rule(1.0, 8).horizon_rule
    eps.append(
        batched.with_rule(batched.episode_params(evaluation, robot, None, False, CAP), r.k, r.large_per_size)
    )
    params = jax.tree.map(jnp.asarray, batched.stack(eps))
    assert pool.roots_of(params).tolist() == [0, 0, 0, 0, 0, 5]
    ref, ran = pool_runner(params, stats=True)
    shared = pool.make_pool_runner(robot, _loop_static(robot), (4, 2), share=True)
    got, ran_shared = shared(params, stats=True)
    _assert_same_episodes(got, ref, [(i, i) for i in range(6)], iterations_apart=2)
    assert ran_shared["lane_passes"] <= 0.8 * ran["lane_passes"], (ran_shared, ran)
    assert ran["lane_passes"] >= int(np.asarray(ref.iterations).sum())


@settings(max_examples=200, deadline=None)
@given(
    n_dev=st.integers(1, 4),
    each=st.integers(1, 12),
    data=st.data(),
)
def test_priority_orders_each_devices_episodes_by_key_and_keeps_its_share(n_dev, each, data):
    # pool.prioritized: the same episodes on each device (the deal's block), its real ones
    # (indices below count) by increasing key, ties in the block's order, then its padding
    # in the block's order. Keys drawn from few values, so that ties occur.
    E = n_dev * each
    order = np.asarray(data.draw(st.permutations(range(E))))
    count = data.draw(st.integers(1, E))
    key = np.asarray(data.draw(st.lists(st.integers(0, 3), min_size=count, max_size=count)), float)
    got = pool.prioritized(order, key, count, n_dev)
    for b, g in zip(order.reshape(n_dev, each), got.reshape(n_dev, each), strict=True):
        real, pad = [e for e in b if e < count], [e for e in b if e >= count]
        want = sorted(real, key=lambda e: (key[e], list(b).index(e))) + pad
        assert g.tolist() == want


@pytest.mark.parametrize("share", [False, True])
def test_pool_deals_by_rule_priority_the_smallest_k_first(share, train, robot):
    # pool.deal, as make_pool_runner runs it: "rule" orders each device's episodes by
    # Algorithm 1's k, the padding last, each device keeping the deal's episodes; "deal"
    # keeps the deal's order, and a key replaces either. (The expanded horizons do not
    # rise with k, so the sharing deal's own order, by expanded horizon first, is not
    # already the rule's.)
    base = batched.episode_params(train, robot, None, False, CAP)
    ks = [0.9, 0.3, 0.7, 0.1, 0.5, 0.2, 0.8, 0.4]
    bigs = [0.5, 2.5, 1.0, 2.0, 1.5, 3.0, 0.8, 1.2]
    params = batched.stack([batched.with_rule(base, k, b) for k, b in zip(ks, bigs, strict=True)])
    plain = pool.deal(params, 7, 2, share, priority="deal")
    by_k = pool.deal(params, 7, 2, share)
    assert by_k.tolist() != plain.tolist()
    for b, p in zip(by_k.reshape(2, 4), plain.reshape(2, 4), strict=True):
        real = [e for e in b if e < 7]
        assert sorted(b.tolist()) == sorted(p.tolist())
        assert b.tolist() == sorted(real, key=lambda e: ks[e]) + [e for e in b if e >= 7]
    key = -np.arange(7.0)
    assert pool.deal(params, 7, 2, share, key=key).tolist() == pool.prioritized(plain, key, 7, 2).tolist()


def test_pool_priority_is_refused_by_name(robot):
    with pytest.raises(ValueError, match=r"priority 'longest': expected one of rule, deal"):
        pool.make_pool_runner(robot, _loop_static(robot), (4, 2), priority="longest")


_LEADERS = jax.jit(pool._leaders)


@settings(max_examples=200, deadline=None)
@given(keys=st.lists(st.integers(-2, 6), min_size=1, max_size=32))
def test_leaders_are_each_keys_first_index(keys):
    # The sharing pool names a group by its first member: for each entry, the first
    # index holding the same key; negative keys stand for themselves.
    # (Padded with -1 to one length, so that one compilation serves every draw: a padded
    # entry stands for itself and cannot be a real entry's leader.)
    got = np.asarray(_LEADERS(jnp.asarray(keys + [-1] * (32 - len(keys)), jnp.int32)))[: len(keys)]
    want = [i if k < 0 else keys.index(k) for i, k in enumerate(keys)]
    assert got.tolist() == want


_BLOCKED = jax.jit(lambda p, w, b: pool._blocked(p, w, b, ((0, 3), (3, 5), (5, 8))))


@settings(max_examples=100, deadline=None)
@given(
    pending=st.lists(st.booleans(), min_size=12, max_size=12),
    wait_cls=st.lists(st.integers(0, 2), min_size=12, max_size=12),
    busy=st.lists(st.booleans(), min_size=8, max_size=8),
)
def test_a_class_is_blocked_where_a_group_of_it_waits_with_all_its_lanes_busy(pending, wait_cls, busy):
    # pool._blocked (the pool's per-class blocked passes, and a narrow pool giving way):
    # for each class's lanes, whether one of its groups waits while every lane is busy
    got = np.asarray(_BLOCKED(jnp.asarray(pending), jnp.asarray(wait_cls, jnp.int32), jnp.asarray(busy)))
    want = [
        any(p and w == k for p, w in zip(pending, wait_cls, strict=True)) and all(busy[a:b])
        for k, (a, b) in enumerate(((0, 3), (3, 5), (5, 8)))
    ]
    assert got.tolist() == want


def test_sharing_deal_has_four_runs_per_device_then_runs_of_about_64_episodes():
    # pool.share_runs: at least SHARE_RUNS rounds; a device with more than 4 × 64 episodes
    # gets one run per 64 (rounded down), so its runs are 64 to 128 episodes long
    assert [pool.share_runs(c, 2) for c in (1, 50, 500, 512, 639, 640, 2000)] == [4, 4, 4, 4, 4, 5, 15]
    for count in range(1, 5000, 37):
        for n_dev in (1, 2, 4):
            runs, per_device = pool.share_runs(count, n_dev), count / n_dev
            assert runs >= 4
            if per_device >= 5 * 64:
                assert 64 <= per_device / runs < 128, (count, n_dev, runs)
            else:
                assert runs == 4 or per_device / runs >= 64, (count, n_dev, runs)


@settings(max_examples=100, deadline=None)
@given(
    classes=st.lists(st.integers(0, 2), min_size=2, max_size=24),
    rules=st.data(),
    n_dev=st.integers(1, 4),
    real=st.data(),
)
def test_sharing_classes_and_device_blocks(classes, rules, n_dev, real, train, evaluation, robot):
    # roots_of: the first episode of the same inputs but Algorithm 1's (k, largeHorizon);
    # _alike_blocks: a permutation whose device blocks hold even shares of the real
    # episodes (the first `count`), each block's in the order of class and rule, the
    # padding after them; the runs dealt out are the sorted order's consecutive pieces.

    base = [batched.episode_params(s, robot, None, False, CAP) for s in (train, evaluation)]
    base.append(base[0]._replace(gamma=np.asarray(0.5)))  # another class: the CBF's γ differs
    E = len(classes) + (-len(classes)) % n_dev
    classes = classes + [classes[-1]] * (E - len(classes))
    ks = rules.draw(st.lists(st.sampled_from([0.5, 1.0]), min_size=E, max_size=E))
    eps = [batched.with_rule(base[c], k, 2.0) for c, k in zip(classes, ks, strict=True)]
    params = batched.stack(eps)
    roots = pool.roots_of(params)
    assert roots.tolist() == [classes.index(c) for c in classes]
    count = real.draw(st.integers(1, E))
    runs = real.draw(st.integers(1, 5))
    order = pool._alike_blocks(params, count, n_dev, runs)
    assert sorted(order.tolist()) == list(range(E))
    blocks = order.reshape(n_dev, E // n_dev)
    n_real = (blocks < count).sum(axis=1)
    assert n_real.max() - n_real.min() <= 1
    rank = {int(e): (roots[e], ks[e], e) for e in range(count)}
    for b, m in zip(blocks, n_real, strict=True):
        assert np.all(b[:m] < count) and np.all(b[m:] >= count)
        assert [rank[e] for e in b[:m]] == sorted(rank[e] for e in b[:m])
    if runs == 1:  # one run each: the devices' blocks are the sorted order cut in n
        assert [rank[e] for e in order[order < count]] == sorted(rank.values())


@settings(max_examples=40, deadline=None)
@given(
    counts=st.lists(st.integers(0, 4), min_size=1, max_size=40),
    group=st.integers(1, 45),
)
def test_first_definite_shift_is_the_grids_first_in_two_rounds(counts, group):
    # The inertia correction's search for the first positive definite shift: for counts of
    # negative eigenvalues that do not rise along the grid (as along increasing shifts) it
    # must return what one round over the whole grid returns (argmax; index 0 where none).
    neg = np.sort(np.asarray(counts))[::-1].copy()
    shifts = jnp.arange(neg.size, dtype=jnp.float64)
    negatives = lambda d: jnp.asarray(neg)[d.astype(jnp.int32)]  # noqa: E731
    index, found = jaxmpc.first_definite(negatives, shifts, group)
    assert bool(found) == bool(np.any(neg == 0))
    assert int(index) == int(np.argmax(neg == 0))


@settings(max_examples=60, deadline=None)
@given(seed=st.integers(0, 10_000), n=st.integers(1, N_MAX), extra=st.integers(0, N_MAX), warm=st.booleans())
def test_an_iterates_first_stages_are_the_shorter_problems_iterate(train, robot, seed, n, extra, warm):
    # The pool's horizon classes solve a step of horizon n on Nk ≥ n stages: the N-stage
    # start, truncated to its first Nk stages, must be the Nk-stage problem's start
    # exactly (a stage's inequality rows depend on the controls up to it; the same
    # arithmetic on fewer rows), and putting it back (extended) must return the N-stage
    # iterate bit for bit. Drawn: the warm start, its duals, the horizon, the class.
    nk = min(N_MAX, n + extra)
    w, obs, x0, goal, U, Z = _drawn_start(train, robot, seed)
    opt = jaxmpc.Options()
    full = _START(w, obs, x0, goal, n, U, Z, warm, opt, N_MAX)
    short = _START(w, obs, x0, goal, n, U[:nk], Z[:nk], warm, opt._replace(n_max=nk), nk)
    cut = jaxmpc.truncated(full, N_MAX, nk)
    for a, b in zip(jax.tree.leaves(cut), jax.tree.leaves(short), strict=True):
        assert np.array_equal(np.asarray(a), np.asarray(b)), (n, nk)
    back = jaxmpc.extended(full, cut, N_MAX, nk)
    for a, b in zip(jax.tree.leaves(back), jax.tree.leaves(full), strict=True):
        assert np.array_equal(np.asarray(a), np.asarray(b)), (n, nk)


_STARTS: dict = {}


def _drawn_start(train, robot, seed):
    """A drawn warm start on the training scenario: (weights, obstacles, x0, goal, U, duals)."""
    rng = np.random.default_rng(seed)
    x0 = jnp.asarray([rng.uniform(0, 3), rng.uniform(2, 4), rng.uniform(-np.pi, np.pi)])
    U = jnp.asarray(rng.uniform(-1.5, 1.5, (N_MAX, 2)))
    Z = jnp.asarray(rng.uniform(0, 5, (N_MAX, CAP)))
    return batched.weights(robot, 1.0), _obs(train), x0, jnp.asarray(train.goal), U, Z


def _START(w, obs, x0, goal, n, U, Z, warm, opt, N):
    """jaxmpc._start of the N-stage problem (jitted once per N)."""
    if N not in _STARTS:

        def start(w, obs, x0, goal, n, U, Z, warm, N=N, opt=opt):
            return jaxmpc._start(jaxmpc._Problem(w, obs, x0, goal, n, opt, N), U, Z, warm)

        _STARTS[N] = jax.jit(start)
    return _STARTS[N](w, obs, x0, goal, jnp.asarray(n), U, Z, jnp.asarray(warm))


def test_pool_class_widths_split_the_lanes_by_share(robot):
    assert pool.class_widths(32, 2) == (16, 16)
    assert pool.class_widths(48, 2, (2, 1)) == (32, 16)
    assert pool.class_widths(10, 3, (3, 2, 1)) == (5, 3, 2)
    assert pool.class_widths(3, 3, (100, 1, 1)) == (1, 1, 1)  # every class at least one lane
    for width in range(2, 80):
        for shares in ((1, 1), (3, 1), (1, 5), (2, 1, 1)):
            got = pool.class_widths(width, len(shares), shares) if width >= len(shares) else None
            if got is None:
                continue
            assert sum(got) == width and min(got) >= 1, (width, shares, got)
            exact = [width * x / sum(shares) for x in shares]
            if min(exact) >= 1:  # else lanes go from the largest to the classes without one
                assert all(abs(g - e) < 1 for g, e in zip(got, exact, strict=True)), got
    with pytest.raises(ValueError, match="1 lanes for 2 classes"):
        pool.class_widths(1, 2)
    st_ = _loop_static(robot)
    assert pool.check_classes(None, st_) == (N_MAX,)
    assert pool.check_classes((2, 10, N_MAX), st_) == (2, 10, N_MAX)
    for bad in ((2, 10), (10, 2, N_MAX), (0, N_MAX), ()):
        with pytest.raises(ValueError, match="horizon classes"):
            pool.check_classes(bad, st_)


def test_pool_widths_narrow_by_a_factor_down_to_a_floor():

    assert pool.widths(16) == (16, 2)
    assert pool.widths(4096) == (4096, 512)  # two levels: two compilations of the pass
    assert pool.widths(64, levels=3) == (64, 8, 1)
    assert pool.widths(7) == (7,)  # 7 // 8 = 0 lanes: no narrower pool
    assert pool.widths(64, factor=4, floor=4, levels=5) == (64, 16, 4)
    assert pool.widths(64, factor=1) == (64,)
    with pytest.raises(ValueError, match="lanes 0"):
        pool.widths(0)


def test_cpu_lanes_grow_with_the_episodes_in_powers_of_two_between_16_and_64():
    got = [pool.cpu_lanes(e) for e in range(1, 3000)]
    assert set(got) == {16, 32, 64}
    assert all(a <= b for a, b in zip(got, got[1:], strict=False))  # never fewer for more episodes
    # about 8 episodes per lane where the bounds allow: 32 lanes for 250, 64 for 1000
    assert pool.cpu_lanes(250) == 32 and pool.cpu_lanes(1000) == 64 and pool.cpu_lanes(25) == 16


def test_evaluator_takes_horizon_classes_where_a_device_has_many_episodes(robot):
    n, st_ = len(jax.devices()), _loop_static(robot)  # two CPU devices here (conftest)
    for episodes in range(1, 3000, 7):
        lay = pool.evaluator_layout(episodes, 2, N_MAX)
        many = -(-episodes // n) >= pool.CLASS_EPISODES
        assert lay.classes == ((2, N_MAX) if many else None), episodes
        assert lay.class_shares == (pool.CLASS_SHARES if many else None)
        # with classes one width, the widest (each width compiles a pass of two iterations)
        assert lay.lanes == (pool.default_lanes(episodes, 2)[:1] if many else pool.default_lanes(episodes))
        pool.check_classes(lay.classes, st_)  # a split run_pool takes
    # the bench's batches: classes at 500 and 2000, none at 50, a tuner's generation, where
    # they ran slower; classes at the tuner's grid of 1,900 (docs/speed.md, "Large batches")
    got = [pool.evaluator_layout(b, 2, N_MAX).classes for b in (50, 198, 200, 500, 1900, 2000)]
    assert got == [None, None, (2, N_MAX), (2, N_MAX), (2, N_MAX), (2, N_MAX)]
    assert pool.evaluator_layout(5000, N_MAX, N_MAX).classes is None  # one horizon: nothing to split


def test_realtime_mode_matches_the_reference_on_the_modelled_clock(train, robot):
    # The real-time plant mode: each solve lasts the timing model's τ(N), the plant moves
    # under the previous command meanwhile, the warm start is not shifted. The reference
    # on the same modelled clock must give the same run (tolerances: the fixed-mode
    # closed-loop ones, 5 cm and 5 % in time; the two solvers agree to ~1e-8 per solve).
    # The training box from 1.6 m before its centre to a goal 1.7 m past it: both horizons in
    # use (about half the solves each), a third of the whole scenario's 10,000 solves.
    import dataclasses

    from vhmpc_jax.loop.reference import timing_model

    sc = dataclasses.replace(train.with_start((2.0, 4.0, 0.3)), goal=(5.0, 5.2, 0.0))
    (jx,) = batched.run_scenarios(robot, [(sc, None, False)], mode="realtime")
    ref = run_episode(sc, robot, ControllerSpec(None, mode="realtime"), clock=timing_model())
    assert 0.3 < np.mean(np.asarray(ref.horizon) == robot.horizon_min) < 0.7
    assert jx.summary["mode"] == "realtime" and jx.reached_goal and ref.reached_goal
    assert hausdorff(jx.points, ref.points) <= 0.05
    assert jx.t_final == pytest.approx(ref.t_final, rel=0.05)
    # many solves per period, at the modelled rate
    assert jx.summary["num_solves"] > 20 * jx.t_final / robot.period
    assert jx.summary["solves_per_s"] == pytest.approx(jx.summary["modelled_solves_per_s"], rel=1e-9)


def test_batch_is_sharded_over_devices_and_padding_is_dropped(tmp_path):
    # Two (virtual) CPU devices in a fresh process; 3 episodes are padded to 4 and sharded.
    import subprocess
    import sys
    import textwrap

    code = textwrap.dedent(
        """
        import jax, jax.numpy as jnp, numpy as np
        from vhmpc_jax.config import load_robot, load_scenario, CONFIG_DIR
        from vhmpc_jax.loop import batched
        from vhmpc_jax.solvers import jaxmpc
        assert len(jax.devices()) == 2
        robot = load_robot()
        sc = load_scenario(CONFIG_DIR / "scenarios" / "paper_train.toml")
        st = batched.Static(12, 4, 2, False, 0.1, 0.005, jaxmpc.Options(n_max=4, iters=8))
        starts = [sc.with_start((0.0, 3.0 + 0.1 * i, 0.0)) for i in range(3)]
        ps = [batched.episode_params(s, robot, 2, False, 1) for s in starts]
        out = batched.make_runner(robot, st)(jax.tree.map(jnp.asarray, batched.stack(ps)))
        assert out.x.shape == (3, 12, 3), out.x.shape
        assert np.allclose(np.asarray(out.x)[:, 0, 1], [3.0, 3.1, 3.2])
        print("ok")
        """
    )
    env = {**__import__("os").environ, "XLA_FLAGS": "--xla_force_host_platform_device_count=2"}
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300, env=env)
    assert proc.returncode == 0 and "ok" in proc.stdout, proc.stderr[-2000:]


def test_face_contact_step_of_the_n2_loop_is_solved_like_ipopt(train, robot):
    # The step of the N = 2 training loop where the robot meets the box face at full speed
    # (the first whose IPOPT solution brakes). From IPOPT's own warm start the JAX solver
    # returns IPOPT's braking first control whether the 18 stages beyond the horizon are
    # padded with zeros (as the JAX loop pads them) or with the last control. With a merit
    # weight fixed below the obstacle's dual (≈ 1.2e4 here) the zero-padded solve stalls
    # at full speed, 1.8 cm inside the clearance (experiments/diagnose_n2.py).
    ep = run_episode(train, robot, ControllerSpec(2))
    braking = int(np.argmax(ep.u[:, 0] < 0.45))
    solver = IpoptMPC(robot, train.obstacles)
    goal = np.array(train.goal)
    prev = None
    for i in range(braking + 1):
        guess = warm_start(prev, ep.x[i], 2, 1)
        res = solver.solve(ep.x[i], goal, guess)
        prev = res.plan
    w = batched.weights(robot, 1.0)
    U0 = np.stack(
        [
            np.vstack([guess.U, np.zeros((N_MAX - 2, 2))]),
            np.vstack([guess.U, np.repeat(guess.U[-1:], N_MAX - 2, 0)]),
        ]
    )
    sol = jax.jit(
        jax.vmap(
            lambda u: jaxmpc.solve(
                w, _obs(train), jnp.asarray(ep.x[braking]), jnp.asarray(goal), 2, u, jnp.zeros((N_MAX, CAP))
            )
        )
    )(jnp.asarray(U0))
    assert res.plan.U[0, 0] < 0.45
    for padding in range(2):
        assert np.allclose(np.asarray(sol.U[padding, 0]), res.plan.U[0], atol=1e-3), padding
        assert float(sol.violation[padding]) <= 1e-6, padding
        assert bool(sol.feasible[padding]), padding
    # the stalled solve of a fixed weight is not reported as feasible
    fixed = jaxmpc.Options(
        nu=1e4,
        nu_dual=0.0,
        nu_max=0.0,
        slack_reset=False,
        mu_strategy="fixed",
        iters=30,
        box_dual_estimate="off",
    )
    stalled = jax.jit(
        lambda u: jaxmpc.solve(
            w,
            _obs(train),
            jnp.asarray(ep.x[braking]),
            jnp.asarray(goal),
            2,
            u,
            jnp.zeros((N_MAX, CAP)),
            fixed,
        )
    )(jnp.asarray(U0[0]))
    assert bool(stalled.ok) and not bool(stalled.feasible)
    assert float(stalled.violation) > 1e-2 and float(stalled.U[0, 0]) > robot.v_max


def test_closed_loop_safe_fun_gradient_matches_finite_differences(train, robot):
    # A short episode near the box (10 steps, N_max = 4, 8 interior-point iterations per
    # step) through the differentiable (scan) loop: d safeFun / d start-y by reverse mode
    # against a central difference (h = 1e-5; the loop is smooth there: the same horizons
    # and active sets on both sides). Tolerance 1e-4 relative covers the O(h²) error.
    # The loop is the bench's and the tuner's (the scenario's one obstacle kind, the plain
    # constraint, whose derivatives test_static_obstacle_kind_and_plain_constraints_give_
    # the_general_derivatives checks against the general ones), and XLA compiles it at
    # backend optimization level 0: the same program (JAX's reverse mode is what is
    # tested), compiled in a fraction of the default level's time; the default's faster
    # code would pay only over many calls (docs/measurements.md).
    st_ = batched.Static(
        10,
        4,
        2,
        False,
        robot.goal_tolerance,
        robot.collision_tolerance,
        # reverse mode goes through the iterations: a static count ("fixed" μ schedule)
        jaxmpc.Options(n_max=4, iters=8, mu_strategy="fixed"),
        early_stop=False,
        obstacle_kind="box",
        plain_only=True,
    )
    p = jax.tree.map(
        jnp.asarray, batched.episode_params(train.with_start((2.0, 4.3, 0.3)), robot, 2, False, 1)
    )
    obj = robot.objectives

    def f(y0):
        q = p._replace(start=p.start.at[1].set(y0))
        return batched.safe_fun(batched.episode(robot, st_, q), q, obj.c2, obj.c3)

    vg = jax.jit(jax.value_and_grad(f), compiler_options={"xla_backend_optimization_level": 0})
    value, grad = vg(4.3)
    h = 1e-5  # the differences from the same program's values: one compilation
    fd = (vg(4.3 + h)[0] - vg(4.3 - h)[0]) / (2 * h)
    assert np.isfinite(float(grad)) and float(value) > 0
    assert float(grad) == pytest.approx(float(fd), rel=1e-4)


_GROWN_STARTS: dict = {}


@settings(max_examples=40, deadline=None)
@given(
    seed=st.integers(0, 10_000),
    n=st.integers(2, N_MAX),
    warm=st.booleans(),
    grown=st.booleans(),
    mu_grown=st.sampled_from([None, 0.05, 0.3, 2.0]),
)
def test_a_lengthened_horizons_solve_starts_from_mu0_grown_and_only_it(
    train, robot, seed, n, warm, grown, mu_grown
):
    # Options.mu0_grown: the solve after Algorithm 1 lengthens the horizon (a warm start
    # whose grown stages are at rest) starts its barrier from mu0_grown; every other
    # solve, and every solve with mu0_grown=None, from the warm or cold μ as before. The
    # controls and slacks of the first iterate do not depend on it; each dual starts
    # from at least μ/s.
    w, obs, x0, goal, U, Z = _drawn_start(train, robot, seed)
    if mu_grown not in _GROWN_STARTS:
        opt = jaxmpc.Options(mu0_grown=mu_grown)

        def start(x0, n, U, Z, warm, grown, opt=opt):
            pb = jaxmpc._Problem(w, obs, x0, goal, n, opt, N_MAX)
            return jaxmpc._start(pb, U, Z, warm, None, grown), jaxmpc._start(pb, U, Z, warm)

        _GROWN_STARTS[mu_grown] = jax.jit(start)
    got, plain = _GROWN_STARTS[mu_grown](x0, jnp.asarray(n), U, Z, jnp.asarray(warm), jnp.asarray(grown))
    opt = jaxmpc.Options()
    expected = mu_grown if (warm and grown and mu_grown is not None) else opt.mu0
    assert float(got.mu) == pytest.approx(expected, rel=1e-12)
    assert float(plain.mu) == pytest.approx(opt.mu0, rel=1e-12)
    assert np.array_equal(np.asarray(got.u), np.asarray(plain.u))
    assert np.array_equal(np.asarray(got.s), np.asarray(plain.s))
    want_z = np.maximum(np.asarray(plain.z), expected / np.asarray(plain.s))
    assert np.allclose(np.asarray(got.z), want_z, rtol=1e-12, atol=0.0)


@functools.cache
def _both_loops(train, robot, iters):
    """A jitted drawn problem → (jaxmpc._iterate's result, the same solve by jaxmpc._iteration
    one iteration at a time, each with its count: the loop before 2026-12-21)."""
    w, obs, _, goal, _, _ = _drawn_start(train, robot, 0)
    opt = jaxmpc.Options(iters=iters)

    def both(x0, n, U, Z, warm):
        pb = jaxmpc._Problem(w, obs, x0, goal, n, opt, N_MAX)
        st0 = jaxmpc._start(pb, U, Z, warm)
        its, st = jax.lax.while_loop(
            lambda c: (c[0] < opt.iters) & ~c[1].done,
            lambda c: (c[0] + 1, jaxmpc._iteration(pb, c[1])[0]),
            (jnp.asarray(0), st0),
        )
        return jaxmpc._iterate(pb, U, Z, warm), (st.u, st.s, st.z, st.mu, its)

    return jax.jit(both)


@settings(max_examples=25, deadline=None)
@given(
    seed=st.integers(0, 10_000), n=st.integers(2, N_MAX), warm=st.booleans(), iters=st.sampled_from([3, 60])
)
def test_a_solve_ends_where_its_model_finds_it_converged_without_a_last_newton_step(
    train, robot, seed, n, warm, iters
):
    # jaxmpc._iterate takes each Newton step from the model of the trip before and ends
    # where the model at the new iterate passes the end test; the loop before it ran
    # whole iterations (model, end test, step) and so computed a Newton step in the one
    # that found the solve converged, and discarded it. The two must give the same
    # iterate, bit for bit, and the same count (the converging iteration counted in
    # both), for drawn starts, converged (iters 60) or cut at a budget (iters 3).
    _, _, x0, _, U, Z = _drawn_start(train, robot, seed)
    got, want = _both_loops(train, robot, iters)(x0, jnp.asarray(n), U, Z, jnp.asarray(warm))
    for name, a, b in zip(("u", "s", "z", "mu", "iterations"), got, want, strict=True):
        assert np.array_equal(np.asarray(a), np.asarray(b)), (name, np.asarray(a), np.asarray(b))


_ESTIMATES: dict = {}


@settings(max_examples=60, deadline=None)
@given(
    seed=st.integers(0, 10_000),
    n=st.integers(2, N_MAX),
    warm=st.booleans(),
    mode=st.sampled_from(["first", "every"]),
)
def test_box_dual_estimate_raises_only_the_duals_of_rows_near_their_bound_toward_stationarity(
    train, robot, seed, n, warm, mode
):
    # Options.box_dual_estimate: the duals of the box rows it covers rise to the
    # stationarity estimate ("every": at every iterate, the rows within
    # box_estimate_rows of their bound; "first": at a warm start's first iterate clear of
    # every obstacle, the rows whose controls sit on their bound); the model, the rows
    # and every other dual are those of the iterate, and the Lagrangian's gradient in the
    # controls shrinks on every control (on a raised row to the opposite row's dual).
    # Where it covers no row (under "first": a cold start, or one entering an obstacle)
    # the iteration's start is bit for bit that of "off".
    w, obs, x0, goal, U, Z = _drawn_start(train, robot, seed)
    if mode not in _ESTIMATES:
        on, off = jaxmpc.Options(box_dual_estimate=mode), jaxmpc.Options(box_dual_estimate="off")

        def both(x0, n, U, Z, warm, on=on):
            out = []
            for opt in (on, off):
                pb = jaxmpc._Problem(w, obs, x0, goal, n, opt, N_MAX)
                it = jaxmpc._start(pb, U, Z, warm)
                out.append((it, jaxmpc._linearized(pb, it)))
            return out

        _ESTIMATES[mode] = jax.jit(both)
    (it, lin), (it0, lin0) = _ESTIMATES[mode](x0, jnp.asarray(n), U, Z, jnp.asarray(warm))
    opt = jaxmpc.Options()
    pb = jaxmpc._Problem(w, obs, x0, goal, n, jaxmpc.Options(box_dual_estimate="off"), N_MAX)
    clear = float(jnp.min(pb.g(it0.u)[: pb.d_rows])) >= -jaxmpc.FEASIBLE_TOL
    assert bool(it.first) == (mode == "first" and warm and clear)
    assert np.array_equal(np.asarray(lin.gu), np.asarray(lin0.gu))
    assert np.array_equal(np.asarray(lin0.z), np.asarray(it0.z))
    d, n2 = pb.d_rows, 2 * N_MAX
    z, z0, gu = np.asarray(lin.z), np.asarray(lin0.z), np.asarray(lin.gu)
    near = opt.box_estimate_rows if mode == "every" else opt.slack0
    covered = np.concatenate([np.zeros(d, bool), gu[d:] <= near]) & (mode == "every" or bool(it.first))
    if not covered.any():
        for a, b in zip(jax.tree.leaves(lin), jax.tree.leaves(lin0), strict=True):
            assert np.array_equal(np.asarray(a), np.asarray(b))
        assert mode == "first" and not bool(it.first)  # the drawn controls overshoot the box
        return
    assert np.array_equal(z[~covered], z0[~covered])
    assert np.all(z[covered] >= z0[covered])
    gl, gl0 = np.asarray(lin.gl), np.asarray(lin0.gl)
    assert np.all(np.abs(gl) <= np.abs(gl0) * (1 + 1e-12) + 1e-12)
    lo, hi = z[d : d + n2], z[d + n2 :]
    raised_lo, raised_hi = (z > z0)[d : d + n2], (z > z0)[d + n2 :]
    scale = 1e-12 * (1 + np.abs(gl0).max())
    # a covered row's dual is at least its stationarity estimate r = ∇f − J_cᵀz_c
    r = gl0 + z0[d : d + n2] - z0[d + n2 :]
    assert np.all(lo[covered[d : d + n2]] >= r[covered[d : d + n2]] - scale)
    assert np.all(hi[covered[d + n2 :]] >= -r[covered[d + n2 :]] - scale)
    assert np.all(np.abs(gl[raised_lo]) <= hi[raised_lo] + scale)
    assert np.all(np.abs(gl[raised_hi]) <= lo[raised_hi] + scale)


def test_box_dual_estimate_is_refused_by_name(train, robot):
    w, obs, x0, goal, U, Z = _drawn_start(train, robot, 0)
    pb = jaxmpc._Problem(w, obs, x0, goal, 8, jaxmpc.Options(box_dual_estimate="sometimes"), N_MAX)
    with pytest.raises(ValueError, match="box_dual_estimate 'sometimes': expected one of every, first, off"):
        jaxmpc._linearized(pb, jaxmpc._start(pb, U, Z, True))


@pytest.mark.parametrize("mode", ["first", "every"])
def test_box_dual_estimate_takes_the_first_step_of_a_solve_on_its_bound_whole(train, robot, mode):
    # A warm start whose controls sit on their bound (the robot cruises at v_max) with the
    # box's duals restarted at μ/s: without the estimate the first Newton step leaves the
    # box and is cut, mostly to a few per cent, by the fraction to the boundary; with it the first
    # step is whole, the solves take fewer iterations, and both reach the same solution
    # (each ends at E_0 ≤ 1e-5: their controls in use agree to 1e-4, far below the 0.02;
    # 2e-5 apart, measured).
    n = 8
    w, obs, goal = batched.weights(robot, 1.0), _obs(train), jnp.asarray(train.goal)
    probs = _ipopt_problems(train, robot, n, False, every=15)
    x0 = jnp.asarray(np.array([p[0] for p in probs]))
    U0 = jnp.asarray(np.array([np.vstack([p[1].U, np.repeat(p[1].U[-1:], N_MAX - n, 0)]) for p in probs]))
    zeros = jnp.zeros((len(probs), N_MAX, CAP))
    cold = jax.jit(jax.vmap(lambda x, U, z: jaxmpc.solve(w, obs, x, goal, n, U, z)))(x0, U0, zeros)
    assert np.all(np.asarray(cold.feasible))

    def warm_solve(opt):
        def one(x, U, z):
            pb = jaxmpc._Problem(w, obs, x, goal, n, opt, N_MAX)
            it = jaxmpc._start(pb, U, z, True)
            lin = jaxmpc._linearized(pb, it)
            _, (alpha, kept) = jaxmpc._newton_stepped(pb, it, lin)
            return jaxmpc.solve(w, obs, x, goal, n, U, z, opt, warm=True), jnp.where(kept, alpha, 0.0)

        return jax.jit(jax.vmap(one))(x0, cold.U, cold.lam)

    (est, step), (plain, step0) = (warm_solve(jaxmpc.Options(box_dual_estimate=b)) for b in (mode, "off"))
    on_bound = np.any(np.isclose(np.asarray(cold.U)[:, :n, 0], robot.v_max, rtol=0, atol=1e-6), axis=1)
    assert on_bound.sum() >= 3, on_bound
    assert np.all(np.asarray(step)[on_bound] >= 0.99), np.asarray(step)[on_bound]
    cut = np.asarray(step0)[on_bound]
    assert np.median(cut) <= 0.05 and np.all(cut <= 0.5), cut
    for sol in (est, plain):
        assert np.all(np.asarray(sol.feasible))
        assert np.abs(np.asarray(sol.U - cold.U)[:, :n]).max() <= 1e-4
    assert np.asarray(est.iterations).mean() < np.asarray(plain.iterations).mean()
