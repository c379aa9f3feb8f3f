"""Episode trees: the IPOPT reference's episodes, sharing their common steps, bit for bit."""

from __future__ import annotations

import json

import numpy as np
import pytest

from experiments import tree_rate
from vhmpc_jax.config import CONFIG_DIR, load_robot, load_scenario
from vhmpc_jax.loop.reference import ControllerSpec, run_episode
from vhmpc_jax.loop.tree import EpisodeTree, TreePool

ROBOT = load_robot(CONFIG_DIR / "robot" / "paper_sim.toml")
TRAIN = load_scenario(CONFIG_DIR / "scenarios" / "paper_train.toml")


def _drawn_rules(seed: int, count: int) -> list[tuple[float, int]]:
    """Tuner-like individuals: a few distinct thresholds, several sharing an expanded horizon."""
    rng = np.random.default_rng(seed)
    rules = [(float(rng.uniform(0.2, 3.0)), int(rng.integers(2, 21))) for _ in range(count)]
    # neighbours of the first: the same horizon, thresholds a few centimetres apart
    d, n = rules[0]
    rules += [(d + 0.01, n), (d - 0.02, n)]
    return rules


def _same(a, b) -> None:
    """Episode a is episode b: every recorded state, control, horizon and status, exactly."""
    assert np.array_equal(a.x, b.x) and np.array_equal(a.u, b.u)
    assert np.array_equal(a.horizon, b.horizon) and np.array_equal(a.status, b.status)
    assert np.array_equal(a.x_final, b.x_final) and a.t_final == b.t_final
    assert (a.reached_goal, a.collided, a.timed_out) == (b.reached_goal, b.collided, b.timed_out)
    for key in ("real_time_fun", "safe_fun", "rms_curvature", "min_clearance_m"):
        assert a.summary[key] == b.summary[key], key


def test_tree_episodes_are_the_reference_episodes_and_share_steps():
    # Exact equality (no tolerance): the tree runs the reference's own step function on
    # the same inputs, so any difference is a bug in what the tree keys or carries.
    tree = EpisodeTree(TRAIN, ROBOT)
    rules = _drawn_rules(0, 5)
    steps = 0
    for d, n in rules:
        robot = ROBOT.with_rule(d, n)
        ep = tree.run(robot)
        _same(ep, run_episode(TRAIN, robot, ControllerSpec(None)))
        steps += len(ep.t)
    assert tree.solves + tree.reused == steps
    # every episode starts with the same short-horizon approach, and the neighbours share more
    assert tree.reused > 0.2 * steps
    before = tree.solves
    again = tree.run(ROBOT.with_rule(*rules[0]))
    assert tree.solves == before, "an episode run twice must be read from the tree"
    _same(again, run_episode(TRAIN, ROBOT.with_rule(*rules[0]), ControllerSpec(None)))


def test_tree_that_is_dropped_for_memory_gives_the_same_answers():
    tree = EpisodeTree(TRAIN, ROBOT, max_nodes=50)
    a = tree.run(ROBOT.with_rule(0.9, 16))
    b = tree.run(ROBOT.with_rule(0.9, 16))
    assert tree.resets == 1
    _same(a, b)


def test_tree_refuses_a_robot_that_differs_beyond_its_rule():
    tree = EpisodeTree(TRAIN, ROBOT)
    other = load_robot(CONFIG_DIR / "robot" / "paper_real.toml")
    with pytest.raises(ValueError, match="more than its horizon rule"):
        tree.run(other)


def test_pool_returns_each_rule_its_own_summaries_in_order():
    rules = [(0.9, 16), (0.5, 4), (1.3, 16), (0.7, 9)]
    with TreePool([TRAIN], ROBOT, workers=2) as pool:
        first = pool.summaries(rules)
        solved = pool.solves
        again = pool.summaries(rules[::-1])
        assert pool.solves == solved > 0, "the second batch must come from the trees"
        assert pool.reused >= sum(len(s[0]["horizons"]) for s in again)
        assert 0 < pool.largest_tree() <= pool.solves + 1  # a worker's tree: its solved steps and the root
    for (d, n), s, r in zip(rules, first, again[::-1], strict=True):
        ref = run_episode(TRAIN, ROBOT.with_rule(d, n), ControllerSpec(None)).summary
        for key in ("real_time_fun", "safe_fun", "num_solves", "horizons"):
            assert s[0][key] == ref[key] == r[0][key], (d, n, key)


def test_pool_whose_worker_was_killed_says_so():
    import os
    import signal

    with TreePool([TRAIN], ROBOT, workers=1) as pool:
        os.kill(pool.procs[0].pid, signal.SIGKILL)
        pool.procs[0].join(timeout=30)
        with pytest.raises(RuntimeError, match=r"worker 0 died \(exit code -9\)"):
            pool.summaries([(0.9, 16)])


def test_tree_rate_counts_every_step_of_its_episodes_once(tmp_path):
    # experiments.tree_rate (docs/speed.md, "Large batches"): each step of the batch's
    # episodes is either solved or read from a tree, and episodes in one worker share at
    # least their common approach, so fewer steps are solved than the episodes hold
    out = tmp_path / "tree_rate.json"
    assert tree_rate.main(["--batches", "2,6", "--out", str(out)]) == 0
    got = json.loads(out.read_text())["batches"]
    for b, row in got.items():
        assert row["steps_solved"] + row["steps_reused"] == row["steps_in_episodes"], b
        assert row["episodes_per_s"] == pytest.approx(int(b) / row["seconds"])
        assert 0 <= row["reached_goal"] <= int(b)
    assert got["6"]["steps_solved"] < got["6"]["steps_in_episodes"]
    with pytest.raises(SystemExit):
        tree_rate.main(["--batches", "2,x"])
