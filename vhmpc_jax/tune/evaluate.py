"""Objectives of a population: every individual × every scenario in one batched call.

Notation
--------
P : individuals per call (the population; fixed, so one compilation serves every
    generation: a smaller set is padded with copies of its last row, then dropped)
S : scenarios per individual (1, or a set in the robust mode)
x : an individual (threshold in m at the training obstacle, expanded horizon)

An episode fails when it does not reach the goal (collision or timeout) or when any of
its solves fell back to the shifted previous plan; a failed episode scores the paper's
failure score (10,000) on both objectives. Over S scenarios the objectives are the mean
or the worst case of the per-episode scores.
"""

from __future__ import annotations

import numpy as np

from vhmpc_jax.config import HorizonRule, RobotConfig, Scenario
from vhmpc_jax.parallel import process_map
from vhmpc_jax.problem import SolveStatus
from vhmpc_jax.tune.config import TuneConfig

# Per-individual columns of evaluations.csv besides x and the objectives.
METRICS = (
    "failed_episodes",
    "reached_goal",
    "collided",
    "timed_out",
    "fallback_solves",
    "time_to_goal_s",
    "modelled_solves_per_s",
    "solves_per_s",
    "min_clearance_m",
    "rms_curvature_en_route",
    "mean_horizon",
)


def rule(robot: RobotConfig, x) -> RobotConfig:
    """The robot with individual x's Algorithm 1 parameters."""
    return robot.with_rule(float(x[0]), int(round(float(x[1]))))


def episode_scores(summary: dict, robot: RobotConfig) -> tuple[float, float, bool]:
    """(realTimeFun, safeFun, failed) of one episode's summary."""
    failed = (
        not summary["reached_goal"]
        or summary["collided"]
        or summary["solve_status_counts"].get(SolveStatus.FALLBACK.name.lower(), 0) > 0
    )
    if failed:
        f = robot.objectives.failure_score
        return f, f, True
    return summary["real_time_fun"], summary["safe_fun"], False


def aggregate(summaries: list[list[dict]], robot: RobotConfig, how: str) -> tuple[np.ndarray, dict]:
    """Objectives F (P, 2) and metric columns from each individual's S episode summaries."""
    F = np.zeros((len(summaries), 2))
    cols: dict[str, list] = {k: [] for k in METRICS}
    for i, eps in enumerate(summaries):
        per = [episode_scores(s, robot) for s in eps]
        scores = np.array([p[:2] for p in per])
        F[i] = scores.mean(axis=0) if how == "mean" else scores.max(axis=0)
        fails = [p[2] for p in per]
        ttg = [s["time_to_goal_s"] for s in eps if s["time_to_goal_s"] is not None]
        cols["failed_episodes"].append(int(sum(fails)))
        cols["reached_goal"].append(int(sum(bool(s["reached_goal"]) for s in eps)))
        cols["collided"].append(int(sum(bool(s["collided"]) for s in eps)))
        cols["timed_out"].append(int(sum(bool(s["timed_out"]) for s in eps)))
        cols["fallback_solves"].append(int(sum(s["solve_status_counts"].get("fallback", 0) for s in eps)))
        cols["time_to_goal_s"].append(float(np.mean(ttg)) if ttg else float("nan"))
        cols["modelled_solves_per_s"].append(float(np.mean([s["modelled_solves_per_s"] for s in eps])))
        cols["solves_per_s"].append(float(np.mean([s["solves_per_s"] for s in eps])))
        cols["min_clearance_m"].append(float(min(s["min_clearance_m"] for s in eps)))
        cols["rms_curvature_en_route"].append(float(np.mean([s["rms_curvature_en_route"] for s in eps])))
        cols["mean_horizon"].append(float(np.mean(np.concatenate([s["horizons"] for s in eps]))))
    return F, {k: np.asarray(v, float) for k, v in cols.items()}


class Evaluator:
    """What the search asks of every evaluator besides ``__call__(X) -> (F, metric columns)``:
    extra progress-bar fields, and a ``close`` that stops whatever it started."""

    def progress(self) -> dict:
        return {}

    def state(self) -> tuple[dict, dict] | None:
        """What a checkpoint must keep for a resumed search to evaluate as this one does:
        (arrays, JSON-able data), or None where nothing (the default)."""
        return None

    def restore(self, arrays: dict, data: dict, where: str) -> None:
        """Take back a :meth:`state` from the checkpoint at ``where``."""

    def close(self) -> None:
        pass


class JaxEvaluator(Evaluator):
    """Batched JAX closed loops (fixed mode) for up to ``batch`` individuals per call, run
    through a pool of lanes without lockstep that shares the steps the individuals have in
    common (:mod:`vhmpc_jax.loop.pool`); the padding up to ``batch`` keeps one
    compilation and costs no lane time. Individuals whose rules run episodes already run
    in an earlier call (their horizon choices found in an
    :class:`~vhmpc_jax.tune.episode_cache.EpisodeCache`) take those episodes' summaries
    and do not run; ``cache=False`` runs every individual."""

    def __init__(self, cfg: TuneConfig, batch: int, cache: bool = True):
        import jax
        import jax.numpy as jnp

        from vhmpc_jax.loop import batched, pool
        from vhmpc_jax.obstacles import one_kind
        from vhmpc_jax.tune.episode_cache import EpisodeCache

        self.cfg, self.batch, self._jnp, self._jax, self._batched = cfg, batch, jnp, jax, batched
        robot = cfg.robot
        self.capacity = max(1, max(len(s.obstacles) for s in cfg.scenarios))
        # one distance per slot where every scenario's obstacles are of one kind; the
        # episodes are Algorithm 1's with the plain constraint (episode_params' cbf False)
        kind = one_kind(s.obstacles for s in cfg.scenarios)
        self.static = batched.static_for(
            robot, max(s.time_limit for s in cfg.scenarios), "fixed", obstacle_kind=kind, plain_only=True
        )
        self.base = [batched.episode_params(s, robot, None, False, self.capacity) for s in cfg.scenarios]
        self._pool = pool
        self._runners: dict = {}
        self.runner = self._runner(batch * len(cfg.scenarios))
        self.cache = EpisodeCache(cfg.scenarios, robot) if cache else None
        self.ran = 0  # individuals run (the others were found in the cache)

    def _runner(self, episodes: int):
        """The pool for ``episodes`` episodes per call (one per size; on every process alike)."""
        if episodes not in self._runners:
            # the individuals of a generation share the steps their horizons have in common
            # and, in large calls, run in horizon classes (pool.evaluator_layout)
            robot, pool = self.cfg.robot, self._pool
            lay = pool.evaluator_layout(episodes, robot.horizon_min, self.static.n_max)
            self._runners[episodes] = pool.make_pool_runner(
                robot, self.static, lay.lanes, share=True, classes=lay.classes, class_shares=lay.class_shares
            )
        return self._runners[episodes]

    def _template(self, episodes: int):
        """Episode inputs of the shapes and dtypes of a call of ``episodes`` episodes."""
        r = self.cfg.robot.horizon_rule
        items = [self._batched.with_rule(p, r.k, r.large_per_size) for p in self.base]
        return self._batched.stack(items * (episodes // len(items)))

    def _pool_run(self, stacked, count: int):
        """The pool on ``stacked`` (its first ``count`` episodes real). In a multi-process
        run (vhmpc_jax.hosts) process 0 first announces the call and broadcasts the
        batch, and the other processes, in :meth:`follow`, make the same call."""
        from vhmpc_jax import hosts

        episodes = stacked.start.shape[0]
        if hosts.process_count() > 1:
            hosts.announce(hosts.RUN, episodes, count)
            stacked = hosts.broadcast(stacked)
        return self._runner(episodes)(self._jax.tree.map(self._jnp.asarray, stacked), count)

    def follow(self) -> int:
        """A process other than 0 of a multi-process tuner: run each batch process 0
        announces (its devices' share) until it announces the end; returns the calls run."""
        from vhmpc_jax import hosts

        calls = 0
        while True:
            op, episodes, count, _ = hosts.announce(hosts.STOP).tolist()
            if op == hosts.STOP:
                return calls
            stacked = hosts.broadcast(self._template(episodes))
            self._runner(episodes)(self._jax.tree.map(self._jnp.asarray, stacked), count)
            calls += 1

    def __call__(self, X: np.ndarray) -> tuple[np.ndarray, dict]:
        X = np.asarray(X, float)
        P, S = len(X), len(self.cfg.scenarios)
        if P > self.batch:
            raise ValueError(f"{P} individuals for an evaluator of batch {self.batch}")
        rules = [rule(self.cfg.robot, x).horizon_rule for x in X]
        found: list[list[dict | None]] = [[None] * S for _ in range(P)]
        if self.cache is not None:
            by_scenario = [self.cache.find_all(j, rules) for j in range(S)]
            found = [[by_scenario[j][i] for j in range(S)] for i in range(P)]
        run = [i for i in range(P) if any(f is None for f in found[i])]
        if run:
            for i, eps in zip(run, self._run(X[run], [rules[i] for i in run]), strict=True):
                found[i] = eps
        self.ran += len(run)
        return aggregate(found, self.cfg.robot, self.cfg.aggregate)

    def _run(self, X: np.ndarray, rules: list[HorizonRule]) -> list[list[dict]]:
        """The episode summaries of individuals X on every scenario, run through the pool
        (and recorded in the cache)."""
        P, S = len(X), len(self.cfg.scenarios)
        params = []
        for r in rules + [rules[-1]] * (self.batch - P):
            params += [self._batched.with_rule(p, r.k, r.large_per_size) for p in self.base]
        trace = self._jax.block_until_ready(self._pool_run(self._batched.stack(params), P * S))
        trace = self._jax.tree.map(np.asarray, trace)
        summaries = []
        for i in range(P):
            robot_i = rule(self.cfg.robot, X[i])
            eps = []
            for j, s in enumerate(self.cfg.scenarios):
                ep = self._batched.to_episode(trace, i * S + j, s, robot_i, None, False)
                if self.cache is not None:
                    self.cache.add(j, ep.x, ep.horizon, ep.summary)
                eps.append(ep.summary)
            summaries.append(eps)
        return summaries

    def state(self) -> tuple[dict, dict] | None:
        """The episode cache (a resumed search must find what this one would)."""
        return None if self.cache is None else self.cache.state()

    def restore(self, arrays: dict, data: dict, where: str) -> None:
        if self.cache is not None:
            self.cache.restore(arrays, data, where)

    def progress(self) -> dict:
        """The share of episodes found in the cache so far (for the progress bar)."""
        c = self.cache
        total = c.hits + c.misses if c is not None else 0
        return {"reused": f"{c.hits / total:.0%}" if total else "-"}


def _ipopt_episode(job: tuple[Scenario, RobotConfig, str]) -> dict:
    from vhmpc_jax.loop.reference import ControllerSpec, run_episode

    scenario, robot, mode = job
    return run_episode(scenario, robot, ControllerSpec(None, mode=mode)).summary


def ipopt_summaries(cfg: TuneConfig, X: np.ndarray, workers: int | None = None) -> list[list[dict]]:
    """IPOPT reference closed loops of each individual on each scenario, over processes."""
    jobs = [(s, rule(cfg.robot, x), cfg.mode) for x in X for s in cfg.scenarios]
    flat = process_map(_ipopt_episode, jobs, workers or cfg.workers)
    S = len(cfg.scenarios)
    return [flat[i * S : (i + 1) * S] for i in range(len(X))]


class IpoptEvaluator(Evaluator):
    """The IPOPT reference as the evaluator (either plant mode; the paper's own setting)."""

    def __init__(self, cfg: TuneConfig, batch: int):
        self.cfg, self.batch = cfg, batch

    def __call__(self, X: np.ndarray) -> tuple[np.ndarray, dict]:
        return aggregate(ipopt_summaries(self.cfg, np.asarray(X, float)), self.cfg.robot, self.cfg.aggregate)


class IpoptTreeEvaluator(Evaluator):
    """The IPOPT reference (fixed mode), its episodes sharing the steps they have in common.

    The same objectives as :class:`IpoptEvaluator`, bit for bit, from fewer solves: the
    trees (:mod:`vhmpc_jax.loop.tree`) live in ``cfg.workers`` processes for the
    evaluator's lifetime, so each generation reuses the steps of all earlier ones.
    """

    def __init__(self, cfg: TuneConfig, batch: int):
        from vhmpc_jax.loop.tree import TreePool

        self.cfg, self.batch = cfg, batch
        self.pool = TreePool(cfg.scenarios, cfg.robot, cfg.workers)

    def __call__(self, X: np.ndarray) -> tuple[np.ndarray, dict]:
        rules = [
            (r.horizon_rule.threshold, r.horizon_rule.large_horizon)
            for r in (rule(self.cfg.robot, x) for x in X)
        ]
        return aggregate(self.pool.summaries(rules), self.cfg.robot, self.cfg.aggregate)

    def progress(self) -> dict:
        """The share of steps taken from the trees so far (for the progress bar)."""
        total = self.pool.solves + self.pool.reused
        return {"reused": f"{self.pool.reused / total:.0%}" if total else "-"}

    def close(self) -> None:
        self.pool.close()


def make_evaluator(cfg: TuneConfig, batch: int) -> Evaluator:
    kind = {"jax": JaxEvaluator, "ipopt": IpoptEvaluator, "ipopt_tree": IpoptTreeEvaluator}[cfg.solver]
    return kind(cfg, batch)
