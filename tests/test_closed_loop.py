"""Closed loops: every paper configuration reaches the goal safely; modes and outcomes."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from vhmpc_jax.loop.reference import ControllerSpec, reachable_horizons, run_episode
from vhmpc_jax.metrics import hausdorff
from vhmpc_jax.problem import SolveStatus
from vhmpc_jax.solvers.ipopt import IpoptMPC

PAPER_CONFIGS = [
    ("train", ControllerSpec(2)),
    ("train", ControllerSpec(8)),
    ("train", ControllerSpec(15)),
    ("train", ControllerSpec(20)),
    ("train", ControllerSpec(None)),
    ("evaluation", ControllerSpec(2)),
    ("evaluation", ControllerSpec(10)),
    ("evaluation", ControllerSpec(20)),
    ("evaluation", ControllerSpec(10, cbf=True)),
    ("evaluation", ControllerSpec(None)),
    ("real", ControllerSpec(None)),
]


@pytest.mark.parametrize(
    "scenario_name, spec", PAPER_CONFIGS, ids=[f"{s}-{c.slug}" for s, c in PAPER_CONFIGS]
)
def test_paper_configuration_reaches_the_goal_without_collision(
    request, robot, real_robot, scenario_name, spec
):
    scenario = request.getfixturevalue(scenario_name)
    rb = real_robot if scenario_name == "real" else robot
    ep = run_episode(scenario, rb, spec)
    s = ep.summary
    assert s["reached_goal"] and not s["collided"] and not s["timed_out"]
    assert np.linalg.norm(ep.x_final - np.array(scenario.goal)) <= rb.goal_tolerance
    # Fixed mode: the plant is the prediction model, so the clearance holds to IPOPT's tolerance.
    assert s["min_clearance_m"] >= -1e-6
    assert s["solve_status_counts"]["fallback"] == 0
    assert s["num_solves"] == len(ep.t) == len(s["horizons"])
    assert s["time_to_goal_s"] == pytest.approx(s["num_solves"] * rb.period)
    assert s["solver_builds_during_run"] == 0
    if spec.horizon is not None:
        assert set(s["horizons"]) == {spec.horizon}


def test_variable_horizon_switches_per_obstacle_size(evaluation, robot):
    ep = run_episode(evaluation, robot, ControllerSpec(None))
    used = set(ep.summary["horizons"])
    # square (√2 m) → 16, circle (1 m) → 12, 0.5 × 1 m box (1.118 m) → 13, else 2
    assert used == {2, 12, 13, 16}
    assert ep.summary["horizons"][0] == 2 and ep.summary["horizons"][-1] == 2
    assert reachable_horizons(robot, evaluation, ControllerSpec(None)) == [2, 12, 13, 16]


def test_variable_path_is_closer_to_long_than_to_short_horizon(evaluation, robot):
    # The paper's Fig. 4 claim, measured on the deterministic fixed-mode paths.
    paths = {n: run_episode(evaluation, robot, ControllerSpec(n)).points for n in (2, 20, None)}
    assert hausdorff(paths[None], paths[20]) < hausdorff(paths[None], paths[2])


def test_horizon_rule_parameters_change_the_switching(train, robot):
    early = run_episode(train, robot.with_rule(threshold=2.5, large_horizon=10), ControllerSpec(None))
    late = run_episode(train, robot.with_rule(threshold=0.3, large_horizon=10), ControllerSpec(None))
    first = {name: ep.summary["horizons"].index(10) for name, ep in (("early", early), ("late", late))}
    assert first["early"] < first["late"]
    assert set(early.summary["horizons"]) == {2, 10}


def test_time_limit_ends_the_run_as_timed_out(train, robot):
    short = dataclasses.replace(train, time_limit=2.0)
    ep = run_episode(short, robot, ControllerSpec(2))
    s = ep.summary
    assert s["timed_out"] and not s["reached_goal"] and not s["collided"]
    assert s["num_solves"] == 20 and s["time_to_goal_s"] is None


def test_a_controller_ignoring_the_robot_radius_is_caught_colliding(train, robot):
    # The solver keeps the robot centre off the box; the plant's disc is 0.2 m: overlap.
    careless = IpoptMPC(dataclasses.replace(robot, robot_radius=0.0), train.obstacles)
    ep = run_episode(train, robot, ControllerSpec(20), solver=careless)
    s = ep.summary
    assert s["collided"] and not s["reached_goal"] and not s["timed_out"]
    assert s["min_clearance_m"] < -robot.collision_tolerance


def test_realtime_mode_advances_by_measured_solve_time(train, robot):
    ep = run_episode(train, robot, ControllerSpec(2, mode="realtime"))
    s = ep.summary
    assert s["reached_goal"] and not s["collided"]
    # Simulated time is the sum of the controller steps' wall times.
    assert s["total_time_s"] == pytest.approx(ep.solve_ms.sum() / 1e3, rel=1e-9)
    assert s["solves_per_s"] == pytest.approx(s["num_solves"] / s["total_time_s"], rel=1e-9)
    assert np.allclose(np.diff(ep.t), ep.solve_ms[:-1] / 1e3)
    # Many solves per period: the paper's dense, free-running loop.
    assert s["num_solves"] > 5 * s["total_time_s"] / robot.period
    assert SolveStatus.FALLBACK.name.lower() in s["solve_status_counts"]


@pytest.mark.slow
@pytest.mark.parametrize(
    "spec",
    [
        ControllerSpec(2),
        ControllerSpec(10),
        ControllerSpec(10, cbf=True),
        ControllerSpec(20),
        ControllerSpec(None),
    ],
    ids=lambda c: c.slug,
)
def test_realtime_evaluation_starts_reach_the_goal(robot, spec):
    # Table 1's setting on the first three of the 20 evaluation starts (~20 s per run).
    from vhmpc_jax.config import CONFIG_DIR, load_scenario_set

    sset = load_scenario_set(CONFIG_DIR / "scenarios" / "paper_eval_starts.toml")
    for scenario in sset.scenarios[:3]:
        s = run_episode(scenario, robot, dataclasses.replace(spec, mode="realtime")).summary
        assert s["reached_goal"] and not s["collided"], (scenario.start, s)
        assert s["min_clearance_m"] > -robot.collision_tolerance


def test_fixed_mode_real_time_fun_comes_from_the_timing_model(train, robot):
    from vhmpc_jax.loop.reference import timing_model

    ep = run_episode(train, robot, ControllerSpec(None))
    s = ep.summary
    model = timing_model()
    expected = len(ep.horizon) / sum(model.a + model.b * n for n in ep.horizon)
    assert s["modelled_solves_per_s"] == pytest.approx(expected, rel=1e-12)
    assert s["real_time_fun"] == pytest.approx(robot.objectives.c1 - expected, rel=1e-12)
    again = run_episode(train, robot, ControllerSpec(None)).summary
    assert again["real_time_fun"] == s["real_time_fun"]  # deterministic, unlike solves_per_s
