"""The IPOPT reference: solutions satisfy the model and the obstacles; one built solver per horizon."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from vhmpc_jax import problem
from vhmpc_jax.dynamics import rk4_step
from vhmpc_jax.horizon import Plan, cold_start
from vhmpc_jax.loop.reference import mpc_step
from vhmpc_jax.obstacles import distances
from vhmpc_jax.ops import NUMPY
from vhmpc_jax.problem import SolveStatus
from vhmpc_jax.solvers.ipopt import IpoptMPC

# IPOPT's default tol is 1e-8 (scaled); primal feasibility at a converged point is far
# below 1e-6 in these problems, and an "acceptable" stop is allowed 1e-4.
FEAS_TOL = 1e-6


def _drawn_states(scenario, robot, rng, count):
    """Random states 0..1 m from the obstacles' inflated boundary, heading random."""
    out = []
    while len(out) < count:
        p = rng.uniform([0, 0], [7, 7])
        c = distances(scenario.obstacles, p).min() - robot.robot_radius
        if 0.01 < c < 1.0:
            out.append(np.array([p[0], p[1], rng.uniform(-np.pi, np.pi)]))
    return out


@pytest.mark.parametrize("cbf", [False, True])
def test_solutions_satisfy_dynamics_and_obstacles(evaluation, robot, cbf):
    rng = np.random.default_rng(1 + cbf)
    solver = IpoptMPC(robot, evaluation.obstacles, cbf=cbf)
    goal = np.array(evaluation.goal)
    gamma = robot.cbf_gamma if cbf else None
    checked = 0
    for x0 in _drawn_states(evaluation, robot, rng, 24):
        n = int(rng.integers(2, 21))
        res = solver.solve(x0, goal, cold_start(x0, n))
        assert res.success, res.return_status
        X, U = res.plan
        assert np.allclose(X[0], x0, atol=FEAS_TOL)
        for k in range(n):
            assert np.allclose(X[k + 1], rk4_step(NUMPY, X[k], U[k], robot.period), atol=FEAS_TOL)
            for ob in evaluation.obstacles:
                g = problem.obstacle_constraint(
                    NUMPY, ob.kind, ob.params, X[k], X[k + 1], robot.robot_radius, gamma
                )
                assert g >= -FEAS_TOL
        assert np.all(U >= robot.u_min - FEAS_TOL) and np.all(U <= robot.u_max + FEAS_TOL)
        assert res.max_violation < FEAS_TOL
        checked += 1
    assert checked == 24


def test_casadi_objective_equals_the_shared_numpy_definition(evaluation, robot):
    # The NLP IPOPT solves must be the problem written in problem.py, term by term.
    solver = IpoptMPC(robot, evaluation.obstacles)
    n = 7
    b = solver._get(n)
    rng = np.random.default_rng(3)
    X, U = rng.uniform(0, 7, size=(n + 1, 3)), rng.uniform(-0.5, 0.5, size=(n, 2))
    goal = np.array(evaluation.goal)
    w = np.concatenate([X.reshape(-1), U.reshape(-1)])
    p = solver.params(X[0], goal)
    oracle = b.solver.oracle()  # the NLP's own (f, g) as IPOPT evaluates them
    out = oracle(x=w, p=p)
    expected = sum(problem.stage_cost(NUMPY, X[k], U[k], goal, robot.q, robot.r) for k in range(n))
    expected += problem.terminal_cost(NUMPY, X[n], goal, robot.p)
    assert float(out["f"]) == pytest.approx(expected, rel=1e-12)
    g = np.asarray(out["g"]).ravel()
    obs = [
        problem.obstacle_constraint(NUMPY, ob.kind, ob.params, X[k], X[k + 1], robot.robot_radius, None)
        for k in range(n)
        for ob in evaluation.obstacles
    ]
    assert np.allclose(g[3 * (n + 1) :], obs, atol=1e-12)


def test_one_build_per_horizon_and_obstacles_are_parameters(evaluation, robot):
    solver = IpoptMPC(robot, evaluation.obstacles)
    solver.prepare([2, 12, 16])
    assert solver.builds == 3
    x0, goal = np.array(evaluation.start), np.array(evaluation.goal)
    for n in (2, 16, 12, 2, 16):
        solver.solve(x0, goal, cold_start(x0, n))
    moved = tuple(
        dataclasses.replace(ob, params=(ob.params[0] + 0.1, *ob.params[1:])) for ob in evaluation.obstacles
    )
    solver.set_obstacles(moved)
    solver.solve(x0, goal, cold_start(x0, 12))
    assert solver.builds == 3
    with pytest.raises(ValueError, match="obstacle kinds"):
        solver.set_obstacles(moved[:2])


def test_failed_warm_start_is_retried_cold(train, robot):
    solver = IpoptMPC(robot, train.obstacles)
    x0, goal = np.array(train.start), np.array(train.goal)
    bad = Plan(np.full((11, 3), np.nan), np.full((10, 2), np.nan))  # IPOPT cannot start here
    plan, status, _ = mpc_step(solver, x0, goal, bad)
    assert status == SolveStatus.COLD_RESTART
    assert np.all(np.isfinite(plan.U))


def test_when_every_solve_fails_the_shifted_plan_is_applied(train, robot):
    starved = dataclasses.replace(robot, ipopt=tuple({**dict(robot.ipopt), "max_iter": 1}.items()))
    solver = IpoptMPC(starved, train.obstacles)
    x0, goal = np.array(train.start), np.array(train.goal)
    guess = Plan(np.repeat(x0[None], 6, axis=0), np.tile([0.3, 0.1], (5, 1)))
    plan, status, ipopt_status = mpc_step(solver, x0, goal, guess)
    assert status == SolveStatus.FALLBACK
    assert ipopt_status == "Maximum_Iterations_Exceeded"
    assert plan is guess


def test_warm_started_multipliers_give_the_same_solutions_in_fewer_iterations(real, real_robot):
    # The deploy controller warm-starts IPOPT's multipliers (shifted like the plan). Along
    # the reference's own closed loop it must find the same first controls (to IPOPT's
    # tolerance: 1e-6) in fewer iterations on average.
    import numpy as np

    from vhmpc_jax.horizon import warm_start
    from vhmpc_jax.loop.reference import ControllerSpec, run_episode
    from vhmpc_jax.solvers.ipopt import IpoptMPC

    ep = run_episode(real, real_robot, ControllerSpec(20))
    goal = np.asarray(real.goal)
    runs = {}
    for warm in (False, True):
        solver = IpoptMPC(real_robot, real.obstacles, warm_duals=warm)
        prev, u0, iters = None, [], []
        for x in ep.x:
            res = solver.solve(x, goal, warm_start(prev, x, 20, 1))
            prev = res.plan
            u0.append(res.plan.U[0])
            iters.append(res.iterations)
        runs[warm] = (np.array(u0), np.mean(iters))
    assert np.abs(runs[True][0] - runs[False][0]).max() < 1e-6
    assert runs[True][1] < 0.75 * runs[False][1]
