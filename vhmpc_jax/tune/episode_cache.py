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
(:func:`vhmpc_jax.horizon.algorithm1`, the reference loop's Algorithm 1) to each
node's d_k and d_{k−1}; it is found when the walk reaches an end, else it must run. The
summary does not depend on the rule, so a found individual gets exactly the summary its
own run would give, up to one thing: d_k is recomputed here from the recorded state with
NumPy, so a threshold within rounding (~1e-16 m) of a distance could be decided
otherwise than the JAX loop decides it. Only whole episodes are reused: the states and warm starts of
unfinished prefixes are not kept, so a new episode runs from its start.

The tuner checkpoints the cache with its generation (:meth:`EpisodeCache.state`,
:meth:`EpisodeCache.restore`): a resumed search finds what the uninterrupted one finds,
so it runs the same episodes in the same batches and gets the same objectives (the pool's
result for an episode depends, at rounding level, on the batch it ran in).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from vhmpc_jax.config import ConfigError, HorizonRule, RobotConfig, Scenario
from vhmpc_jax.horizon import algorithm1
from vhmpc_jax.obstacles import distances


class _Node:
    """One prefix: its row in its scenario's :class:`_Table`, the distances at its solve,
    its children by horizon, and the summary of the episode that ends after it (None
    where none does)."""

    __slots__ = ("index", "dist", "kids", "end")

    def __init__(self, index: int, dist: np.ndarray | None):
        self.index = index
        self.dist = dist
        self.kids: dict[int, _Node] = {}
        self.end: dict | None = None


class _Table:
    """A scenario's trie as the arrays of a checkpoint, grown as nodes are added (so that
    writing it every generation costs a copy, not a walk): per node in the order added
    (parents before children) (parent, horizon, has distances) and its distances (NaN
    where it has none), and the ends' nodes with their summaries as JSON's types, each
    without its horizons (the path to its node)."""

    def __init__(self, C: int):
        self.n = 0
        self.nodes = np.zeros((64, 3), np.int64)
        self.dist = np.full((64, C), np.nan)
        self.ends: list[int] = []
        self.summaries: list[dict] = []
        self.end_of: dict[int, int] = {}  # node → its position in ends

    def node(self, parent: int, n: int, dist: np.ndarray | None) -> _Node:
        if self.n == len(self.nodes):
            self.nodes = np.concatenate([self.nodes, np.zeros_like(self.nodes)])
            self.dist = np.concatenate([self.dist, np.full_like(self.dist, np.nan)])
        self.nodes[self.n] = (parent, n, dist is not None)
        if dist is not None:
            self.dist[self.n] = dist
        self.n += 1
        return _Node(self.n - 1, dist)

    def end(self, node: _Node, summary: dict) -> None:
        plain = _plain({k: v for k, v in summary.items() if k != "horizons"})
        if node.index in self.end_of:
            self.summaries[self.end_of[node.index]] = plain
        else:
            self.end_of[node.index] = len(self.ends)
            self.ends.append(node.index)
            self.summaries.append(plain)
        node.end = summary


class EpisodeCache:
    """Finished episodes of each scenario of a tuner configuration, by horizon choices.
    The distances and Algorithm 1 are the reference loop's (``obstacles.distances``,
    ``horizon.algorithm1``, which ``horizon.select_horizon`` calls)."""

    def __init__(self, scenarios: tuple[Scenario, ...] | list[Scenario], robot: RobotConfig):
        self.scenarios = list(scenarios)
        self.n_min, self.n_max = robot.horizon_min, robot.horizon_max
        self._sizes = [[ob.size for ob in s.obstacles] for s in self.scenarios]
        self._roots: list[_Node | None] = [None] * len(self.scenarios)
        self._tables = [_Table(len(z)) for z in self._sizes]
        self.hits = 0
        self.misses = 0

    def _distances(self, j: int, x) -> np.ndarray:
        return distances(self.scenarios[j].obstacles, np.asarray(x)[:2])

    def find(self, j: int, rule: HorizonRule) -> dict | None:
        """The summary of the episode that ``rule`` runs in scenario j, if it was run (counted
        in ``hits`` / ``misses``)."""
        return self.find_all(j, [rule])[0]

    def find_all(self, j: int, rules: Sequence[HorizonRule]) -> list[dict | None]:
        """:meth:`find` for each of ``rules``, walking them down the trie together: one
        Algorithm 1 call per depth for every rule still walking (the reference loop's
        ``horizon.algorithm1`` over their rows), instead of one per node and rule."""
        out: list[dict | None] = [None] * len(rules)
        root, C = self._roots[j], len(self._sizes[j])
        walking = list(range(len(rules))) if root is not None else []
        node = [root] * len(rules)
        prev = np.full((len(rules), C), -np.inf)  # nothing is approaching at the first step
        k = np.array([[r.k] for r in rules], float).reshape(-1, 1)
        big = np.array([[r.large_per_size] for r in rules], float).reshape(-1, 1)
        sizes, valid = np.asarray(self._sizes[j], float), np.ones(C, bool)
        for last in {r.multi_obstacle == "last" for r in rules}:
            group = [i for i in walking if (rules[i].multi_obstacle == "last") == last]
            while group:
                ended = [i for i in group if node[i].end is not None]
                for i in ended:
                    out[i] = node[i].end
                group = [i for i in group if node[i].end is None]
                if not group:
                    break
                dist = np.array([node[i].dist for i in group], float).reshape(len(group), C)
                n = algorithm1(
                    np, dist, prev[group], sizes, valid, k[group], big[group], self.n_min, self.n_max, last
                )
                prev[group] = dist
                for i, ni in zip(group, n.tolist(), strict=True):
                    node[i] = node[i].kids.get(ni)
                group = [i for i in group if node[i] is not None]
        found = sum(o is not None for o in out)
        self.hits += found
        self.misses += len(rules) - found
        return out

    def add(self, j: int, states: np.ndarray, horizons: np.ndarray, summary: dict) -> None:
        """Record an episode of scenario j: its states (k, 3) and horizons (k,) at its
        solves, in order, and its summary (the last one recorded for the same horizons is kept)."""
        table = self._tables[j]
        if self._roots[j] is None:
            self._roots[j] = table.node(-1, -1, self._distances(j, states[0]) if len(states) else None)
        node = self._roots[j]
        for k, n in enumerate(horizons):
            child = node.kids.get(int(n))
            if child is None:
                # the state after this solve is the next solve's (none after the last)
                nxt = self._distances(j, states[k + 1]) if k + 1 < len(states) else None
                child = node.kids[int(n)] = table.node(node.index, int(n), nxt)
            node = child
        table.end(node, summary)

    def state(self) -> tuple[dict, dict]:
        """The cache as (arrays, JSON-able data) for a checkpoint; :meth:`restore` reads them.

        Per scenario with episodes (key ``s<j>``): its trie as ``nodes`` (n, 3) = (parent,
        horizon, has distances), in the order added (the root first, its parent and
        horizon −1), ``dist`` (n, C) (NaN rows where a node has none; absent where C = 0:
        orbax writes no empty array) and ``ends``, the nodes where episodes end, with their
        summaries (:class:`_Table`)."""
        arrays: dict = {}
        data: dict = {"hits": self.hits, "misses": self.misses, "summaries": {}}
        for j, t in enumerate(self._tables):
            if t.n == 0:
                continue
            table = {"nodes": t.nodes[: t.n].copy()}
            if t.dist.shape[1]:
                table["dist"] = t.dist[: t.n].copy()
            if t.ends:
                table["ends"] = np.asarray(t.ends, np.int64)
            arrays[f"s{j}"] = table
            data["summaries"][f"s{j}"] = list(t.summaries)
        return arrays, data

    def restore(self, arrays: dict, data: dict, where: str = "the checkpoint") -> None:
        """Replace the cache's contents by a :meth:`state` (a ConfigError naming ``where``
        and what was expected if it is not one of this configuration's; the cache is
        then left as it was)."""
        roots: list[_Node | None] = [None] * len(self.scenarios)
        tables = [_Table(len(z)) for z in self._sizes]
        summaries = data.get("summaries", {})
        for key, entry in arrays.items():
            j = int(key[1:]) if key[:1] == "s" and key[1:].isdigit() else -1
            C = len(self._sizes[j]) if 0 <= j < len(self.scenarios) else -1
            nodes = np.asarray(entry.get("nodes", np.zeros((0, 3))))
            dist = np.asarray(entry["dist"]) if C > 0 and "dist" in entry else np.zeros((len(nodes), 0))
            ends = np.asarray(entry.get("ends", np.zeros(0, np.int64)), np.int64)
            ok = (
                C >= 0
                and nodes.ndim == 2
                and nodes.shape[1] == 3
                and len(nodes) > 0
                and dist.shape == (len(nodes), C)
                and len(summaries.get(key, ())) == len(ends)
                and np.all((nodes[1:, 0] >= 0) & (nodes[1:, 0] < np.arange(1, len(nodes))))
                and np.all((ends >= 0) & (ends < len(nodes)))
            )
            if not ok:
                raise ConfigError(
                    f"{where}: episode cache entry {key!r}: expected a trie of one of the configuration's "
                    f"{len(self.scenarios)} scenario(s) (nodes (n, 3) with parents before children, "
                    "distances (n, obstacles), one summary per end)"
                )
            t = tables[j]
            order = [t.node(int(r[0]), int(r[1]), dist[i] if r[2] else None) for i, r in enumerate(nodes)]
            path: list[list[int]] = [[]]
            for i in range(1, len(nodes)):
                parent, n = int(nodes[i, 0]), int(nodes[i, 1])
                order[parent].kids[n] = order[i]
                path.append(path[parent] + [n])
            for i, summary in zip(ends, summaries[key], strict=True):
                t.end(order[i], {**summary, "horizons": path[i]})
            roots[j] = order[0]
        self._roots, self._tables = roots, tables
        self.hits, self.misses = int(data.get("hits", 0)), int(data.get("misses", 0))


def _plain(v):
    """A summary's values as JSON's own types (NumPy scalars and arrays as Python's)."""
    if isinstance(v, dict):
        return {k: _plain(x) for k, x in v.items()}
    if isinstance(v, list | tuple | np.ndarray):
        return [_plain(x) for x in v]
    return v.item() if isinstance(v, np.generic) else v
