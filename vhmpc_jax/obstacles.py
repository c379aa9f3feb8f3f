"""Static obstacles: axis-aligned boxes and circles, their signed distance and size.

Notation
--------
p = (px, py) : a point in m (the robot centre)
box    : centre (cx, cy) and half-sizes (hx, hy) in m, i.e. [cx-hx, cx+hx] × [cy-hy, cy+hy]
circle : centre (cx, cy) and radius r in m
sd(p)  : signed Euclidean distance from p to the obstacle's boundary in m; positive
         outside, negative inside (its gradient points out of the obstacle everywhere)
size   : Algorithm 1's size(obs): the diagonal of a box, the diameter of a circle

Each obstacle is one row of 4 parameters, ``BOX = (cx, cy, hx, hy)`` and
``CIRCLE = (cx, cy, r, 0)``, so the same numbers can be IPOPT parameters, NumPy arrays
and (later) padded JAX arrays with a kind code.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Literal

import numpy as np

from vhmpc_jax.ops import NUMPY, Ops

# Smoothing of the Euclidean norm at zero: sqrt(s + EPS²) - EPS. It keeps the gradient
# finite (not 0·∞) when the point is inside a box, and changes the distance by less
# than EPS = 1 µm anywhere.
EPS = 1e-6

Kind = Literal["box", "circle"]
KIND_CODES: dict[str, int] = {"box": 0, "circle": 1}


@dataclass(frozen=True)
class Obstacle:
    """One static obstacle: ``kind`` and its 4 parameters (see the module notation)."""

    kind: Kind
    params: tuple[float, float, float, float]

    @staticmethod
    def box(lo: tuple[float, float], hi: tuple[float, float]) -> Obstacle:
        cx, cy = (lo[0] + hi[0]) / 2, (lo[1] + hi[1]) / 2
        return Obstacle("box", (cx, cy, (hi[0] - lo[0]) / 2, (hi[1] - lo[1]) / 2))

    @staticmethod
    def circle(center: tuple[float, float], radius: float) -> Obstacle:
        return Obstacle("circle", (center[0], center[1], radius, 0.0))

    @property
    def size(self) -> float:
        """Algorithm 1's size(obs) in m: box diagonal, circle diameter (released code)."""
        return float(sizes(np, np.asarray(KIND_CODES[self.kind]), np.asarray(self.params)))

    def signed_distance(self, p: np.ndarray) -> np.ndarray:
        """sd of points ``p`` (..., 2) in m, NumPy."""
        p = np.asarray(p, dtype=float)
        return signed_distance(NUMPY, self.kind, self.params, p[..., 0], p[..., 1])


def sizes(xp, codes, params):
    """size(obs) of obstacles given as kind codes (...,) and params (..., 4), NumPy or JAX."""
    a, b = params[..., 2], params[..., 3]
    return xp.where(codes == KIND_CODES["box"], 2.0 * xp.sqrt(a * a + b * b), 2.0 * a)


def box_sd(ops: Ops, px: Any, py: Any, cx: Any, cy: Any, hx: Any, hy: Any) -> Any:
    """Exact signed distance to the box [cx±hx] × [cy±hy] (smoothed by EPS at the surface)."""
    qx = ops.abs(px - cx) - hx
    qy = ops.abs(py - cy) - hy
    ox = ops.maximum(qx, 0.0)
    oy = ops.maximum(qy, 0.0)
    outside = ops.sqrt(ox * ox + oy * oy + EPS * EPS) - EPS
    inside = ops.minimum(ops.maximum(qx, qy), 0.0)
    return outside + inside


def circle_sd(ops: Ops, px: Any, py: Any, cx: Any, cy: Any, r: Any) -> Any:
    """Exact signed distance to the circle of centre (cx, cy) and radius r."""
    dx = px - cx
    dy = py - cy
    return ops.sqrt(dx * dx + dy * dy + EPS * EPS) - EPS - r


def signed_distance(ops: Ops, kind: Kind | Any, params: Any, px: Any, py: Any) -> Any:
    """sd of (px, py) to one obstacle with (possibly symbolic) params.

    ``kind`` is a static name (``"box"``/``"circle"``) or a (possibly traced) code from
    :data:`KIND_CODES`, as in padded JAX obstacle arrays.
    """
    if not isinstance(kind, str):
        return signed_distance_coded(ops, kind, params, px, py)
    if kind == "box":
        return box_sd(ops, px, py, params[0], params[1], params[2], params[3])
    if kind == "circle":
        return circle_sd(ops, px, py, params[0], params[1], params[2])
    raise ValueError(f"unknown obstacle kind {kind!r}; expected 'box' or 'circle'")


def signed_distance_coded(ops: Ops, code: Any, params: Any, px: Any, py: Any) -> Any:
    """sd to one obstacle whose kind is a (possibly traced) code from :data:`KIND_CODES`.

    Both distances are evaluated and one is selected, so padded obstacle arrays of mixed
    kinds share one compiled function.
    """
    box = box_sd(ops, px, py, params[0], params[1], params[2], params[3])
    circle = circle_sd(ops, px, py, params[0], params[1], params[2])
    return ops.where(code == KIND_CODES["box"], box, circle)


def pack(obstacles: tuple[Obstacle, ...], capacity: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Obstacles padded to a static ``capacity``: codes (C,), params (C, 4), valid (C,).

    Padding slots are far-away unit circles marked invalid (masked out everywhere).
    """
    if len(obstacles) > capacity:
        raise ValueError(f"{len(obstacles)} obstacles exceed the capacity {capacity}")
    codes = np.ones(capacity, dtype=np.int32)
    params = np.tile(np.array([1e6, 1e6, 1.0, 0.0]), (capacity, 1))
    valid = np.zeros(capacity, dtype=bool)
    for i, ob in enumerate(obstacles):
        codes[i] = KIND_CODES[ob.kind]
        params[i] = ob.params
        valid[i] = True
    return codes, params, valid


def one_kind(obstacle_sets) -> Kind | None:
    """The kind every obstacle of these sets (iterables of :class:`Obstacle`) has, or
    None where they mix kinds or hold none: the static kind a compiled solver may take
    (:class:`vhmpc_jax.solvers.jaxmpc.Obstacles`), which then evaluates one distance per
    slot instead of both."""
    kinds = {ob.kind for obs in obstacle_sets for ob in obs}
    return kinds.pop() if len(kinds) == 1 else None


def check_kind(codes: Any, valid: Any, kind: Kind | None, what: str) -> None:
    """Raise ValueError unless every valid slot of ``codes``/``valid`` (..., C) is an
    obstacle of the static ``kind`` (nothing to check where it is None)."""
    if kind is None:
        return
    if kind not in KIND_CODES:
        raise ValueError(f"{what}: unknown static obstacle kind {kind!r}; expected None, 'box' or 'circle'")
    codes, valid = np.asarray(codes), np.asarray(valid, bool)
    wrong = valid & (codes != KIND_CODES[kind])
    if wrong.any():
        at = tuple(int(i) for i in np.argwhere(wrong)[0])
        name = {v: k for k, v in KIND_CODES.items()}.get(int(codes[at]), f"code {int(codes[at])}")
        raise ValueError(
            f"{what}: obstacle slot {at} is a {name}, but the program was built for {kind} obstacles "
            f"only (Static.obstacle_kind); build it with obstacle_kind=None for mixed kinds"
        )


def distances(obstacles: tuple[Obstacle, ...], p: np.ndarray) -> np.ndarray:
    """sd of points ``p`` (..., 2) to every obstacle: shape (..., n_obstacles), NumPy."""
    p = np.asarray(p, dtype=float)
    if not obstacles:
        return np.full(p.shape[:-1] + (0,), np.inf)
    return np.stack([ob.signed_distance(p) for ob in obstacles], axis=-1)


def nearest_distance(obstacles: tuple[Obstacle, ...], p: np.ndarray) -> np.ndarray:
    """sd of points ``p`` (..., 2) to the nearest obstacle (inf with no obstacles)."""
    d = distances(obstacles, p)
    if d.shape[-1] == 0:
        return np.full(d.shape[:-1], np.inf)
    return d.min(axis=-1)
