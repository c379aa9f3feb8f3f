"""Lanes first or lanes last: what the memory layout of a batch of lanes does to the
solver's per-stage algebra on this CPU (docs/jax.md, "Why 300× is out of reach").

    python -m experiments.layout [--lanes 64,128] [--calls 200] [--rounds 4] [--out DIR]

The pool runs its lanes under ``vmap``, so every array of a pass has the lane axis first
(lanes × stages × a 5 × 5 block): the innermost, contiguous dimensions are a block's 2 to
5 entries, which XLA's loops vectorise poorly. Written with the lane axis last (structure
of arrays), each elementwise product runs over the lanes, contiguous. Two parts of an
interior-point iteration, each written both ways on the same drawn data (N = 20 stages):

- ``riccati``: the backward Riccati recursion and the LQ forward pass
  (:func:`jaxmpc.riccati`, :func:`jaxmpc.lq_forward` under ``vmap``), against the same
  arithmetic over lane-last arrays, transposes in and out included;
- ``stage``: the RK4 rollout of the shared model (:func:`vhmpc_jax.dynamics.unicycle_rk4_step`),
  each stage's Jacobian (3 × 5) and its curvature weighted by a multiplier in
  (θ, v, ω) (as :func:`jaxmpc._rk4_curvature`), by ``jax.jacfwd``/``jax.hessian`` under
  ``vmap`` against forward-mode products (``jax.jvp``) along lane-last basis directions.

Each layout is also run on its lanes permuted: ``position_invariant`` says whether
every lane's result is then the same to the bit (a lane's arithmetic independent of the
lane it runs in, which the pool's results rest on: tests/test_tune.py's padded batch).

Both layouts compiled in one process and timed in alternation (``--rounds``, the order
reversed every round), each time the best of five runs of ``--calls`` calls; the
machine's speed drifts, so compare the two within a round. Run it under ``taskset -c
0`` (one device on one core, as the bench's two devices share two). ``--out`` also
writes ``layout.json`` with the machine's description. A diagnostic: it prints what it
measures.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from vhmpc_jax import dynamics
from vhmpc_jax.io.machine import describe
from vhmpc_jax.solvers import jaxmpc

jax.config.update("jax_enable_x64", True)

N = 20
PERIOD = 0.1


def _last(a):
    return jnp.moveaxis(a, 0, -1)


def _first(a):
    return jnp.moveaxis(a, -1, 0)


def _mm(a, b):
    """a @ b over lane-last arrays: a (m, n, L), b (n, p, L) or (n, L)."""
    if b.ndim == 2:
        return sum(a[:, j] * b[j] for j in range(a.shape[1]))
    return sum(a[:, j, None] * b[None, j] for j in range(a.shape[1]))


def _t(a):
    return jnp.swapaxes(a, 0, 1)


def riccati_last(A, B, Q, q, PN, pN):
    """:func:`jaxmpc.riccati` at δ = 0 and :func:`jaxmpc.lq_forward`, lane axis last."""

    def back(carry, inp):
        P, p, neg = carry
        a, b, Qk, qk = inp
        PA, PB = _mm(P, a), _mm(P, b)
        Huu = Qk[3:, 3:] + _mm(_t(b), PB)
        Hux = Qk[3:, :3] + _mm(_t(b), PA)
        Hxx = Qk[:3, :3] + _mm(_t(a), PA)
        det = Huu[0, 0] * Huu[1, 1] - Huu[0, 1] * Huu[1, 0]
        safe = jnp.where(jnp.abs(det) > 1e-300, det, 1e-300)
        inv = jnp.stack([jnp.stack([Huu[1, 1], -Huu[0, 1]]), jnp.stack([-Huu[1, 0], Huu[0, 0]])]) / safe
        tr = Huu[0, 0] + Huu[1, 1]
        neg = neg + jnp.where(det <= 0.0, 1, jnp.where(tr < 0.0, 2, 0))
        K = -_mm(inv, Hux)
        k = -_mm(inv, qk[3:] + _mm(_t(b), p))
        P = Hxx + _mm(_t(Hux), K)
        return (0.5 * (P + _t(P)), qk[:3] + _mm(_t(a), p) + _mm(_t(Hux), k), neg), (K, k)

    init = (PN, pN, jnp.zeros(PN.shape[-1], jnp.int32))
    (_, _, neg), (K, k) = jax.lax.scan(back, init, (A, B, Q, q), reverse=True)

    def fwd(x, inp):
        Kk, kk, a, b = inp
        u = _mm(Kk, x) + kk
        return _mm(a, x) + _mm(b, u), u

    _, us = jax.lax.scan(fwd, jnp.zeros((3, A.shape[-1]), A.dtype), (K, k, A, B))
    return us, neg


def riccati_pair(L: int, rng):
    A = rng.normal(size=(L, N, 3, 3)) * 0.3 + np.eye(3)
    B = rng.normal(size=(L, N, 3, 2)) * 0.1
    M = rng.normal(size=(L, N, 5, 5))
    Q = np.einsum("lkij,lkmj->lkim", M, M) + 5 * np.eye(5)
    q = rng.normal(size=(L, N, 5))
    PN = np.tile(np.eye(3), (L, 1, 1))
    pN = rng.normal(size=(L, 3))
    args = tuple(jnp.asarray(a) for a in (A, B, Q, q, PN, pN))

    def one(A, B, Q, q, PN, pN):
        K, k, neg = jaxmpc.riccati(A, B, Q, q, PN, pN, 0.0)
        return jaxmpc.lq_forward(K, k, A, B)[1], neg

    def last(*a):
        us, neg = riccati_last(*(_last(x) for x in a))
        return _first(us), neg

    return jax.jit(jax.vmap(one)), jax.jit(last), args


def _dyn(y):
    return dynamics.unicycle_rk4_step(jaxmpc.OPS, y[:3], y[3:], PERIOD)


def stage_first(x0, U, wv):
    """One lane: rollout, stage Jacobians (N, 3, 5), weighted curvature (N, 3, 3)."""

    def body(x, u):
        return _dyn(jnp.concatenate([x, u])), x

    xN, X = jax.lax.scan(body, x0, U)
    Y = jnp.concatenate([X, U], axis=1)

    def curv(y, w):
        return jax.hessian(lambda t: jnp.dot(w, _dyn(jnp.concatenate([y[:2], t]))))(y[2:])

    return xN, jax.vmap(jax.jacfwd(_dyn))(Y), jax.vmap(curv)(Y, wv)


def stage_last(x0, U, wv):
    """The same for all lanes at once, lane axis last: x0 (3, L), U (N, 2, L), wv (N, 3, L)."""

    def body(x, u):
        return _dyn(jnp.concatenate([x, u])), x

    xN, X = jax.lax.scan(body, x0, U)
    Y = jnp.concatenate([X, U], axis=1)  # (N, 5, L)
    E = jnp.eye(5, dtype=Y.dtype)[:, :, None] * jnp.ones_like(Y[0])[None]  # (5, 5, L)
    E3 = E[:3, :3]

    def jac(y):  # lanes are independent: one product per input direction gives every lane's column
        return _t(jax.vmap(lambda e: jax.jvp(_dyn, (y,), (e,))[1])(E))

    def curv(y, w):
        def f(t):
            return jnp.sum(w * _dyn(jnp.concatenate([y[:2], t])), axis=0)

        def g(t, e):
            return jax.jvp(f, (t,), (e,))[1]

        def row(e1):
            return jax.vmap(lambda e2: jax.jvp(lambda t: g(t, e1), (y[2:],), (e2,))[1])(E3)

        return jax.vmap(row)(E3)

    return xN, jax.vmap(jac)(Y), jax.vmap(curv)(Y, wv)


def stage_pair(L: int, rng):
    args = (
        jnp.asarray(rng.normal(size=(L, 3))),
        jnp.asarray(rng.uniform(-1.0, 1.0, size=(L, N, 2))),
        jnp.asarray(rng.normal(size=(L, N, 3))),
    )

    def last(x0, U, wv):
        return tuple(_first(a) for a in stage_last(_last(x0), _last(U), _last(wv)))

    return jax.jit(jax.vmap(stage_first)), jax.jit(last), args


PARTS = {"riccati": riccati_pair, "stage": stage_pair}


def seconds_per_call(f, args, calls: int, runs: int = 5) -> float:
    best = float("inf")
    for _ in range(runs):
        t0 = time.perf_counter()
        for _ in range(calls):
            out = f(*args)
        jax.block_until_ready(out)
        best = min(best, (time.perf_counter() - t0) / calls)
    return best


def max_diff(a, b) -> float:
    pairs = zip(jax.tree.leaves(a), jax.tree.leaves(b), strict=True)
    return max(float(jnp.max(jnp.abs(x - y))) for x, y in pairs)


def position_invariant(f, args, rng) -> bool:
    """Whether each lane's result of ``f`` (lanes first in and out) is the same to the bit
    with the lanes permuted: a lane's arithmetic independent of the lane it runs in."""
    perm = rng.permutation(args[0].shape[0])
    a = f(*args)
    b = f(*(x[perm] for x in args))
    pairs = zip(jax.tree.leaves(a), jax.tree.leaves(b), strict=True)
    return all(bool(jnp.array_equal(x[perm], y)) for x, y in pairs)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m experiments.layout", description=__doc__.splitlines()[0])
    ap.add_argument("--lanes", default="64,128", help="comma-separated lane counts")
    ap.add_argument("--calls", type=int, default=200, help="calls per timed run")
    ap.add_argument("--rounds", type=int, default=4, help="alternating rounds per part and lane count")
    ap.add_argument("--out", type=Path, help="also write layout.json here")
    args = ap.parse_args(argv)
    result = {"machine": describe(), "parts": {}}
    for name, pair in PARTS.items():
        for L in (int(v) for v in args.lanes.split(",")):
            first, last, data = pair(L, np.random.default_rng(0))
            diff = max_diff(first(*data), last(*data))  # also compiles both
            times = {"lanes_first": [], "lanes_last": []}
            for r in range(args.rounds):
                order = [("lanes_first", first), ("lanes_last", last)]
                for key, f in order if r % 2 == 0 else order[::-1]:
                    times[key].append(seconds_per_call(f, data, args.calls) * 1e6)
            ratios = [a / b for a, b in zip(times["lanes_first"], times["lanes_last"], strict=True)]
            row = {**{k: [round(v, 1) for v in t] for k, t in times.items()}, "ratio_per_round": ratios}
            row["max_abs_diff"] = diff
            perm_rng = np.random.default_rng(1)
            row["position_invariant"] = {k: position_invariant(f, data, perm_rng) for k, f in order}
            result["parts"][f"{name}@{L}"] = row
            print(
                f"{name:8s} {L:4d} lanes: lanes first {min(times['lanes_first']):8.1f} µs, lanes last "
                f"{min(times['lanes_last']):8.1f} µs per call (best of rounds); first/last per round "
                + ", ".join(f"{r:.2f}" for r in ratios)
                + f"; max |difference| {diff:.1e}; the same to the bit with the lanes permuted: "
                + ", ".join(f"{k.replace('_', ' ')} {v}" for k, v in row["position_invariant"].items())
            )
    if args.out:
        args.out.mkdir(parents=True, exist_ok=True)
        (args.out / "layout.json").write_text(json.dumps(result, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
