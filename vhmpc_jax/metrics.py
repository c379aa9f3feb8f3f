"""Closed-loop metrics: smoothness, clearance, the paper's objectives.

Notation
--------
P : recorded robot positions (M, 2) in m, in time order
d : signed distance from a position to the nearest obstacle boundary, m
r : robot radius, m

All functions are pure NumPy over recorded trajectories.
"""

from __future__ import annotations

import numpy as np

from vhmpc_jax.config import Objectives
from vhmpc_jax.obstacles import Obstacle, nearest_distance

MIN_SPACING = 1e-3  # m: the paper drops points closer than this to their predecessor
GOAL_REGION = 0.5  # m: rms_curvature_en_route stops where the path first comes this near the goal


def drop_close_points(points: np.ndarray, min_spacing: float = MIN_SPACING) -> np.ndarray:
    """Keep points at least ``min_spacing`` from the last kept one (the paper's filter)."""
    points = np.asarray(points, dtype=float)
    if len(points) == 0:
        return points
    kept = [points[0]]
    for p in points[1:]:
        if np.hypot(*(p - kept[-1])) >= min_spacing:
            kept.append(p)
    return np.array(kept)


def curvature(points: np.ndarray) -> np.ndarray:
    """κ = |x'y'' − y'x''| / (x'² + y'²)^{3/2} with central differences along the index, 1/m."""
    x, y = points[:, 0], points[:, 1]
    dx, dy = np.gradient(x), np.gradient(y)
    ddx, ddy = np.gradient(dx), np.gradient(dy)
    return np.abs(dx * ddy - dy * ddx) / (dx * dx + dy * dy) ** 1.5


def rms_curvature(points: np.ndarray, min_spacing: float = MIN_SPACING) -> float:
    """The paper's smoothness measure sqrt(mean κ²) in 1/m (NaN with fewer than 3 points)."""
    pts = drop_close_points(points, min_spacing)
    if len(pts) < 3:
        return float("nan")
    kappa = curvature(pts)
    return float(np.sqrt(np.mean(kappa**2)))


def rms_curvature_en_route(points: np.ndarray, goal: np.ndarray, radius: float = GOAL_REGION) -> float:
    """RMS curvature of the points before the path first enters ``radius`` m of the goal.

    Not the paper's metric: a companion to it. Near the goal the MPC often reverses by a
    few millimetres, and that cusp's near-infinite curvature dominates the paper's mean;
    this variant measures the obstacle-avoidance part of the path only.
    """
    points = np.asarray(points, dtype=float)
    near = np.hypot(*(points[:, :2] - np.asarray(goal)[:2]).T) <= radius
    stop = int(np.argmax(near)) if near.any() else len(points)
    return rms_curvature(points[:stop])


def path_length(points: np.ndarray) -> float:
    """Length of the polyline through the recorded positions, m."""
    points = np.asarray(points, dtype=float)
    if len(points) < 2:
        return 0.0
    return float(np.sum(np.hypot(*np.diff(points, axis=0).T)))


def min_clearance(points: np.ndarray, obstacles: tuple[Obstacle, ...], robot_radius: float) -> float:
    """Smallest distance from the robot disc to any obstacle over the recorded positions, m."""
    if not obstacles:
        return float("inf")
    return float(nearest_distance(obstacles, points).min() - robot_radius)


def safe_fun(points: np.ndarray, obstacles: tuple[Obstacle, ...], obj: Objectives) -> float:
    """The paper's safeFun: Σ over recorded points of exp(−C2·d + C3).

    ``d`` is the distance from the robot centre to the nearest obstacle boundary (the
    released code's point-to-rectangle distance; with one obstacle, "the obstacle").
    """
    if not obstacles:
        return 0.0
    d = nearest_distance(obstacles, points)
    return float(np.sum(np.exp(-obj.c2 * d + obj.c3)))


def real_time_fun(solves_per_s: float, obj: Objectives) -> float:
    """The paper's realTimeFun: C1 − (number of solves / total time)."""
    return float(obj.c1 - solves_per_s)


def hausdorff(a: np.ndarray, b: np.ndarray) -> float:
    """Symmetric Hausdorff distance between two polylines' vertex sets (M, 2) and (K, 2), m."""
    a = np.asarray(a, dtype=float)[:, :2]
    b = np.asarray(b, dtype=float)[:, :2]
    d = np.sqrt(((a[:, None, :] - b[None, :, :]) ** 2).sum(-1))
    return float(max(d.min(axis=1).max(), d.min(axis=0).max()))


def spearman(a, b) -> float:
    """Spearman rank correlation of two equal-length samples (ties get average ranks)."""

    def ranks(x):
        x = np.asarray(x, dtype=float)
        order = np.argsort(x, kind="mergesort")
        r = np.empty(len(x))
        r[order] = np.arange(len(x))
        for v in np.unique(x):  # average ranks over ties
            tie = x == v
            r[tie] = r[tie].mean()
        return r

    ra, rb = ranks(a), ranks(b)
    if ra.std() == 0 or rb.std() == 0:
        return float("nan")
    return float(np.corrcoef(ra, rb)[0, 1])
