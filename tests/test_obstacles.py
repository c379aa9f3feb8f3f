"""Signed distances against brute-force sampling of the boundary, and their gradients."""

from __future__ import annotations

import casadi as ca
import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from vhmpc_jax.obstacles import EPS, Obstacle, box_sd, circle_sd, distances, one_kind
from vhmpc_jax.ops import NUMPY, casadi_ops

# Boundary sampled every 0.2 mm: the sampled distance overestimates the true one by at
# most spacing²/(8 d) + spacing/2 near corners, below the 1e-4 m tolerance used here.
SPACING = 2e-4
TOL = 1e-4 + EPS


def _box_boundary(lo, hi):
    xs = np.arange(lo[0], hi[0] + SPACING, SPACING).clip(lo[0], hi[0])
    ys = np.arange(lo[1], hi[1] + SPACING, SPACING).clip(lo[1], hi[1])
    return np.concatenate(
        [
            np.stack([xs, np.full_like(xs, lo[1])], 1),
            np.stack([xs, np.full_like(xs, hi[1])], 1),
            np.stack([np.full_like(ys, lo[0]), ys], 1),
            np.stack([np.full_like(ys, hi[0]), ys], 1),
        ]
    )


def _inside_box(p, lo, hi):
    return lo[0] < p[0] < hi[0] and lo[1] < p[1] < hi[1]


coord = st.floats(-3.0, 3.0, allow_nan=False)


@settings(max_examples=200, deadline=None)
@given(
    cx=coord,
    cy=coord,
    w=st.floats(0.05, 2.0),
    h=st.floats(0.05, 2.0),
    px=st.floats(-5.0, 5.0),
    py=st.floats(-5.0, 5.0),
)
def test_box_signed_distance_matches_brute_force(cx, cy, w, h, px, py):
    lo, hi = (cx - w / 2, cy - h / 2), (cx + w / 2, cy + h / 2)
    boundary = _box_boundary(lo, hi)
    p = np.array([px, py])
    brute = np.min(np.hypot(*(boundary - p).T))
    sign = -1.0 if _inside_box(p, lo, hi) else 1.0
    sd = float(Obstacle.box(lo, hi).signed_distance(p))
    assert abs(sd - sign * brute) < TOL


@settings(max_examples=200, deadline=None)
@given(cx=coord, cy=coord, r=st.floats(0.05, 2.0), px=st.floats(-5.0, 5.0), py=st.floats(-5.0, 5.0))
def test_circle_signed_distance_matches_brute_force(cx, cy, r, px, py):
    ang = np.arange(0, 2 * np.pi, SPACING / r)
    boundary = np.stack([cx + r * np.cos(ang), cy + r * np.sin(ang)], 1)
    p = np.array([px, py])
    brute = np.min(np.hypot(*(boundary - p).T))
    sign = -1.0 if np.hypot(px - cx, py - cy) < r else 1.0
    sd = float(Obstacle.circle((cx, cy), r).signed_distance(p))
    assert abs(sd - sign * brute) < TOL


def test_sizes_follow_the_released_code():
    assert np.isclose(Obstacle.box((3, 4), (4, 5)).size, np.sqrt(2))
    assert np.isclose(Obstacle.box((5.3, 5.5), (5.8, 6.5)).size, 1.118, atol=1e-3)
    assert Obstacle.circle((5, 4), 0.5).size == 1.0


def test_gradient_points_out_of_a_box_even_inside_it():
    # A squared distance clipped at the box is flat inside; the signed distance is not.
    ops = casadi_ops()
    p = ca.SX.sym("p", 2)
    sd = box_sd(ops, p[0], p[1], 3.5, 4.5, 0.5, 0.5)
    grad = ca.Function("g", [p], [ca.gradient(sd, p)])
    for q, expected in [((3.1, 4.5), (-1, 0)), ((3.5, 4.9), (0, 1)), ((4.3, 4.4), (1, 0))]:
        g = np.asarray(grad(q)).ravel()
        assert np.all(np.isfinite(g))
        assert np.allclose(g, expected, atol=1e-9)
    # Outside, beyond a corner, the gradient is the unit vector from the corner.
    g = np.asarray(grad((4.3, 5.4))).ravel()
    assert np.allclose(g, np.array([0.3, 0.4]) / 0.5, atol=1e-6)


@settings(max_examples=50, deadline=None)
@given(px=st.floats(-1, 8), py=st.floats(-1, 8))
def test_casadi_and_numpy_evaluate_the_same_function(px, py):
    ops = casadi_ops()
    p = ca.SX.sym("p", 2)
    f = ca.Function(
        "f",
        [p],
        [ca.vertcat(box_sd(ops, p[0], p[1], 2.5, 3.5, 0.5, 0.5), circle_sd(ops, p[0], p[1], 5.0, 4.0, 0.5))],
    )
    cas = np.asarray(f([px, py])).ravel()
    num = np.array([box_sd(NUMPY, px, py, 2.5, 3.5, 0.5, 0.5), circle_sd(NUMPY, px, py, 5.0, 4.0, 0.5)])
    assert np.allclose(cas, num, atol=1e-12)


def test_distances_stack_in_file_order(evaluation):
    d = distances(evaluation.obstacles, np.array([[5.0, 5.0], [1.0, 1.0]]))
    assert d.shape == (2, 3)
    assert np.isclose(d[0, 1], 0.5)  # 1 m above the circle's centre, radius 0.5


def test_one_kind_names_the_kind_every_obstacle_shares(train, evaluation):
    # Static.obstacle_kind: the training scenario's one box gives "box"; the evaluation
    # scenario's boxes and circle mix; circles alone give "circle"; no obstacles, None.
    circles = (Obstacle.circle((1.0, 1.0), 0.5), Obstacle.circle((3.0, 2.0), 0.2))
    assert one_kind([train.obstacles]) == "box"
    assert one_kind([train.obstacles, evaluation.obstacles]) is None
    assert one_kind([circles]) == "circle"
    assert one_kind([circles, train.obstacles]) is None
    assert one_kind([(), ()]) is None
