"""The benchmark's command line: solver options for ablations (python -m vhmpc_jax.bench)."""

import argparse
import importlib

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from vhmpc_jax.bench import classes_arg, lanes_arg, main, nearby_rates, rate_of, shares_arg, solver_options


def test_solver_options_are_parsed_as_their_fields_types():
    items = ["warm_box_duals=false", "iters=12", "tol=1e-6", "mu0_warm=1e-4", "alphas=1,0.5"]
    got = solver_options(items)
    assert got == {"warm_box_duals": False, "iters": 12, "tol": 1e-6, "mu0_warm": 1e-4, "alphas": (1.0, 0.5)}
    want = {"mu_strategy": "fixed", "mu0_warm": None, "inertia_test": "floor"}
    assert solver_options(["mu_strategy=fixed", "mu0_warm=none", "inertia_test=floor"]) == want
    # a field whose default is a number but which may be None (Options.mu0_grown) takes both
    assert solver_options(["mu0_grown=none"]) == {"mu0_grown": None}
    assert solver_options(["mu0_grown=2"]) == {"mu0_grown": 2.0}
    # a tuple of ints stays ints (first_definite's group sizes index arrays)
    groups = solver_options(["inertia_groups=36,16"])["inertia_groups"]
    assert groups == (36, 16) and all(type(g) is int for g in groups)


@pytest.mark.parametrize(
    "item, message",
    [
        ("warm_box=false", "KEY one of"),
        ("n_max=10", "KEY one of"),  # the horizon comes from the robot file
        ("iters", "KEY=VALUE"),
        ("warm_box_duals=maybe", "warm_box_duals expects a bool"),
        ("iters=ten", "iters expects a int"),
        ("inertia_test=exact", "inertia_test expects one of ipopt, floor"),
        ("mu_strategy=adaptive", "mu_strategy expects one of monotone, fixed"),
    ],
)
def test_bad_solver_options_are_refused_by_name(item, message):
    with pytest.raises(ValueError, match=message) as e:
        solver_options([item])
    assert repr(item) in str(e.value)


def test_a_diagnostics_bad_solver_option_is_its_parsers_error(capsys):
    # bench.command_training_setup, which the diagnostics of experiments/ call with their
    # --solver-option items: a bad item exits as a usage error (status 2) naming the item
    # and the program; a good one sets the field in the setup's solver options.
    from vhmpc_jax.bench import command_training_setup

    ap = argparse.ArgumentParser(prog="python -m experiments.some_diagnostic")
    with pytest.raises(SystemExit) as e:
        command_training_setup(ap, ["reg_indefinite=lots"])
    assert e.value.code == 2
    err = capsys.readouterr().err
    assert "python -m experiments.some_diagnostic" in err and "'reg_indefinite=lots'" in err
    *_, stc = command_training_setup(ap, ["reg_indefinite=100"])
    assert stc.solver.reg_indefinite == 100.0


def test_horizon_classes_and_their_shares_are_parsed_or_refused_by_name(capsys):
    assert classes_arg("2,20") == (2, 20) and classes_arg("2,10,20") == (2, 10, 20)
    assert classes_arg("none") == ()  # no classes at any batch, the evaluator's layout aside
    assert shares_arg("2,1") == (2.0, 1.0)
    for bad in ("20,2", "2,2,20", "0,20", "two,20", "2,"):
        with pytest.raises(argparse.ArgumentTypeError, match=repr(bad)):
            classes_arg(bad)
    for bad in ("2,0", "-1,1", "a,b", ""):
        with pytest.raises(argparse.ArgumentTypeError, match=repr(bad)):
            shares_arg(bad)
    # shares need their classes, one each (refused before anything runs)
    for argv in (
        ["--class-shares", "2,1"],
        ["--classes", "none", "--class-shares", "2,1"],
        ["--classes", "2,20", "--class-shares", "1,1,1"],
    ):
        with pytest.raises(SystemExit):
            main(["--out", "unused", *argv])
        assert "expected one share per class of --classes" in capsys.readouterr().err


def test_lanes_are_one_width_or_decreasing_widths():
    assert lanes_arg("16") == (16,)
    assert lanes_arg("16,2") == (16, 2)
    for bad in ("16,16", "2,16", "0", "sixteen", "16,"):
        with pytest.raises(argparse.ArgumentTypeError, match=repr(bad)):
            lanes_arg(bad)


@settings(max_examples=100, deadline=None)
@given(
    slots=st.lists(st.tuples(st.integers(1, 20), st.floats(0.01, 100.0)), min_size=2, max_size=6),
    first=st.integers(1, 5000),
)
def test_each_batch_is_set_against_ipopts_slots_just_before_and_after_it(slots, first):
    # the bench times IPOPT's episodes before the first batch and after each: batch i
    # lies between slots i and i + 1
    batches = [first * (i + 1) for i in range(len(slots) - 1)]
    got = nearby_rates(slots, batches)
    assert list(got) == batches
    for i, b in enumerate(batches):
        (e0, t0), (e1, t1) = slots[i], slots[i + 1]
        assert got[b] == pytest.approx((e0 + e1) / (t0 + t1), rel=1e-12)
    with pytest.raises(ValueError, match=f"{len(slots)} IPOPT slots for {len(slots)} batches"):
        nearby_rates(slots, [*batches, 10**6])


@settings(max_examples=100, deadline=None)
@given(
    ran=st.lists(st.tuples(st.integers(1, 20), st.floats(0.01, 100.0)), max_size=6),
    empty=st.lists(st.integers(0, 6), max_size=3),
)
def test_ipopt_rate_is_all_slots_episodes_over_all_their_seconds(ran, empty):
    # slots where no episode ran count (0, 0.0), as the bench records them
    runs = list(ran)
    for at in empty:
        runs.insert(min(at, len(runs)), (0, 0.0))
    got = rate_of(runs)
    if not ran:
        assert got is None
        return
    assert got == pytest.approx(sum(e for e, _ in ran) / sum(t for _, t in ran), rel=1e-12)
    # a mediant: between the slowest and the fastest slot's rate
    rates = [e / t for e, t in ran]
    assert min(rates) * (1 - 1e-12) <= got <= max(rates) * (1 + 1e-12)


@settings(max_examples=50, deadline=None)
@given(
    n=st.integers(1, 12),
    fork=st.integers(0, 11),
    copies=st.integers(1, 5),
    seed=st.integers(0, 10_000),
)
def test_sharing_counts_each_horizon_prefix_once(n, fork, copies, seed):
    # experiments.sharing: `copies` copies of an episode of n solves share every solve;
    # an episode that follows it up to step `fork` and then picks another horizon shares
    # the steps before the fork and none after (its later steps have other prefixes, even
    # where their horizons equal the first episode's).
    from experiments.sharing import shared_work

    rng = np.random.default_rng(seed)
    fork = min(fork, n - 1)
    S = n + 2  # padded steps, inactive
    h = np.zeros((1, S), np.int32)
    h[0, :n] = rng.integers(2, 21, n)
    its = np.zeros((1, S), np.int32)
    its[0, :n] = rng.integers(1, 31, n)
    act = np.arange(S)[None] < n
    r = shared_work(np.repeat(h, copies, 0), np.repeat(its, copies, 0), np.repeat(act, copies, 0))
    assert (r["solves"], r["distinct_solves"]) == (copies * n, n)
    assert r["iterations"] == copies * r["distinct_iterations"] == copies * its.sum()
    other = h.copy()
    other[0, fork] += 1
    other_its = its + 1  # the forked episode's iterations differ from the fork on
    r = shared_work(np.concatenate([h, other]), np.concatenate([its, other_its]), np.concatenate([act, act]))
    assert r["distinct_solves"] == n + (n - fork)
    assert r["distinct_iterations"] == its.sum() + other_its[0, fork:n].sum()


@pytest.mark.parametrize(
    "module, args, message",
    [
        ("fidelity", ["--solver-option", "tol=small"], "'tol=small'"),  # the bench's parser, reused
        ("bench", ["--share-runs", "0"], "--share-runs 0"),
        ("bench", ["--priority", "longest"], "argument --priority: invalid choice: 'longest'"),
    ],
)
def test_bad_arguments_are_refused_by_name_before_anything_runs(tmp_path, capsys, module, args, message):
    # a usage error (exit 2) naming the bad item, and nothing is written
    main = importlib.import_module(f"vhmpc_jax.{module}").main
    with pytest.raises(SystemExit) as e:
        main(["--out", str(tmp_path / "out"), *args])
    assert e.value.code == 2
    assert message in capsys.readouterr().err
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize(
    "layout",
    ["128", "128:2", "128:2,1:2,11,20", "x:2,1", "128:2,-1", "0:2,1"],
)
def test_a_bad_pool_layout_is_refused_by_name_before_anything_runs(tmp_path, capsys, layout):
    # experiments.pool_layouts: a layout without one positive share per class, or a bad
    # width, is a usage error naming it, before any pool compiles; nothing is written
    from experiments import pool_layouts

    with pytest.raises(SystemExit) as e:
        pool_layouts.main(["--out", str(tmp_path / "out"), "--layouts", f"128:2,1;{layout}"])
    assert e.value.code == 2
    assert f"--layouts item {layout!r}" in capsys.readouterr().err
    assert not (tmp_path / "out").exists()
    assert pool_layouts.parse_layout("160:3,1,1:2,11,20", 20) == (160, (3.0, 1.0, 1.0), (2, 11, 20))
    assert pool_layouts.parse_layout("128:2,1", 20) == (128, (2.0, 1.0), (2, 20))


def _without_casadi(tmp_path):
    """An environment whose Python cannot import CasADi (as the GPU machine's image): a
    package of that name ahead of site-packages that refuses to load."""
    import os

    shadow = tmp_path / "shadow" / "casadi"
    shadow.mkdir(parents=True)
    (shadow / "__init__.py").write_text('raise ImportError("CasADi is not installed here (test)")\n')
    return {
        **os.environ,
        "PYTHONPATH": os.pathsep.join([str(shadow.parent), os.environ.get("PYTHONPATH", "")]),
    }


def test_the_bench_and_the_jax_evaluator_import_without_casadi(tmp_path):
    # The accelerator run (experiments/accelerator_bench.sh) is made where CasADi is not
    # installed: the bench, the pool and the fixed mode's static settings must not need it,
    # while the IPOPT reference does (the check that the shadow works).
    import subprocess
    import sys

    code = (
        "import vhmpc_jax.bench, vhmpc_jax.loop.pool\n"
        "from vhmpc_jax.config import load_robot\n"
        "from vhmpc_jax.loop import batched\n"
        "print(batched.static_for(load_robot(), 30.0, 'fixed').steps)\n"
        "try:\n    import vhmpc_jax.loop.reference\nexcept ImportError as e:\n    print('reference:', e)\n"
    )
    proc = subprocess.run(
        [sys.executable, "-c", code], env=_without_casadi(tmp_path), capture_output=True, text=True
    )
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.split("\n")[:2] == ["300", "reference: CasADi is not installed here (test)"], (
        proc.stdout
    )


@pytest.mark.slow  # a cold compilation of the pool (the bench turns the compilation cache off): ~1 min
def test_accelerator_script_runs_the_jax_bench_without_casadi(tmp_path):
    # experiments/accelerator_bench.sh on this CPU (ALLOW_CPU=1), batch 4: bench.json with
    # the JAX rate and no IPOPT figures, and the batch's line in batches.jsonl.
    import json
    import subprocess
    import sys
    from pathlib import Path

    root = Path(__file__).resolve().parent.parent
    out = tmp_path / "out"
    env = _without_casadi(tmp_path) | {
        "OUT": str(out), "BATCHES": "4", "ALLOW_CPU": "1", "PYTHON": sys.executable, "LIMIT_S": "600"
    }  # fmt: skip
    proc = subprocess.run(["bash", str(root / "experiments" / "accelerator_bench.sh")], env=env,
                          capture_output=True, text=True, timeout=900)  # fmt: skip
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-2000:]
    bench = json.loads((out / "bench.json").read_text())
    assert bench["ipopt_episodes_per_s"] is None and bench["ratio_vs_ipopt"] is None
    assert set(bench["episodes_per_s"]) == {"4"} and bench["episodes_per_s"]["4"] > 0
    assert bench["lockstep_episodes_per_s"] == {}
    # the per-class figures split the pool's busy lanes (one class here: no classes at batch 4)
    ran = bench["interior_point_iterations"]["4"]
    assert sum(ran["pool_class_lane_passes"]) == round(ran["pool_lane_passes_per_episode"] * 4)
    assert len(ran["pool_class_blocked_passes"]) == len(ran["pool_class_lane_passes"]) == 1
    lines = [json.loads(s) for s in (out / "batches.jsonl").read_text().splitlines()]
    assert [r["batch"] for r in lines] == [4] and lines[0]["episodes_per_s"] == bench["episodes_per_s"]["4"]
    assert "no accelerator" not in (out / "versions.txt").read_text()
