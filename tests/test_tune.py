"""The NSGA-II tuner: configuration, determinism, kill-and-resume, selection, grid, outputs."""

from __future__ import annotations

import csv
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from vhmpc_jax.config import ConfigError
from vhmpc_jax.tune.config import load_tune_config
from vhmpc_jax.tune.report import front, select
from vhmpc_jax.tune.search import COLUMNS, make_algorithm, pymoo_problem, ranks, run_search

ROOT = Path(__file__).resolve().parent.parent
TUNE = ROOT / "configs" / "tune"
# The IPOPT evaluator needs no compilation, which keeps the search-logic tests short; the
# JAX evaluator is the subject of the end-to-end test.
SMALL = dict(population=4, generations=2, solver="ipopt", workers=1)


# The JAX evaluator's tests at population 4 and notebooks/03_tuning.ipynb compile one
# program: one xdist worker runs them (`make test` distributes by group), so the first
# compiles it and the others find it in the session's compilation cache (tests/conftest.py).
TUNE_JAX = pytest.mark.xdist_group("tune_jax")


def _cfg(**kw):
    return load_tune_config(TUNE / "demo.toml").with_overrides(**(SMALL | kw))


MEASURED = "solves_per_s"  # the IPOPT evaluator's wall-clock rate: not deterministic


def _csv(path: Path) -> list[dict]:
    """Rows of a CSV, without the measured wall-clock column."""
    with open(path) as fh:
        return [{k: v for k, v in row.items() if k != MEASURED} for row in csv.DictReader(fh)]


def _deterministic(history: np.ndarray) -> np.ndarray:
    return np.delete(history, COLUMNS.index(MEASURED), axis=1)


def test_paper_config_has_the_papers_settings():
    cfg = load_tune_config(TUNE / "paper.toml")
    assert (cfg.population, cfg.generations, cfg.evaluations) == (50, 200, 10_050)
    assert (cfg.crossover_prob, cfg.crossover_eta, cfg.mutation_prob, cfg.mutation_eta) == (
        1.0,
        2.0,
        0.4,
        5.0,
    )
    assert cfg.threshold == (0.2, 3.0) and cfg.large_horizon == (2, 20)
    assert cfg.solver == "ipopt_tree" and cfg.mode == "fixed"


@pytest.mark.parametrize(
    "text, message",
    [
        ("[search]\npopulation = 2\n", "key 'search.population': expected an integer ≥ 4, got 2"),
        ("[search]\nthreshold = [3.0, 1.0]\n", "key 'search.threshold': expected [min, max]"),
        (
            "[search]\nlarge_horizon = [2, 40]\n",
            "key 'search.large_horizon': expected [min, max], two integers",
        ),
        ("[operators]\nmutation_prob = 1.5\n", "key 'operators.mutation_prob': expected a probability"),
        ("[search]\npopulaton = 8\n", "unknown key 'search.populaton'"),
        ('mode = "realtime"\n', "'realtime' needs solver = 'ipopt'"),
        ('mode = "realtime"\nsolver = "ipopt_tree"\n', "the ipopt_tree evaluator is fixed-mode"),
        ('solver = "tree"\n', "key 'solver'"),
    ],
)
def test_bad_tune_config_is_refused_with_the_file_and_key(tmp_path, text, message):
    head = (
        f'robot = "{ROOT}/configs/robot/paper_sim.toml"\n'
        f'scenario = "{ROOT}/configs/scenarios/paper_train.toml"\n'
    )
    path = tmp_path / "bad.toml"
    path.write_text(head + text)
    with pytest.raises(ConfigError) as err:
        load_tune_config(path)
    assert str(path) in str(err.value) and message in str(err.value)
    assert "\n" not in str(err.value)


@settings(max_examples=30, deadline=None)
@given(seed=st.integers(0, 10_000))
def test_the_horizon_variable_alone_is_rounded_in_every_offspring(seed):
    cfg = _cfg(seed=seed, population=8)
    problem = pymoo_problem(cfg)
    alg = make_algorithm(cfg)
    alg.setup(problem, termination=("n_gen", 5), seed=seed)
    rng = np.random.default_rng(seed)
    for _ in range(3):
        pop = alg.ask()
        X = pop.get("X")
        assert np.array_equal(X[:, 1], np.round(X[:, 1]))
        assert np.all((X[:, 1] >= 2) & (X[:, 1] <= 20)) and np.all((X[:, 0] >= 0.2) & (X[:, 0] <= 3.0))
        # the distance stays continuous (not rounded to integers)
        assert not np.array_equal(X[:, 0], np.round(X[:, 0]))
        from pymoo.core.evaluator import Evaluator
        from pymoo.problems.static import StaticProblem

        Evaluator().eval(StaticProblem(problem, F=rng.uniform(size=(len(X), 2))), pop)
        alg.tell(infills=pop)


def test_selection_rule_on_a_hand_made_front():
    F = np.array([[-400.0, 30.0], [-380.0, 23.0], [-360.0, 21.5], [-300.0, 21.0], [-390.0, 21.9]])
    # rank-1 members with safeFun < 22: rows 2, 3, 4; the best realTimeFun among them is row 4
    assert select(np.zeros((5, 2)), F, 22.0) == 4
    assert select(np.zeros((5, 2)), F, 21.2) == 3
    assert select(np.zeros((5, 2)), F, 20.0) is None
    assert list(ranks(np.array([[0.0, 1.0], [1.0, 0.0], [1.0, 1.0], [2.0, 2.0]]))) == [1, 1, 2, 3]


def test_same_seed_gives_identical_runs_and_a_new_seed_another(tmp_path):
    a = run_search(_cfg(seed=3), tmp_path / "a", resume=False, progress=False)
    b = run_search(_cfg(seed=3), tmp_path / "b", resume=False, progress=False)
    c = run_search(_cfg(seed=4), tmp_path / "c", resume=False, progress=False)
    assert np.array_equal(_deterministic(a.history), _deterministic(b.history)) and np.array_equal(
        a.pop_X, b.pop_X
    )
    assert not np.array_equal(a.history[:, 1:3], c.history[:, 1:3])
    assert len(a.history) == 4 * 3  # population × (generations + 1): the batch never shrinks
    assert np.array_equal(a.history[:, 2], np.round(a.history[:, 2]))


def _tune(out: Path, generations: int, *extra: str) -> list[str]:
    """The tune command on the demo config with a population of 4."""
    base = [sys.executable, "-m", "vhmpc_jax.tune", "--config", str(TUNE / "demo.toml"), "--out", str(out)]
    return [*base, "--pop", "4", "--generations", str(generations), "--no-progress", *extra]


def _tune_cmd(out: Path, *extra: str) -> list[str]:
    """The kill-and-resume run: 4 generations, the IPOPT tree evaluator (the paper
    configuration's; no compilation) in two worker processes, no validation."""
    return _tune(out, 4, "--solver", "ipopt_tree", "--seed", "7", "--no-validate", *extra)


def _children(pid: int) -> list[int]:
    """Processes whose parent is ``pid`` (Linux /proc)."""
    out = []
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        if int(fields[1]) == pid:
            out.append(int(stat.parent.name))
    return out


def _alive(pid: int) -> bool:
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0] != "Z"
    except OSError:
        return False


def test_killed_and_resumed_run_equals_an_uninterrupted_one(tmp_path):
    full, cut = tmp_path / "full", tmp_path / "cut"
    subprocess.run(_tune_cmd(full), check=True, capture_output=True, timeout=600)
    # SIGKILL once the second generation's checkpoint exists (mid-run, no cleanup).
    proc = subprocess.Popen(_tune_cmd(cut), stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.monotonic() + 300
    while not (cut / "checkpoints" / "1").is_dir():
        assert proc.poll() is None and time.monotonic() < deadline
        time.sleep(0.05)
    workers = _children(proc.pid)
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait(timeout=30)
    # the evaluator's worker processes see their parent gone and exit on their own
    assert workers, "the tree evaluator's workers were not found"
    deadline = time.monotonic() + 60
    while any(_alive(w) for w in workers):
        assert time.monotonic() < deadline, "worker processes outlived their killed parent"
        time.sleep(0.1)
    assert len(_csv(cut / "evaluations.csv")) < len(_csv(full / "evaluations.csv"))
    # Without --resume the directory is refused and left as it is.
    before = (cut / "evaluations.csv").read_bytes()
    refused = subprocess.run(_tune_cmd(cut), capture_output=True, text=True, timeout=300)
    assert refused.returncode == 2 and "pass --resume" in refused.stderr
    assert (cut / "evaluations.csv").read_bytes() == before
    subprocess.run(_tune_cmd(cut, "--resume"), check=True, capture_output=True, timeout=600)
    assert _csv(cut / "evaluations.csv") == _csv(full / "evaluations.csv")
    assert _csv(cut / "pareto.csv") == _csv(full / "pareto.csv")


def test_resuming_under_another_configuration_is_refused_and_nothing_is_overwritten(tmp_path):
    out = tmp_path / "run"
    run_search(_cfg(seed=1, generations=1), out, resume=False, progress=False)
    files = {p: p.read_bytes() for p in out.rglob("*") if p.is_file()}
    with pytest.raises(ConfigError, match="refusing to resume"):
        run_search(_cfg(seed=2, generations=1), out, resume=True, progress=False)
    assert {p: p.read_bytes() for p in out.rglob("*") if p.is_file()} == files


def test_grid_front_dominates_or_equals_the_nsga_front(tmp_path):
    # A small decision space: 5 distances × 3 horizons. Objectives are piecewise constant
    # in the distance (the switch happens at a control step), so every NSGA-II front member
    # is matched or beaten by a grid front member up to 1 % (the distance resolution).
    from vhmpc_jax.tune.report import grid_search

    cfg = _cfg(seed=5, generations=2, threshold=(0.6, 1.2), large_horizon=(14, 16), grid_distances=5)
    stt = run_search(cfg, tmp_path / "g", resume=False, progress=False)
    gX, gF, gfront = grid_search(cfg)
    G = gF[gfront]
    _, F1 = front(stt, 1)
    for f in F1:
        tol = 0.01 * np.abs(f)
        assert np.any(np.all(G <= f + tol, axis=1)), (f, G)


@TUNE_JAX
def test_end_to_end_tune_with_the_jax_evaluator_writes_every_output(tmp_path):
    out = tmp_path / "e2e"
    proc = subprocess.run(_tune(out, 1), capture_output=True, text=True, timeout=900)
    assert proc.returncode == 0, proc.stderr[-2000:]
    for name in (
        "evaluations.csv",
        "pareto.csv",
        "pareto.png",
        "hypervolume.png",
        "selected.json",
        "validation.csv",
        "REPORT.md",
    ):
        assert (out / name).stat().st_size > 0, name
    rows = _csv(out / "evaluations.csv")
    assert len(rows) == 8 and all(float(r["large_horizon"]).is_integer() for r in rows)
    val = _csv(out / "validation.csv")
    assert val and val[0]["selected"] == "True"
    # fixed mode: the JAX and IPOPT objectives agree (docs/jax.md gives the measured gaps)
    for r in val:
        assert float(r["real_time_fun_rel_diff"]) < 0.01 and float(r["safe_fun_rel_diff"]) < 0.05


def _one_process(cmd: list[str]) -> None:
    """The reference run of the multi-process tests: one process with the same global
    device count (2) as two processes of one device each, so the pool deals alike."""
    env = os.environ | {"VHMPC_CPU_DEVICES": "2"}
    env.pop("XLA_FLAGS", None)
    one = subprocess.run(cmd, capture_output=True, text=True, timeout=900, env=env)
    assert one.returncode == 0, one.stderr[-2000:]


@pytest.mark.slow  # three tuner processes compiling the pool: ~3 min
def test_tuner_over_two_processes_evaluates_what_one_process_does(tmp_path):
    # Process 0 runs the search and writes; process 1 only runs its devices' share of
    # each generation's batch (vhmpc_jax.hosts, a real jax.distributed run on loopback)
    # and writes nothing, even to its own --out. The same global device count (2) as the
    # one-process run, so the pool deals the episodes alike: the same evaluations.
    import jax_processes

    cmd = lambda out: _tune(out, 1, "--seed", "3", "--no-validate")  # noqa: E731
    _one_process(cmd(tmp_path / "one"))
    outs = [tmp_path / "two", tmp_path / "follower"]
    jax_processes.run([cmd(outs[0]), cmd(outs[1])])
    assert not outs[1].exists()
    assert _csv(outs[0] / "evaluations.csv") == _csv(tmp_path / "one" / "evaluations.csv")
    assert _csv(outs[0] / "pareto.csv") == _csv(tmp_path / "one" / "pareto.csv")


@pytest.mark.slow  # five tuner processes compiling the pool: ~5 min
def test_two_process_run_killed_and_resumed_in_two_processes_equals_one_process(tmp_path):
    # The kill-and-resume promise under jax.distributed: both processes of a run killed
    # once generation 1's checkpoint exists, then the same two commands with --resume
    # (process 0 restores the checkpoint; the follower only evaluates) must finish the
    # search a one-process run makes, row for row.
    import jax_processes

    cmd = lambda out, *extra: _tune(out, 3, "--seed", "3", "--no-validate", *extra)  # noqa: E731
    _one_process(cmd(tmp_path / "one"))
    out, follower = tmp_path / "two", tmp_path / "follower"
    quiet = {"stdout": subprocess.DEVNULL, "stderr": subprocess.DEVNULL}
    procs = jax_processes.start([cmd(out), cmd(follower)], **quiet)
    try:
        deadline = time.monotonic() + 600
        while not (out / "checkpoints" / "1").is_dir():
            assert all(p.poll() is None for p in procs) and time.monotonic() < deadline
            time.sleep(0.05)
    finally:
        for p in procs:
            p.kill()
            p.wait(timeout=30)
    cut = _csv(out / "evaluations.csv")
    assert len(cut) < len(_csv(tmp_path / "one" / "evaluations.csv"))
    jax_processes.run([cmd(out, "--resume"), cmd(follower, "--resume")])
    assert not follower.exists()
    assert _csv(out / "evaluations.csv") == _csv(tmp_path / "one" / "evaluations.csv")
    assert _csv(out / "pareto.csv") == _csv(tmp_path / "one" / "pareto.csv")


def test_multi_process_tuner_refuses_the_ipopt_evaluators(tmp_path):
    # refused before joining: no coordinator needed for the message
    import jax_processes

    env = jax_processes.env(1, 2, 0)
    proc = subprocess.run(_tune(tmp_path / "x", 1, "--solver", "ipopt_tree"), capture_output=True,
                          text=True, timeout=300, env=env)  # fmt: skip
    assert proc.returncode == 2 and "solver = 'jax'" in proc.stderr, proc.stderr[-2000:]
    assert not (tmp_path / "x").exists()


def _summary(rtf, safe, reached=True, fallback=0):
    return dict(
        reached_goal=reached,
        collided=False,
        timed_out=not reached,
        real_time_fun=rtf,
        safe_fun=safe,
        solve_status_counts={"fallback": fallback},
        time_to_goal_s=17.0 if reached else None,
        modelled_solves_per_s=500.0,
        solves_per_s=500.0,
        min_clearance_m=0.0,
        rms_curvature_en_route=0.5,
        horizons=[2, 16],
    )


def test_objectives_aggregate_mean_or_worst_and_failures_score_the_failure_score():
    from vhmpc_jax.config import RobotConfig
    from vhmpc_jax.tune.evaluate import aggregate

    robot = RobotConfig()
    eps = [
        [_summary(-300.0, 20.0), _summary(-200.0, 30.0)],
        [_summary(-400.0, 25.0), _summary(0.0, 0.0, False)],
    ]
    F, cols = aggregate(eps, robot, "mean")
    assert F.tolist() == [[-250.0, 25.0], [(-400.0 + 10_000.0) / 2, (25.0 + 10_000.0) / 2]]
    assert cols["failed_episodes"].tolist() == [0, 1] and cols["reached_goal"].tolist() == [2, 1]
    F, _ = aggregate(eps, robot, "worst")
    assert F.tolist() == [[-200.0, 30.0], [10_000.0, 10_000.0]]
    F, _ = aggregate([[_summary(-300.0, 20.0, fallback=1)]], robot, "mean")
    assert F.tolist() == [[10_000.0, 10_000.0]]  # a fallback solve is a failed run


def test_tree_evaluator_gives_the_ipopt_evaluators_run_exactly(tmp_path):
    # The same search under the IPOPT reference run episode by episode and under its
    # episode trees (two worker processes): identical evaluations, bit for bit (the tree
    # runs the reference's own step function; only the measured wall time may differ).
    cfg = _cfg(seed=11, generations=3)
    ref = run_search(cfg, tmp_path / "ipopt", resume=False, progress=False)
    tree = run_search(
        cfg.with_overrides(solver="ipopt_tree", workers=2), tmp_path / "tree", resume=False, progress=False
    )
    assert np.array_equal(_deterministic(ref.history), _deterministic(tree.history), equal_nan=True)
    assert np.array_equal(ref.pop_X, tree.pop_X) and np.array_equal(ref.pop_F, tree.pop_F)


def test_tree_evaluator_in_the_robust_mode_scores_every_scenario(tmp_path):
    from vhmpc_jax.config import CONFIG_DIR, load_scenario_set
    from vhmpc_jax.tune.evaluate import IpoptTreeEvaluator, aggregate, ipopt_summaries

    two = load_scenario_set(CONFIG_DIR / "scenarios" / "random_fields.toml").scenarios[:2]
    cfg = _cfg(aggregate="worst", solver="ipopt_tree", workers=2)
    cfg = type(cfg)(**{**cfg.__dict__, "scenarios": two})
    X = np.array([[0.9, 16.0], [0.5, 4.0], [2.0, 9.0]])
    ev = IpoptTreeEvaluator(cfg, len(X))
    try:
        F, cols = ev(X)
    finally:
        ev.close()
    F_ref, cols_ref = aggregate(ipopt_summaries(cfg, X, workers=1), cfg.robot, "worst")
    assert np.array_equal(F, F_ref)
    assert np.array_equal(cols["mean_horizon"], cols_ref["mean_horizon"])


def test_robust_mode_evaluates_every_scenario_of_a_set(tmp_path):
    from vhmpc_jax.config import CONFIG_DIR, load_scenario_set

    two = load_scenario_set(CONFIG_DIR / "scenarios" / "random_fields.toml").scenarios[:2]
    cfg = _cfg(generations=0, aggregate="worst")
    cfg = type(cfg)(**{**cfg.__dict__, "scenarios": two})
    st_ = run_search(cfg, tmp_path / "r", resume=False, progress=False)
    from vhmpc_jax.tune.evaluate import aggregate, ipopt_summaries

    F, _ = aggregate(ipopt_summaries(cfg, st_.history[:, 1:3], workers=1), cfg.robot, "worst")
    assert np.allclose(F, st_.history[:, 3:5])  # worst over both fields, as recorded


@TUNE_JAX
def test_jax_evaluator_keeps_one_batch_shape_and_padding_does_not_change_results():
    from vhmpc_jax.tune.evaluate import JaxEvaluator

    cfg = load_tune_config(TUNE / "demo.toml").with_overrides(population=4)
    ev = JaxEvaluator(cfg, 4, cache=False)  # every call runs its individuals
    X = np.array([[0.5, 16.0], [1.2, 8.0], [2.0, 20.0], [0.9, 16.0]])
    F4, _ = ev(X)
    F3, _ = ev(X[:3])  # a shrunken offspring set: padded to 4, padding dropped
    assert ev.runner.jitted._cache_size() == 1 and ev.ran == 7
    assert np.array_equal(F3, F4[:3])


@TUNE_JAX
def test_jax_evaluator_takes_episodes_already_run_from_its_cache_and_runs_the_others():
    from vhmpc_jax.tune.evaluate import JaxEvaluator

    cfg = load_tune_config(TUNE / "demo.toml").with_overrides(population=4)
    ev = JaxEvaluator(cfg, 4)
    X = np.array([[0.5, 16.0], [1.2, 8.0], [2.0, 20.0]])
    F, cols = ev(X)
    assert ev.ran == 3
    # the same rules again, and one whose threshold moved by 1 µm (the same choices):
    # found, not run, with the summaries of their runs
    again, cols2 = ev(np.array([[1.2, 8.0], [0.5 + 1e-6, 16.0], [2.0, 20.0]]))
    assert ev.ran == 3 and np.array_equal(again, F[[1, 0, 2]])
    assert all(np.array_equal(cols2[k], cols[k][[1, 0, 2]], equal_nan=True) for k in cols)
    # a rule that chooses other horizons (N = 2 throughout) runs
    ev(np.array([[0.5, 2.0]]))
    assert ev.ran == 4 and ev.cache.hits == 3 and ev.cache.misses == 4


class _Killed(Exception):
    """Raised by :class:`_Dies` in place of the evaluation that a kill would interrupt."""


class _Dies:
    """An evaluator that records the wrapped one's individuals run after each call, and
    raises :class:`_Killed` instead of its call number ``at`` (the process killed there)."""

    def __init__(self, ev, at: int | None = None):
        self.ev, self.at, self.ran = ev, at, []

    def __call__(self, X):
        if len(self.ran) == self.at:
            raise _Killed
        out = self.ev(X)
        self.ran.append(self.ev.ran)
        return out

    def state(self):
        return self.ev.state()

    def restore(self, *args, **kw):
        self.ev.restore(*args, **kw)

    def progress(self):
        return {}


@TUNE_JAX
def test_a_resumed_jax_search_finds_in_its_cache_what_the_uninterrupted_one_finds(tmp_path):
    # The JAX evaluator's result for an episode depends at rounding level on the batch it
    # ran in, and its cache gives the first run's: a resumed search must start with the
    # cache of its checkpoint to run the same individuals in the same batches.
    from vhmpc_jax.tune.episode_cache import EpisodeCache
    from vhmpc_jax.tune.evaluate import JaxEvaluator

    cfg = _cfg(solver="jax", generations=4, seed=5)
    ev = JaxEvaluator(cfg, cfg.population)
    full = _Dies(ev)
    ref = run_search(cfg, tmp_path / "full", resume=False, progress=False, evaluator=full)
    # killed during generation 2's evaluation; the new process's evaluator starts with an
    # empty cache (the compiled pool holds no state, so this one's serves again)
    ev.cache, ev.ran = EpisodeCache(cfg.scenarios, cfg.robot), 0
    with pytest.raises(_Killed):
        run_search(cfg, tmp_path / "cut", resume=False, progress=False, evaluator=_Dies(ev, at=2))
    assert ev.ran == full.ran[1]
    ev.cache, ev.ran = EpisodeCache(cfg.scenarios, cfg.robot), 0
    again = _Dies(ev)
    got = run_search(cfg, tmp_path / "cut", resume=True, progress=False, evaluator=again)
    # the same individuals run (not those found in generations 0 and 1 again) ...
    assert np.diff([0, *again.ran]).tolist() == np.diff(full.ran[1:]).tolist()
    assert full.ran[-1] - full.ran[1] < 3 * cfg.population  # some of them were found
    # ... and the same evaluations, front and hypervolume as the uninterrupted run
    assert np.array_equal(got.history, ref.history, equal_nan=True)
    assert np.array_equal(got.pop_F, ref.pop_F) and np.array_equal(got.hypervolume, ref.hypervolume)


@settings(max_examples=50, deadline=None)
@given(
    st.lists(st.integers(0, 6), min_size=1, max_size=5).filter(lambda sizes: sum(sizes) > 0),
    st.floats(-1e6, 1e6, allow_nan=False, width=32),
    st.integers(0, 2**32 - 1),
)
def test_evaluations_file_written_generation_by_generation_is_numpys_whole_file(sizes, scale, seed):
    # The file is formatted a generation at a time; it must read, byte for byte, as the
    # whole history formatted at once by np.savetxt (the format it had before) after
    # every generation, whatever the values (integral columns, wide floats, empty steps).
    import tempfile

    from vhmpc_jax.tune.search import EvaluationsFile

    rng = np.random.default_rng(seed)
    fmt = ["%d", "%d", "%.10g", "%d"] + ["%.10g"] * (len(COLUMNS) - 3)
    with tempfile.TemporaryDirectory() as d:
        out = Path(d)
        f = EvaluationsFile(out)
        history = np.zeros((0, len(COLUMNS)))
        for g, n in enumerate(sizes):
            rows = rng.normal(size=(n, len(COLUMNS))) * scale
            rows[:, 0], rows[:, 2] = g, rng.integers(2, 21, n)
            history = np.concatenate([history, rows])
            f.write(history)
            header = ",".join(("index", *COLUMNS))
            if len(history):
                whole = np.column_stack([np.arange(len(history)), history])
                np.savetxt(out / "ref.csv", whole, delimiter=",", header=header, comments="", fmt=fmt)
            else:  # (np.savetxt refuses an empty table with these formats)
                (out / "ref.csv").write_text(header + "\n")
            assert (out / "evaluations.csv").read_bytes() == (out / "ref.csv").read_bytes()
        with pytest.raises(ValueError, match="shrank"):
            f.write(history[:-1])  # not the same run's history: refused, the file kept
        assert (out / "evaluations.csv").read_bytes() == (out / "ref.csv").read_bytes()
