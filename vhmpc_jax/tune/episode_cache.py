"""Episodes already run, found again by their horizon choices (the JAX evaluator's cache).

Notation
--------
n_k    : the horizon an episode's rule chose at its k-th solve
d_k    : the obstacles' signed distances at that solve's state (C,), inf for padding slots
prefix : (n_0, …, n_{k−1}); in the fixed plant mode it determines the state, the warm
         start and d_k at solve k (:mod:`vhmpc_jax.loop.tree` rests on the same fact)

Individuals that differ only in Algorithm 1's parameters run the same episode whenever
their rules choose the same horizons at every solve, and late in a search most of a
generation does (the tree evaluator reads 90 % of its steps from earlier generations).
An :class:`EpisodeCache` keeps, per scenario, a trie of the episodes run so far: a node
per prefix with d_k, its children by horizon, and the episode's summary where an episode
ends there. Looking an individual up walks the trie applying its rule
(:func:`vhmpc_jax.horizon.select_horizon`, the reference loop's Algorithm 1) to each
node's d_k and d_{k−1}; it is found when the walk reaches an end, else it must run. The
summary does not depend on the rule, so a found individual gets exactly the summary its
own run would give, up to one thing: d_k is recomputed here from the recorded state with
NumPy, so a threshold within rounding (~1e-16 m) of a distance could be decided
otherwise than the JAX loop decides it. Only whole episodes are reused: the states and warm starts of
unfinished prefixes are not kept, so a new episode runs from its start.
"""

from __future__ import annotations

import numpy as np

from vhmpc_jax.config import HorizonRule, RobotConfig, Scenario
from vhmpc_jax.horizon import select_horizon
from vhmpc_jax.obstacles import distances


class _Node:
    """One prefix: the distances at its solve, its children by horizon, and the summary of
    the episode that ends after it (None where none does)."""

    __slots__ = ("dist", "kids", "end")

    def __init__(self, dist: np.ndarray | None):
        self.dist = dist
        self.kids: dict[int, _Node] = {}
        self.end: dict | None = None


class EpisodeCache:
    """Finished episodes of each scenario of a tuner configuration, by horizon choices.
    The distances and Algorithm 1 are the reference loop's (``obstacles.distances``,
    ``horizon.select_horizon``)."""

    def __init__(self, scenarios: tuple[Scenario, ...] | list[Scenario], robot: RobotConfig):
        self.scenarios = list(scenarios)
        self.n_min, self.n_max = robot.horizon_min, robot.horizon_max
        self._sizes = [[ob.size for ob in s.obstacles] for s in self.scenarios]
        self._roots: list[_Node | None] = [None] * len(self.scenarios)
        self.hits = 0
        self.misses = 0

    def _distances(self, j: int, x) -> np.ndarray:
        return distances(self.scenarios[j].obstacles, np.asarray(x)[:2])

    def find(self, j: int, rule: HorizonRule) -> dict | None:
        """The summary of the episode that ``rule`` runs in scenario j, if it was run (counted
        in ``hits`` / ``misses``)."""
        node, prev = self._roots[j], None
        while node is not None and node.end is None:
            n = select_horizon(rule, node.dist, prev, self._sizes[j], self.n_min, self.n_max)
            prev, node = node.dist, node.kids.get(n)
        if node is None:
            self.misses += 1
            return None
        self.hits += 1
        return node.end

    def add(self, j: int, states: np.ndarray, horizons: np.ndarray, summary: dict) -> None:
        """Record an episode of scenario j: its states (k, 3) and horizons (k,) at its
        solves, in order, and its summary."""
        if self._roots[j] is None:
            self._roots[j] = _Node(self._distances(j, states[0]) if len(states) else None)
        node = self._roots[j]
        for k, n in enumerate(horizons):
            child = node.kids.get(int(n))
            if child is None:
                # the state after this solve is the next solve's (none after the last)
                child = _Node(self._distances(j, states[k + 1]) if k + 1 < len(states) else None)
                node.kids[int(n)] = child
            node = child
        node.end = summary
