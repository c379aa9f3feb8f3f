"""Metrics: RMS curvature on known curves, safeFun, lengths, Hausdorff."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from vhmpc_jax import metrics
from vhmpc_jax.config import Objectives
from vhmpc_jax.dynamics import integrate
from vhmpc_jax.obstacles import Obstacle


@settings(max_examples=50, deadline=None)
@given(radius=st.floats(0.1, 20.0), n=st.integers(200, 2000))
def test_rms_curvature_of_a_circle_is_one_over_radius(radius, n):
    # Central differences on uniformly spaced points of a circle are exact up to
    # O((2π/n)²) relative error; the end points use one-sided differences, so the test
    # uses a closed arc of 1.5 turns and trims nothing: tolerance 2 % covers both.
    ang = np.linspace(0, 3 * np.pi, n)
    pts = np.stack([radius * np.cos(ang), radius * np.sin(ang)], 1)
    if np.min(np.hypot(*np.diff(pts, axis=0).T)) < metrics.MIN_SPACING:
        return  # the paper's filter would drop points; covered by the filter test
    kappa = metrics.curvature(pts)
    assert np.allclose(kappa[2:-2], 1 / radius, rtol=1e-3)
    assert metrics.rms_curvature(pts) == pytest.approx(1 / radius, rel=0.02)


@settings(max_examples=30, deadline=None)
@given(v=st.floats(0.05, 0.5), w=st.floats(0.1, 1.5))
def test_unicycle_at_constant_controls_drives_a_circle_of_radius_v_over_omega(v, w):
    x = np.array([0.0, 0.0, 0.3])
    pts = [x[:2]]
    for _ in range(300):
        x = integrate(x, np.array([v, w]), 0.1, 0.1)
        pts.append(x[:2])
    # The two points at each end use one-sided differences (twice); the rest are exact
    # to O((ωT)²) for uniformly spaced points on a circle.
    kappa = metrics.curvature(np.array(pts))
    assert np.allclose(kappa[2:-2], w / v, rtol=1e-3)


def test_close_points_are_dropped_before_differentiating():
    pts = np.array([[0, 0], [0.0005, 0], [0.01, 0], [0.0105, 0.0], [0.02, 0]])
    kept = metrics.drop_close_points(pts)
    assert np.allclose(kept, [[0, 0], [0.01, 0], [0.02, 0]])
    assert metrics.rms_curvature(kept) == 0.0
    assert np.isnan(metrics.rms_curvature(pts[:2]))


def test_safe_fun_is_the_papers_sum():
    obj = Objectives()
    circle = (Obstacle.circle((0.0, 0.0), 0.5),)
    pts = np.array([[1.0, 0.0], [0.0, 2.0]])  # distances 0.5 and 1.5 to the boundary
    expected = np.exp(-8 * 0.5 + 2) + np.exp(-8 * 1.5 + 2)
    # EPS smoothing shifts d by < 1 µm: rel 1e-5 on exp(-8 d)
    assert metrics.safe_fun(pts, circle, obj) == pytest.approx(expected, rel=1e-5)
    assert metrics.real_time_fun(150.0, obj) == 50.0


def test_clearance_length_and_hausdorff():
    box = (Obstacle.box((0, 0), (1, 1)),)
    square = np.array([[0, 0], [1, 0], [1, 1], [0, 1], [0, 0]], dtype=float) * 3 - 1
    assert metrics.path_length(square) == pytest.approx(12.0)
    assert metrics.min_clearance(np.array([[1.5, 0.5], [3.0, 3.0]]), box, 0.2) == pytest.approx(0.3, abs=2e-6)
    a = np.array([[0, 0], [1, 0]], dtype=float)
    b = np.array([[0, 0.1], [1, 0.1], [2, 0.1]])
    assert metrics.hausdorff(a, b) == pytest.approx(np.hypot(1, 0.1))


def test_en_route_curvature_stops_near_the_goal():
    # A straight approach, then a cusp (reversal) inside the goal region.
    approach = np.stack([np.linspace(0, 5, 101), np.zeros(101)], 1)
    cusp = np.array([[5.02, 0.0], [5.01, 0.002], [5.0, 0.0]])
    pts = np.concatenate([approach, cusp])
    assert metrics.rms_curvature(pts) > 1.0
    assert metrics.rms_curvature_en_route(pts, np.array([5.0, 0.0, 0.0])) == 0.0
