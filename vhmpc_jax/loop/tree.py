"""IPOPT reference closed loops that share the steps they have in common.

In the fixed plant mode the reference loop (:mod:`vhmpc_jax.loop.reference`) is a
deterministic function of its scenario and of the horizons it chose: the state, the warm
start and the distances after k steps depend on Algorithm 1's parameters only through the
horizons N_0 … N_{k−1}. Two individuals of a tuner's population therefore run the same
solves until their horizon choices first differ; the short-horizon approach to the
obstacle is common to all of them, and individuals with nearby thresholds and the same
expanded horizon share most of their run.

:class:`EpisodeTree` keeps every step it has solved in a tree whose edges are the
horizon chosen at a step. An episode walks down from the root, choosing each horizon with
its own Algorithm 1 parameters, and solves only where no earlier episode went: the
result is the reference loop's, from the same code (``advance``), to the last bit of every
recorded state and control (``tests/test_tree.py``). Only the measured wall time of a
reused step is the one measured when it was first solved; the fixed mode's objectives do
not use it (realTimeFun comes from the timing model there).

:class:`TreePool` runs trees in worker processes, one per core: each cell of the decision
space (expanded horizon, threshold bin) is owned by one worker, so the episodes that share
steps meet in the same tree.
"""

from __future__ import annotations

import multiprocessing
import traceback
from collections.abc import Sequence

import numpy as np

from vhmpc_jax.config import RobotConfig, Scenario, check_compatible
from vhmpc_jax.loop.reference import (
    ControllerSpec,
    Episode,
    LoopState,
    StepRow,
    advance,
    choose_horizon,
    finished,
    initial_state,
    make_episode,
)
from vhmpc_jax.solvers.ipopt import IpoptMPC


class _Node:
    __slots__ = ("state", "row", "collided", "children")

    def __init__(self, state: LoopState, row: StepRow | None, collided: bool):
        self.state, self.row, self.collided = state, row, collided
        self.children: dict[int, _Node] = {}


class EpisodeTree:
    """Fixed-mode Algorithm 1 episodes of one scenario and robot, for any horizon rule.

    ``max_nodes`` bounds the memory: when a run would grow the tree past it, the tree is
    dropped and starts again from the root (the answers do not change, only what is reused).
    """

    def __init__(self, scenario: Scenario, robot: RobotConfig, cbf: bool = False, max_nodes: int = 400_000):
        check_compatible(scenario, robot)
        self.scenario, self.robot, self.max_nodes = scenario, robot, max_nodes
        self.spec = ControllerSpec(None, cbf=cbf, mode="fixed")
        self.solver = IpoptMPC(robot, scenario.obstacles, cbf=cbf)
        self.solver.prepare(range(robot.horizon_min, robot.horizon_max + 1))
        self._key = _without_rule(robot)
        self.solves = 0  # steps solved
        self.reused = 0  # steps taken from the tree
        self.resets = 0
        self._clear()

    def _clear(self) -> None:
        self.root = _Node(initial_state(self.scenario), None, False)
        self.nodes = 1

    def run(self, robot: RobotConfig) -> Episode:
        """The reference episode of ``robot`` (this tree's robot with its own horizon rule)."""
        if _without_rule(robot) != self._key:
            raise ValueError(
                f"robot {robot.name!r} differs from the tree's {self.robot.name!r} "
                "in more than its horizon rule"
            )
        if self.nodes >= self.max_nodes:
            self._clear()
            self.resets += 1
        node, rows, reached = self.root, [], False
        while not node.collided:
            done, reached = finished(node.state, self.scenario, robot)
            if done:
                break
            n, dist = choose_horizon(node.state, self.scenario, robot, self.spec)
            child = node.children.get(n)
            if child is None:
                row, state, collided = advance(
                    node.state, n, dist, self.solver, self.scenario, robot, self.spec
                )
                child = node.children[n] = _Node(state, row, collided)
                self.nodes += 1
                self.solves += 1
            else:
                self.reused += 1
            rows.append(child.row)
            node = child
        return make_episode(self.scenario, robot, self.spec, rows, node.state, reached, node.collided)


def _without_rule(robot: RobotConfig) -> RobotConfig:
    """The robot with a neutral horizon rule: what must agree for two runs to share steps."""
    return robot.with_rule(0.0, robot.horizon_min)


# -- worker processes ------------------------------------------------------------------


def _worker(conn, scenarios: Sequence[Scenario], robot: RobotConfig, cbf: bool) -> None:
    trees = [EpisodeTree(s, robot, cbf) for s in scenarios]
    while True:
        try:
            msg = conn.recv()
        except EOFError:  # the parent is gone (killed): nothing left to serve
            break
        if msg is None:
            break
        try:
            out = [[t.run(robot.with_rule(d, n)).summary for t in trees] for d, n in msg]
        except Exception:  # noqa: BLE001 - reported to the caller, which raises it
            conn.send(("error", traceback.format_exc()))
            continue
        counts = sum(t.solves for t in trees), sum(t.reused for t in trees), max(t.nodes for t in trees)
        conn.send((out, *counts))
    conn.close()


class TreePool:
    """Episode trees in ``workers`` spawned processes; ``summaries(rules)`` runs a batch.

    ``rules``: (threshold, expanded horizon) pairs. Episodes share steps beyond the common
    approach only with the same expanded horizon and a nearby threshold, so each cell
    (expanded horizon, threshold in ``bucket_m`` bins) is served by one worker for the
    pool's lifetime: the one with the least work when the cell first appears.
    """

    NEW_EPISODE_STEPS = 150  # the work a job of an unseen cell is counted as, in steps

    def __init__(
        self,
        scenarios: Sequence[Scenario],
        robot: RobotConfig,
        workers: int = 2,
        cbf: bool = False,
        bucket_m: float = 0.2,
    ):
        self.bucket_m = bucket_m
        ctx = multiprocessing.get_context("spawn")
        self.conns, self.procs = [], []
        for _ in range(max(1, workers)):
            parent, child = ctx.Pipe()
            p = ctx.Process(target=_worker, args=(child, tuple(scenarios), robot, cbf), daemon=True)
            p.start()
            self.conns.append(parent)
            self.procs.append(p)
        self.owner: dict[tuple[int, int], int] = {}
        self._counts = np.zeros((len(self.conns), 2), dtype=np.int64)  # per worker: solved, reused
        self._nodes = np.zeros(len(self.conns), dtype=np.int64)  # per worker: its largest tree's steps

    def largest_tree(self) -> int:
        """Steps held by the largest tree of any worker (what sets the memory)."""
        return int(self._nodes.max())

    @property
    def solves(self) -> int:
        """Steps solved so far, over all workers."""
        return int(self._counts[:, 0].sum())

    @property
    def reused(self) -> int:
        """Steps read from the trees so far, over all workers."""
        return int(self._counts[:, 1].sum())

    def summaries(self, rules: Sequence[tuple[float, int]]) -> list[list[dict]]:
        """Each rule's episode summaries (one per scenario), in the order given."""
        jobs: list[list[int]] = [[] for _ in self.conns]
        pending = np.zeros(len(self.conns))
        for i, (threshold, large) in enumerate(rules):
            key = (int(large), int(np.floor(float(threshold) / self.bucket_m)))
            w = self.owner.get(key)
            if w is None:
                # the worker with the least work, counting an episode of new steps per job
                w = self.owner[key] = int(np.argmin(self._counts[:, 0] + pending))
            jobs[w].append(i)
            pending[w] += self.NEW_EPISODE_STEPS
        for w, idx in enumerate(jobs):
            if idx:
                try:
                    self.conns[w].send([(float(rules[i][0]), int(rules[i][1])) for i in idx])
                except OSError:  # BrokenPipeError: the worker is gone
                    self._dead(w)
        out: list = [None] * len(rules)
        failed = None
        for w, idx in enumerate(jobs):  # every reply is read, so no pipe is left holding one
            if not idx:
                continue
            try:
                reply = self.conns[w].recv()
            except EOFError:
                self._dead(w)
            if reply[0] == "error":
                failed = failed or f"episode-tree worker {w} failed:\n{reply[1]}"
                continue
            res, solved, reused, nodes = reply
            self._counts[w] = solved, reused
            self._nodes[w] = nodes
            for i, summ in zip(idx, res, strict=True):
                out[i] = summ
        if failed:
            raise RuntimeError(failed)
        return out

    def _dead(self, w: int):
        self.procs[w].join(timeout=5)
        raise RuntimeError(f"episode-tree worker {w} died (exit code {self.procs[w].exitcode})")

    def close(self) -> None:
        for c, p in zip(self.conns, self.procs, strict=True):
            try:
                c.send(None)
            except OSError:
                pass
            p.join(timeout=5)
            if p.is_alive():
                p.terminate()
        self.conns, self.procs = [], []

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
