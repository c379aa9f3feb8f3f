"""Algorithm 1 case by case, and the warm start across horizon changes."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from vhmpc_jax.config import HorizonRule
from vhmpc_jax.horizon import Plan, algorithm1, expanded_horizon, resize, select_horizon, shift, warm_start

RULE = HorizonRule()  # the paper's: 0.9 m and N = 16 at the √2 m training square
SQ = math.sqrt(2.0)  # training square's size
CIRCLE = 1.0  # r = 0.5 circle's diameter
RECT = math.hypot(0.5, 1.0)  # 0.5 × 1 m box's diagonal


def sel(dist, prev, sizes, rule=RULE, n_min=2, n_max=20):
    return select_horizon(rule, dist, prev, sizes, n_min, n_max)


def test_parameters_per_unit_size():
    assert RULE.k == pytest.approx(0.9 / SQ)
    assert RULE.large_per_size == pytest.approx(16 / SQ)


def test_training_obstacle_switches_at_the_threshold_to_exactly_16():
    # 16/√2·√2 is 16.000000000000004 in floating point; a bare ceil would give 17.
    assert expanded_horizon(RULE, SQ, 20) == 16
    assert sel([0.9], [0.95], [SQ]) == 16  # exactly at the threshold and approaching
    assert sel([0.5], [0.55], [SQ]) == 16


def test_released_codes_horizons_for_the_evaluation_obstacles():
    assert expanded_horizon(RULE, CIRCLE, 20) == math.ceil(16 * 1.0 / SQ) == 12
    assert expanded_horizon(RULE, RECT, 20) == 13


def test_no_trigger_when_far_receding_or_first_step():
    assert sel([0.91], [1.0], [SQ]) == 2  # beyond k·size
    assert sel([0.5], [0.45], [SQ]) == 2  # inside but moving away
    assert sel([0.5], [0.5], [SQ]) == 2  # not closer than at the last step
    assert sel([0.5], None, [SQ]) == 2  # first step: no previous distance
    assert sel([], [], []) == 2  # no obstacles


def test_threshold_scales_with_size():
    d_circle = RULE.k * CIRCLE  # 0.636 m for the circle
    assert sel([d_circle - 1e-6], [1.0], [CIRCLE]) == 12
    assert sel([d_circle + 1e-3], [1.0], [CIRCLE]) == 2


def test_cap_and_floor():
    assert sel([1.0], [2.0], [5.0]) == 20  # ceil(16/√2 · 5) = 57 → capped at N_max
    tiny = 0.1  # ceil(11.3 · 0.1) = 2; with N_min = 3 the floor wins
    assert sel([0.01], [0.02], [tiny], n_min=3) == 3


def test_several_triggered_obstacles_max_or_last():
    dist, prev, sizes = [0.5, 0.3], [0.6, 0.4], [RECT, CIRCLE]  # both triggered: 13 and 12
    assert sel(dist, prev, sizes) == 13
    last = HorizonRule(multi_obstacle="last")
    assert sel(dist, prev, sizes, rule=last) == 12  # the released code: last checked wins
    assert sel([0.5, 0.3], [0.6, 0.2], sizes, rule=last) == 13  # the circle recedes


@settings(max_examples=100, deadline=None)
@given(
    rows=st.integers(1, 6),
    C=st.integers(0, 3),
    last=st.booleans(),
    seed=st.integers(0, 10_000),
)
def test_algorithm1_over_rows_is_algorithm1_row_by_row(rows, C, last, seed):
    # The episode cache walks many rules at once: leading axes are independent problems,
    # each with its own k and largeHorizon (shape (rows, 1)).
    rng = np.random.default_rng(seed)
    dist, prev = rng.uniform(-0.5, 3.0, (rows, C)), rng.uniform(-0.5, 3.0, (rows, C))
    prev[rng.random((rows, C)) < 0.2] = -np.inf  # some first steps
    sizes, valid = rng.uniform(0.1, 3.0, C), rng.random(C) < 0.8
    k, big = rng.uniform(0.1, 2.0, (rows, 1)), rng.uniform(1.0, 15.0, (rows, 1))
    together = algorithm1(np, dist, prev, sizes, valid, k, big, 2, 20, last=last)
    one = [
        int(algorithm1(np, dist[i], prev[i], sizes, valid, k[i, 0], big[i, 0], 2, 20, last=last))
        for i in range(rows)
    ]
    assert together.shape == (rows,) and together.tolist() == one


def _plan(n, seed=0):
    rng = np.random.default_rng(seed)
    return Plan(rng.normal(size=(n + 1, 3)), rng.normal(size=(n, 2)))


@settings(max_examples=100, deadline=None)
@given(m=st.integers(1, 20), n=st.integers(1, 20), seed=st.integers(0, 1000))
def test_resize_keeps_the_front_and_pads_with_the_last(m, n, seed):
    p = _plan(m, seed)
    q = resize(p, n)
    assert q.X.shape == (n + 1, 3) and q.U.shape == (n, 2)
    k = min(m, n)
    assert np.array_equal(q.X[: k + 1], p.X[: k + 1])
    assert np.array_equal(q.U[:k], p.U[:k])
    if n > m:
        assert np.all(q.X[m + 1 :] == p.X[-1]) and np.all(q.U[m:] == p.U[-1])


def test_shift_drops_the_first_step_and_repeats_the_last():
    p = _plan(4)
    s = shift(p, 1)
    assert np.array_equal(s.X[:-1], p.X[1:]) and np.array_equal(s.X[-1], p.X[-1])
    assert np.array_equal(s.U[:-1], p.U[1:]) and np.array_equal(s.U[-1], p.U[-1])
    assert np.array_equal(shift(p, 0).U, p.U)


def test_warm_start_shift_then_resize_then_measured_state():
    p = _plan(2)
    x0 = np.array([9.0, 9.0, 9.0])
    g = warm_start(p, x0, 16, steps=1)  # the switch 2 → 16 of Fig. 5
    assert g.horizon == 16
    assert np.array_equal(g.X[0], x0)
    assert np.array_equal(g.X[1], p.X[2]) and np.all(g.X[2:] == p.X[2])
    assert np.array_equal(g.U[0], p.U[1]) and np.all(g.U[1:] == p.U[1])
    cold = warm_start(None, x0, 3, steps=1)
    assert np.all(cold.X == x0) and np.all(cold.U == 0)
