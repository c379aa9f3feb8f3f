"""Configuration files: the shipped ones load; malformed ones give one-line errors."""

from __future__ import annotations

import math
import subprocess
import sys

import numpy as np
import pytest

from vhmpc_jax.config import (
    CONFIG_DIR,
    ConfigError,
    RobotConfig,
    check_compatible,
    load_robot,
    load_scenario,
    load_scenario_set,
    random_starts,
)

SCENARIOS = CONFIG_DIR / "scenarios"
ROBOTS = CONFIG_DIR / "robot"

GOOD_SCENARIO = """
name = "t"
start = [0.0, 0.0, 0.0]
goal = [5.0, 5.0, 0.0]
[[obstacles]]
type = "box"
min = [2.0, 2.0]
max = [3.0, 3.0]
"""


def test_shipped_robot_files_hold_the_papers_values(robot, real_robot):
    assert robot == RobotConfig(source=robot.source, ipopt=robot.ipopt)
    assert (real_robot.period, real_robot.v_max, real_robot.robot_radius) == (0.5, 0.1, 0.06)
    assert real_robot.q == robot.q and real_robot.horizon_rule == robot.horizon_rule
    assert dict(robot.ipopt)["mu_init"] == 1e-4


def test_shipped_scenarios(train, evaluation, real, robot):
    assert train.obstacles[0].size == pytest.approx(robot.horizon_rule.training_size)
    assert [ob.kind for ob in evaluation.obstacles] == ["box", "circle", "box"]
    assert real.start == (0.0, 0.0, 0.0) and real.goal == (4.0, 4.0, 0.0)
    assert evaluation.time_limit == 30.0


def test_evaluation_start_set_is_seeded_and_inside_the_region():
    sset = load_scenario_set(SCENARIOS / "paper_eval_starts.toml")
    starts = np.array([s.start for s in sset.scenarios])
    assert starts.shape == (20, 3)
    assert tuple(starts[0]) == (1.0, 1.0, 0.0)
    assert np.all((starts[1:, :2] > 0) & (starts[1:, :2] < 2)) and np.all(starts[:, 2] == 0)
    assert np.array_equal(starts[1:], random_starts(603, 19, (0, 2), (0, 2), 0.0))
    again = load_scenario_set(SCENARIOS / "paper_eval_starts.toml")
    assert again == sset


def test_a_plain_scenario_is_a_set_of_one():
    sset = load_scenario_set(SCENARIOS / "paper_train.toml")
    assert len(sset.scenarios) == 1


BAD_SCENARIOS = [
    ("not toml = = 1", "not valid TOML"),
    ("colour = 'red'\n" + GOOD_SCENARIO, "unknown key 'colour'"),
    (GOOD_SCENARIO + "colour = 'red'\n", "unknown key 'obstacles[0].colour'"),
    (GOOD_SCENARIO.replace('name = "t"', "name = 3"), "key 'name': expected a string"),
    (
        GOOD_SCENARIO.replace("start = [0.0, 0.0, 0.0]", "start = [0.0, 0.0]"),
        "key 'start': expected [x, y, theta]",
    ),
    (GOOD_SCENARIO.replace("start = [0.0, 0.0, 0.0]", 'start = ["a", 0, 0]'), "key 'start'"),
    (
        GOOD_SCENARIO.replace("goal = [5.0, 5.0, 0.0]\n", ""),
        "key 'goal': expected [x, y, theta] (3 numbers), it is missing",
    ),
    ("time_limit = -1\n" + GOOD_SCENARIO, "key 'time_limit': expected a positive time"),
    ("time_limit = true\n" + GOOD_SCENARIO, "key 'time_limit'"),
    (
        GOOD_SCENARIO.replace('type = "box"', 'type = "cone"'),
        "key 'obstacles[0].type': expected one of 'box', 'circle'",
    ),
    (
        GOOD_SCENARIO.replace("max = [3.0, 3.0]", "max = [1.0, 3.0]"),
        "key 'obstacles[0].max': expected a corner",
    ),
    (
        GOOD_SCENARIO.replace("max = [3.0, 3.0]", "max = [3.0, 3.0]\nradius = 1"),
        "unknown key 'obstacles[0].radius'",
    ),
    (
        GOOD_SCENARIO + '[[obstacles]]\ntype = "circle"\ncenter = [4, 1]\nradius = -0.5\n',
        "key 'obstacles[1].radius': expected a positive radius",
    ),
    (GOOD_SCENARIO + '[[obstacles]]\ntype = "circle"\ncenter = [4, 1]\n', "key 'obstacles[1].radius'"),
    (
        GOOD_SCENARIO.replace("start = [0.0, 0.0, 0.0]", "start = [2.5, 2.5, 0.0]"),
        "key 'start': expected a pose outside every obstacle (it lies inside obstacles[0]",
    ),
    (
        GOOD_SCENARIO.replace("goal = [5.0, 5.0, 0.0]", "goal = [2.1, 2.9, 0.0]"),
        "key 'goal': expected a pose outside",
    ),
    (GOOD_SCENARIO.replace("[[obstacles]]", "obstacles = 3\n[x]"), "key 'obstacles'"),
    ('name = "t"\nstart = [0,0,0]\ngoal = [1,1,nan]\n', "key 'goal'"),
]


@pytest.mark.parametrize("text, message", BAD_SCENARIOS)
def test_bad_scenarios_name_file_and_key(tmp_path, text, message):
    path = tmp_path / "bad_scenario.toml"
    path.write_text(text)
    with pytest.raises(ConfigError) as err:
        load_scenario(path)
    msg = str(err.value)
    assert msg.startswith(str(path) + ": ")
    assert message in msg
    assert "\n" not in msg


GOOD_ROBOT = (ROBOTS / "paper_sim.toml").read_text()

BAD_ROBOTS = [
    (GOOD_ROBOT.replace("period = 0.1", "period = 0"), "key 'period': expected a positive number"),
    (GOOD_ROBOT.replace("period = 0.1", 'period = "fast"'), "key 'period'"),
    (
        GOOD_ROBOT.replace("robot_radius = 0.2", "robot_radius = -0.2"),
        "key 'robot_radius': expected a non-negative",
    ),
    (
        GOOD_ROBOT.replace("horizon_min = 2", "horizon_min = 25"),
        "key 'horizon_max': expected an integer ≥ horizon_min = 25",
    ),
    (GOOD_ROBOT.replace("horizon_min = 2", "horizon_min = 2.5"), "key 'horizon_min': expected an integer"),
    (
        GOOD_ROBOT.replace("Q = [10.0, 10.0, 0.1]", "Q = [10.0, 10.0]"),
        "key 'Q': expected 3 non-negative weights",
    ),
    (GOOD_ROBOT.replace("R = [0.5, 0.05]", "R = [-0.5, 0.05]"), "key 'R'"),
    (GOOD_ROBOT.replace("v_min = -0.5", "v_min = 0.7"), "key 'v_min': expected a number below v_max = 0.5"),
    (
        GOOD_ROBOT.replace("large_horizon = 16", "large_horizon = 30"),
        "key 'horizon_rule.large_horizon': expected an integer in",
    ),
    (
        GOOD_ROBOT.replace('multi_obstacle = "max"', 'multi_obstacle = "first"'),
        "key 'horizon_rule.multi_obstacle'",
    ),
    (GOOD_ROBOT.replace("threshold = 0.9", "treshold = 0.9"), "unknown key 'horizon_rule.treshold'"),
    (GOOD_ROBOT.replace("gamma = 0.3", "gamma = 1.5"), "key 'cbf.gamma': expected a number in (0, 1]"),
    (
        GOOD_ROBOT.replace("mu_init = 1e-4", "mu_init = [1]"),
        "key 'ipopt.mu_init': expected a number or a string",
    ),
    ("wheel_base = 0.3\n" + GOOD_ROBOT, "unknown key 'wheel_base'"),
    ("cbf = 1\n" + GOOD_ROBOT.replace("[cbf]\ngamma = 0.3", ""), "key 'cbf': expected a table"),
]


@pytest.mark.parametrize("text, message", BAD_ROBOTS)
def test_bad_robot_files_name_file_and_key(tmp_path, text, message):
    path = tmp_path / "bad_robot.toml"
    path.write_text(text)
    with pytest.raises(ConfigError) as err:
        load_robot(path)
    msg = str(err.value)
    assert msg.startswith(str(path) + ": ") and message in msg and "\n" not in msg


def test_unknown_ipopt_option_is_reported_when_the_solver_is_built(tmp_path, train):
    from vhmpc_jax.solvers.ipopt import IpoptMPC

    path = tmp_path / "robot.toml"
    path.write_text(GOOD_ROBOT + "\nwheel_base = 0.3\n")  # lands in the [ipopt] table
    robot = load_robot(path)
    with pytest.raises(ConfigError, match=r"table 'ipopt': expected IPOPT options.*wheel_base"):
        IpoptMPC(robot, train.obstacles).prepare([2])


def test_missing_file(tmp_path):
    with pytest.raises(ConfigError, match="file not found"):
        load_robot(tmp_path / "nope.toml")


SET_HEAD = 'name = "s"\nscenario = "base.toml"\n'


def test_bad_scenario_sets(tmp_path):
    (tmp_path / "base.toml").write_text(GOOD_SCENARIO)
    cases = [
        ('name = "s"\nscenario = "missing.toml"\n', "missing.toml: file not found"),
        ('name = "s"\nscenario = "base.toml"\nstarts = [[1, 2]]\n', "key 'starts'"),
        (
            'name = "s"\nscenario = "base.toml"\nstarts = [[2.5, 2.5, 0]]\n',
            "key 'starts[1]': expected a pose outside",
        ),
        ('name = "s"\nscenario = "base.toml"\ninclude_base_start = 1\n', "key 'include_base_start'"),
        (
            SET_HEAD + "[random_starts]\ncount = 0\nseed = 1\nx = [0, 1]\ny = [0, 1]\n",
            "key 'random_starts.count'",
        ),
        (
            SET_HEAD + "[random_starts]\ncount = 2\nseed = 1\nx = [1, 0]\ny = [0, 1]\n",
            "key 'random_starts.x'",
        ),
        ('name = "s"\nscenario = "base.toml"\ninclude_base_start = false\n', "at least one start"),
    ]
    for text, message in cases:
        path = tmp_path / "set.toml"
        path.write_text(text)
        with pytest.raises(ConfigError) as err:
            load_scenario_set(path)
        assert message in str(err.value), (text, str(err.value))


def test_start_too_close_for_the_robot_radius(tmp_path, robot):
    path = tmp_path / "close.toml"
    path.write_text(GOOD_SCENARIO.replace("start = [0.0, 0.0, 0.0]", "start = [1.9, 2.5, 0.0]"))
    scenario = load_scenario(path)  # the centre is outside the box: a valid scenario file
    with pytest.raises(ConfigError, match=r"key 'start': expected a pose at least robot_radius = 0.2 m"):
        check_compatible(scenario, robot)


def test_cli_reports_a_bad_file_in_one_line_without_traceback(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text(GOOD_SCENARIO.replace("min = [2.0, 2.0]", "min = [2.0]"))
    proc = subprocess.run(
        [sys.executable, "-m", "vhmpc_jax.simulate", "--scenario", str(bad), "--out", str(tmp_path / "o")],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert proc.returncode == 2
    assert proc.stderr.strip().count("\n") == 0
    assert "Traceback" not in proc.stderr
    assert f"{bad}: key 'obstacles[0].min': expected a list of 2 numbers" in proc.stderr
    assert not (tmp_path / "o").exists()


def test_rule_conversion_is_per_unit_size(robot):
    r = robot.with_rule(threshold=1.2, large_horizon=10).horizon_rule
    assert r.k == pytest.approx(1.2 / math.sqrt(2)) and r.large_per_size == pytest.approx(10 / math.sqrt(2))


def test_random_obstacle_fields_are_seeded_clear_of_start_and_goal_and_validated(tmp_path):
    from vhmpc_jax.config import CONFIG_DIR, load_scenario_set

    path = CONFIG_DIR / "scenarios" / "random_fields.toml"
    a, b = load_scenario_set(path), load_scenario_set(path)
    assert len(a.scenarios) == 8 and a == b  # the seed fixes every field
    fields = {s.obstacles for s in a.scenarios}
    assert len(fields) == 8 and all(len(f) == 3 for f in fields)
    for s in a.scenarios:
        for ob in s.obstacles:
            for pose in (s.start, s.goal):
                assert float(ob.signed_distance(np.array(pose[:2]))) > 0.6
    bad = tmp_path / "bad.toml"
    base = f'name = "x"\nscenario = "{CONFIG_DIR}/scenarios/paper_train.toml"\n'
    for table, message in (
        (
            "fields = 0\ncount = 1\nseed = 1\nx = [0, 1]\ny = [0, 1]\nsize = [0.1, 0.2]",
            "random_obstacles.fields",
        ),
        (
            "fields = 1\ncount = 1\nseed = 1\nx = [0, 1]\ny = [0, 1]\nsize = [0.2, 0.1]",
            "random_obstacles.size",
        ),
        (
            "fields = 1\ncount = 1\nseed = 1\nx = [0, 1]\ny = [0, 1]\nsize = [0.1, 0.2]\nkinds = ['star']",
            "kinds",
        ),
        (
            "fields = 1\ncount = 1\nseed = 1\nx = [0, 1]\ny = [0, 1]\nsize = [0.1, 0.2]\nshape = 1",
            "unknown key",
        ),
    ):
        bad.write_text(base + "[random_obstacles]\n" + table + "\n")
        with pytest.raises(ConfigError, match=message):
            load_scenario_set(bad)
