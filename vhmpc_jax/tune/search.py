"""NSGA-II (Algorithm 2 of the paper) on pymoo, one batched evaluation per generation, checkpointed.

Notation
--------
P : population size;  G : generations after the initial population (P·(G+1) evaluations)
x : (threshold m, expanded horizon) at the training obstacle;  F : (realTimeFun, safeFun)
g : generation index, 0 = the initial population

The operators are the paper's: SBX with probability 1 and η = 2 (pymoo's per-variable
exchange probability 0.5, as in Deb's NSGA-II), polynomial mutation with η = 5 applied to
every offspring with probability 0.4 *per variable* (pymoo ``PM(prob=1, prob_var=0.4)``),
binary tournament on (rank, crowding), elitist survival. The horizon variable alone is
rounded (a repair after sampling, crossover and mutation). Duplicate elimination can
shrink an offspring set; the evaluator pads it to P, so the batch shape never changes.

Every generation is checkpointed with orbax-checkpoint after its evaluation: the
surviving population (x, F, rank, crowding), every evaluation so far, the hypervolume
history, the generator's state, the generation, the configuration's hash and the
evaluator's own state (the JAX evaluator's episode cache). Resuming restores exactly
that state, so a run killed at any point and resumed evaluates the same individuals and
ends with the same front as an uninterrupted run with the same seed.
"""

from __future__ import annotations

import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from vhmpc_jax.config import ConfigError
from vhmpc_jax.tune.config import TuneConfig
from vhmpc_jax.tune.evaluate import METRICS, make_evaluator

COLUMNS = ("generation", "threshold_m", "large_horizon", "real_time_fun", "safe_fun", *METRICS)
CHECKPOINTS = "checkpoints"


@dataclass
class State:
    """Everything a resumed run needs (and everything the outputs are written from)."""

    generation: int = -1  # last completed generation
    pop_X: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))
    pop_F: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))
    pop_rank: np.ndarray = field(default_factory=lambda: np.zeros(0))
    pop_crowding: np.ndarray = field(default_factory=lambda: np.zeros(0))
    history: np.ndarray = field(default_factory=lambda: np.zeros((0, len(COLUMNS))))
    hypervolume: np.ndarray = field(default_factory=lambda: np.zeros(0))
    rng_state: dict | None = None
    digest: str = ""
    eval_s: float = 0.0  # evaluation wall time over the whole run (all sessions)
    # the evaluator's own state (Evaluator.state: the JAX evaluator's episode cache)
    evaluator: tuple[dict, dict] | None = None


def pymoo_problem(cfg: TuneConfig):
    from pymoo.core.problem import Problem

    lo = [cfg.threshold[0], cfg.large_horizon[0]]
    hi = [cfg.threshold[1], cfg.large_horizon[1]]
    return Problem(n_var=2, n_obj=2, xl=np.array(lo, float), xu=np.array(hi, float))


def make_algorithm(cfg: TuneConfig):
    from pymoo.algorithms.moo.nsga2 import NSGA2
    from pymoo.core.repair import Repair
    from pymoo.operators.crossover.sbx import SBX
    from pymoo.operators.mutation.pm import PM
    from pymoo.operators.sampling.rnd import FloatRandomSampling

    class RoundHorizon(Repair):
        """Round the expanded horizon (variable 1) only; the distance stays continuous."""

        def _do(self, problem, X, **kwargs):
            X = np.array(X, float)
            X[:, 1] = np.clip(np.round(X[:, 1]), problem.xl[1], problem.xu[1])
            return X

    return NSGA2(
        pop_size=cfg.population,
        sampling=FloatRandomSampling(),
        crossover=SBX(prob=cfg.crossover_prob, eta=cfg.crossover_eta),
        mutation=PM(prob=1.0, prob_var=cfg.mutation_prob, eta=cfg.mutation_eta),
        repair=RoundHorizon(),
        eliminate_duplicates=True,
    )


def hypervolume(F: np.ndarray, ref) -> float:
    from pymoo.indicators.hv import HV

    F = np.asarray(F, float)
    F = F[np.all(F < np.asarray(ref), axis=1)]
    return float(HV(ref_point=np.asarray(ref, float))(F)) if len(F) else 0.0


def ranks(F: np.ndarray) -> np.ndarray:
    """Non-dominated rank of each row (1 = the front)."""
    from pymoo.util.nds.non_dominated_sorting import NonDominatedSorting

    r = np.zeros(len(F), int)
    for i, front in enumerate(NonDominatedSorting().do(np.asarray(F, float))):
        r[front] = i + 1
    return r


class Checkpoints:
    """The run's orbax checkpoints (the last two generations kept)."""

    def __init__(self, out: Path):
        import jax
        import orbax.checkpoint as ocp

        self.ocp = ocp
        # in a multi-process run (vhmpc_jax.hosts) process 0 alone searches and checkpoints:
        # orbax must not wait at its barriers for the others
        only_here = ocp.options.MultiprocessingOptions(primary_host=jax.process_index(),
                                                       active_processes={jax.process_index()})  # fmt: skip
        options = ocp.CheckpointManagerOptions(
            max_to_keep=2, enable_async_checkpointing=False, create=True, multiprocessing_options=only_here
        )
        self.manager = ocp.CheckpointManager((out / CHECKPOINTS).absolute(), options=options)

    def latest(self) -> State | None:
        step = self.manager.latest_step()
        if step is None:
            return None
        ocp = self.ocp
        got = self.manager.restore(
            step, args=ocp.args.Composite(arrays=ocp.args.StandardRestore(), meta=ocp.args.JsonRestore())
        )
        a, m = got["arrays"], got["meta"]
        return State(
            generation=int(m["generation"]),
            pop_X=np.asarray(a["pop_X"]),
            pop_F=np.asarray(a["pop_F"]),
            pop_rank=np.asarray(a["pop_rank"]),
            pop_crowding=np.asarray(a["pop_crowding"]),
            history=np.asarray(a["history"]).reshape(-1, len(COLUMNS)),
            hypervolume=np.asarray(a["hypervolume"]).reshape(-1),
            rng_state=m["rng_state"],
            digest=m["digest"],
            eval_s=float(m["eval_s"]),
            # checkpoints written before the evaluator's state was kept have none
            evaluator=(a.get("evaluator", {}), m["evaluator"]) if "evaluator" in m else None,
        )

    def save(self, st: State) -> None:
        ocp = self.ocp
        arrays = {
            "pop_X": st.pop_X,
            "pop_F": st.pop_F,
            "pop_rank": st.pop_rank.astype(float),
            "pop_crowding": st.pop_crowding,
            "history": st.history,
            "hypervolume": st.hypervolume,
        }
        meta = {
            "generation": st.generation,
            "rng_state": st.rng_state,
            "digest": st.digest,
            "eval_s": st.eval_s,
            "columns": list(COLUMNS),
        }
        if st.evaluator is not None:
            meta["evaluator"] = st.evaluator[1]
            if st.evaluator[0]:  # orbax saves no empty tree
                arrays["evaluator"] = st.evaluator[0]
        self.manager.save(
            st.generation,
            args=ocp.args.Composite(arrays=ocp.args.StandardSave(arrays), meta=ocp.args.JsonSave(meta)),
        )
        self.manager.wait_until_finished()

    def close(self) -> None:
        self.manager.close()


def _restore(alg, problem, st: State) -> None:
    from pymoo.core.evaluator import Evaluator
    from pymoo.core.population import Population
    from pymoo.problems.static import StaticProblem

    pop = Population.new("X", st.pop_X)
    Evaluator().eval(StaticProblem(problem, F=st.pop_F), pop)
    pop.set("rank", st.pop_rank.astype(int))
    pop.set("crowding", st.pop_crowding)
    alg.pop = pop
    alg.is_initialized = True
    alg.start_time = time.time()  # pymoo's own clock for its result object
    alg.n_iter = st.generation + 2  # what pymoo's counter reads after that generation's tell
    alg.evaluator.n_eval = len(st.history)
    alg.random_state.bit_generator.state = st.rng_state


def best_under(F: np.ndarray, safe_threshold: float) -> float:
    ok = F[:, 1] < safe_threshold
    return float(F[ok, 0].min()) if ok.any() else float("nan")


class EvaluationsFile:
    """``out/evaluations.csv``: every evaluation so far, one row each, rewritten whole after
    each generation through a temporary file (a kill never leaves a torn file). The rows are
    formatted once, when they are new: formatting the whole history again at every
    generation grows with the square of the generations (7 s of the paper's 10,050-evaluation
    search under cProfile)."""

    FMT = ["%d", "%d", "%.10g", "%d"] + ["%.10g"] * (len(COLUMNS) - 3)

    def __init__(self, out: Path):
        self.path = out / "evaluations.csv"
        self._lines = [",".join(("index", *COLUMNS))]
        self._rows = 0

    def write(self, history: np.ndarray) -> Path:
        """Write the file for ``history`` (rows (n, len(COLUMNS))), whose first rows are
        those of the previous call's."""
        if len(history) < self._rows:
            raise ValueError(f"{self.path}: the history shrank from {self._rows} to {len(history)} rows")
        row = ",".join(self.FMT)
        self._lines += [row % (i, *r) for i, r in enumerate(history[self._rows :], start=self._rows)]
        self._rows = len(history)
        tmp = self.path.with_suffix(".csv.tmp")
        tmp.write_text("\n".join(self._lines) + "\n")
        tmp.replace(self.path)
        return self.path


def run_search(cfg: TuneConfig, out: Path, resume: bool, progress: bool = True, evaluator=None) -> State:
    """NSGA-II to completion (or from the latest checkpoint on); returns the final state.

    ``evaluator``: one to use (and leave open) instead of a new one (the main job shares
    the episode trees of ``solver = "ipopt_tree"`` with its grid).
    """
    from pymoo.core.evaluator import Evaluator
    from pymoo.problems.static import StaticProblem
    from tqdm import tqdm

    out.mkdir(parents=True, exist_ok=True)
    ckpt = Checkpoints(out)
    st = ckpt.latest()
    digest = cfg.digest()
    if st is not None and not resume:
        ckpt.close()
        raise ConfigError(
            f"{out}: holds a tuning run (generation {st.generation}); pass --resume to continue it "
            "or choose another --out (nothing was overwritten)"
        )
    if st is None and (out / "evaluations.csv").exists():
        ckpt.close()
        raise ConfigError(f"{out}: holds evaluations.csv but no checkpoint; choose another --out")
    if st is not None and st.digest != digest:
        ckpt.close()
        raise ConfigError(
            f"{out}: its checkpoint was written under configuration {st.digest}, not {digest} "
            f"({cfg.source}); refusing to resume (nothing was overwritten)"
        )
    problem = pymoo_problem(cfg)
    alg = make_algorithm(cfg)
    alg.setup(problem, termination=("n_gen", cfg.generations + 1), seed=cfg.seed)
    if st is None:
        st = State(digest=digest)
    else:
        _restore(alg, problem, st)
    own = evaluator is None
    if own:
        evaluator = make_evaluator(cfg, cfg.population)
    if st.evaluator is not None:
        evaluator.restore(*st.evaluator, where=str(out / CHECKPOINTS / str(st.generation)))
    evaluations = EvaluationsFile(out)
    bar = tqdm(
        total=cfg.generations + 1,
        initial=st.generation + 1,
        desc="NSGA-II",
        unit="gen",
        file=sys.stderr,
        disable=not progress,
        dynamic_ncols=True,
    )
    try:
        while st.generation < cfg.generations:
            pop = alg.ask()
            X = pop.get("X")
            t0 = time.perf_counter()
            F, cols = evaluator(X)
            dt = time.perf_counter() - t0
            Evaluator().eval(StaticProblem(problem, F=F), pop)
            alg.tell(infills=pop)
            g = st.generation + 1
            rows = np.column_stack([np.full(len(X), g), X, F, *(cols[k] for k in METRICS)])
            st.history = np.concatenate([st.history, rows])
            st.pop_X, st.pop_F = alg.pop.get("X"), alg.pop.get("F")
            st.pop_rank = np.asarray(alg.pop.get("rank"), float)
            st.pop_crowding = np.asarray(alg.pop.get("crowding"), float)
            st.hypervolume = np.append(st.hypervolume, hypervolume(st.pop_F, cfg.hv_reference))
            # numpy's own dict; PCG64's 128-bit integers survive JSON as Python ints
            st.rng_state = alg.random_state.bit_generator.state
            st.generation, st.eval_s = g, st.eval_s + dt
            st.evaluator = evaluator.state()
            ckpt.save(st)
            evaluations.write(st.history)
            bar.update(1)
            bar.set_postfix(
                evals_per_s=f"{len(X) * len(cfg.scenarios) / dt:.2f}",
                hv=f"{st.hypervolume[-1]:.4g}",
                best_rtf=f"{best_under(st.pop_F, cfg.safe_threshold):.2f}",
                **evaluator.progress(),
            )
    finally:
        bar.close()
        ckpt.close()
        if own:
            evaluator.close()
    evaluations.write(st.history)
    return st
