"""The benchmark's command line: solver options for ablations (python -m vhmpc_jax.bench)."""

import argparse

import pytest

from vhmpc_jax.bench import lanes_arg, solver_options


def test_solver_options_are_parsed_as_their_fields_types():
    items = ["warm_box_duals=false", "iters=12", "tol=1e-6", "mu0_warm=1e-4", "alphas=1,0.5"]
    got = solver_options(items)
    assert got == {"warm_box_duals": False, "iters": 12, "tol": 1e-6, "mu0_warm": 1e-4, "alphas": (1.0, 0.5)}
    want = {"mu_strategy": "fixed", "mu0_warm": None}
    assert solver_options(["mu_strategy=fixed", "mu0_warm=none"]) == want


@pytest.mark.parametrize(
    "item, message",
    [
        ("warm_box=false", "KEY one of"),
        ("n_max=10", "KEY one of"),  # the horizon comes from the robot file
        ("iters", "KEY=VALUE"),
        ("warm_box_duals=maybe", "warm_box_duals expects a bool"),
        ("iters=ten", "iters expects a int"),
    ],
)
def test_bad_solver_options_are_refused_by_name(item, message):
    with pytest.raises(ValueError, match=message) as e:
        solver_options([item])
    assert repr(item) in str(e.value)


def test_lanes_are_one_width_or_decreasing_widths():
    assert lanes_arg("16") == (16,)
    assert lanes_arg("16,2") == (16, 2)
    for bad in ("16,16", "2,16", "0", "sixteen", "16,"):
        with pytest.raises(argparse.ArgumentTypeError, match=repr(bad)):
            lanes_arg(bad)
