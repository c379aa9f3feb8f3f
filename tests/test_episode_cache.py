"""The JAX evaluator's episode cache: an episode is found exactly when one with the same
horizon choices was run, and then it is that episode."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from vhmpc_jax.config import ConfigError
from vhmpc_jax.loop.reference import ControllerSpec, run_episode
from vhmpc_jax.tune.episode_cache import EpisodeCache
from vhmpc_jax.tune.search import COLUMNS, Checkpoints, State


@pytest.fixture(scope="module")
def episode(train, robot):
    """The IPOPT episode of the training scenario under a rule (threshold, largeHorizon),
    run once per rule for the module (in the fixed mode an episode is a function of its
    rule; the drawn lists repeat rules)."""
    runs: dict[tuple[float, int], object] = {}

    def get(threshold: float, large: int):
        if (threshold, large) not in runs:
            r = robot.with_rule(threshold, large)
            runs[threshold, large] = run_episode(train, r, ControllerSpec(None))
        return runs[threshold, large]

    return get


@settings(max_examples=10, deadline=None)
@given(
    rules=st.lists(
        st.tuples(st.sampled_from([0.3, 0.9, 0.9 + 1e-6, 1.5, 2.5]), st.sampled_from([2, 8, 16])),
        min_size=4,
        max_size=6,
    )
)
def test_an_episode_is_found_exactly_when_one_with_its_horizons_was_run(rules, train, robot, episode):
    # IPOPT episodes (deterministic for a horizon sequence, and the same distances and
    # Algorithm 1 the cache applies) of drawn rules, looked up before each is added:
    # a found summary must be one with the rule's own horizons (and then its whole
    # summary), and a miss must mean no episode run so far had them.
    measured = ("mean_solve_ms", "solves_per_s")  # wall-clock figures of the IPOPT run

    def same(a: dict, b: dict) -> bool:
        return {k: v for k, v in a.items() if k not in measured} == {
            k: v for k, v in b.items() if k not in measured
        }

    cache = EpisodeCache([train], robot)
    run: list[dict] = []
    for threshold, large in rules:
        r = robot.with_rule(threshold, large)
        ep = episode(threshold, large)
        got = cache.find(0, r.horizon_rule)
        if got is None:
            assert all(s["horizons"] != ep.summary["horizons"] for s in run)
        else:
            assert got["horizons"] == ep.summary["horizons"] and same(got, ep.summary)
        cache.add(0, ep.x, ep.horizon, ep.summary)
        run.append(ep.summary)
    assert cache.hits + cache.misses == len(rules)


@pytest.fixture(scope="module")
def saved(train, robot, episode, tmp_path_factory):
    """A cache of IPOPT episodes of a few rules (each looked up before it is added), and
    the same cache saved in the tuner's orbax checkpoint and restored into a new cache."""
    cache = EpisodeCache([train], robot)
    for threshold, large in [(0.3, 2), (0.9, 16), (1.5, 8), (2.5, 20)]:
        r = robot.with_rule(threshold, large)
        ep = episode(threshold, large)
        assert cache.find(0, r.horizon_rule) is None
        cache.add(0, ep.x, ep.horizon, ep.summary)
    out = tmp_path_factory.mktemp("ckpt")
    ckpt = Checkpoints(out)
    one = dict(pop_X=np.zeros((1, 2)), pop_F=np.zeros((1, 2)), pop_rank=np.ones(1), pop_crowding=np.zeros(1))
    history = np.zeros((1, len(COLUMNS)))
    ckpt.save(State(generation=0, history=history, hypervolume=np.zeros(1), evaluator=cache.state(), **one))
    ckpt.close()
    ckpt = Checkpoints(out)
    restored_state = ckpt.latest()
    ckpt.close()
    restored = EpisodeCache([train], robot)
    restored.restore(*restored_state.evaluator)
    return cache, restored, (restored.hits, restored.misses)


def test_a_restored_cache_keeps_its_counters_and_every_whole_summary(saved, robot):
    cache, restored, counters = saved
    assert counters == (0, 4)  # the saved cache's when it was saved
    for threshold, large in [(0.3, 2), (0.9 + 1e-6, 16), (1.5, 8), (2.5, 20)]:
        r = robot.with_rule(threshold, large).horizon_rule
        want, got = cache.find(0, r), restored.find(0, r)
        # the whole summary, its horizons rebuilt from the trie's path
        assert want is not None and got == want and got["horizons"] == want["horizons"]


@settings(max_examples=100, deadline=None)
@given(threshold=st.floats(0.2, 3.0), large=st.integers(2, 20))
def test_a_restored_cache_finds_a_drawn_rule_exactly_when_the_saved_one_does(threshold, large, saved, robot):
    cache, restored, _ = saved
    r = robot.with_rule(threshold, large).horizon_rule
    want, got = cache.find(0, r), restored.find(0, r)
    assert got == want  # both None, or the same summary


def test_a_cache_entry_that_is_not_a_trie_of_the_configuration_is_refused(saved, train, robot):
    cache, _, _ = saved
    arrays, data = cache.state()
    bad = {"s0": {**arrays["s0"], "nodes": arrays["s0"]["nodes"][:, :2]}}
    with pytest.raises(ConfigError, match=r"ckpt/7: episode cache entry 's0'"):
        EpisodeCache([train], robot).restore(bad, data, "ckpt/7")
    with pytest.raises(ConfigError, match=r"entry 's1'.*1 scenario"):
        EpisodeCache([train], robot).restore(
            {"s1": arrays["s0"]}, {"summaries": {"s1": data["summaries"]["s0"]}}, "c"
        )
    kept = EpisodeCache([train], robot)
    kept.restore(arrays, data)
    with pytest.raises(ConfigError):  # a refused restore leaves the cache as it was
        kept.restore(bad, data, "c")
    assert kept.find(0, robot.with_rule(0.3, 2).horizon_rule) is not None


@settings(max_examples=60, deadline=None)
@given(
    rules=st.lists(
        st.tuples(st.floats(0.2, 3.0), st.integers(2, 20), st.sampled_from(["max", "last"])),
        min_size=1,
        max_size=12,
    )
)
def test_rules_walked_together_find_what_each_finds_alone(rules, saved, robot):
    # find_all walks the rules down the trie together, leaving at different depths.
    cache, _, _ = saved
    rs = [dataclasses.replace(robot.with_rule(t, n).horizon_rule, multi_obstacle=m) for t, n, m in rules]
    hits, misses = cache.hits, cache.misses
    alone = [cache.find(0, r) for r in rs]
    assert cache.hits - hits == sum(a is not None for a in alone)
    hits, misses = cache.hits, cache.misses
    assert cache.find_all(0, rs) == alone
    assert (cache.hits - hits, cache.misses - misses) == (
        sum(a is not None for a in alone),
        sum(a is None for a in alone),
    )
