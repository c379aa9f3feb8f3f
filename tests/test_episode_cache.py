"""The JAX evaluator's episode cache: an episode is found exactly when one with the same
horizon choices was run, and then it is that episode."""

from __future__ import annotations

from hypothesis import given, settings
from hypothesis import strategies as st

from vhmpc_jax.loop.reference import ControllerSpec, run_episode
from vhmpc_jax.tune.episode_cache import EpisodeCache


@settings(max_examples=10, deadline=None)
@given(
    rules=st.lists(
        st.tuples(st.sampled_from([0.3, 0.9, 0.9 + 1e-6, 1.5, 2.5]), st.sampled_from([2, 8, 16])),
        min_size=4,
        max_size=6,
    )
)
def test_an_episode_is_found_exactly_when_one_with_its_horizons_was_run(rules, train, robot):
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
        ep = run_episode(train, r, ControllerSpec(None))
        got = cache.find(0, r.horizon_rule)
        if got is None:
            assert all(s["horizons"] != ep.summary["horizons"] for s in run)
        else:
            assert got["horizons"] == ep.summary["horizons"] and same(got, ep.summary)
        cache.add(0, ep.x, ep.horizon, ep.summary)
        run.append(ep.summary)
    assert cache.hits + cache.misses == len(rules)
