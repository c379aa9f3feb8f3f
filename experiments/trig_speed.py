"""Nanoseconds per element of float64 sin and cos under XLA on this machine: ``jnp`` against
:mod:`vhmpc_jax.trig` (docs/speed.md, "Sine and cosine").

    python -m experiments.trig_speed [--size 1000000] [--out DIR]

Each function is jit-compiled over one array of ``--size`` arguments drawn in [−4, 4]
(a robot's headings) and timed as the best of five runs of 20 calls; ``jnp.exp`` and a
multiply-add are the scale (XLA vectorises both). ``--out`` also writes ``trig_speed.json``
with the machine's description. A diagnostic: it prints what it measures.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from vhmpc_jax import trig
from vhmpc_jax.io.machine import describe

jax.config.update("jax_enable_x64", True)

FUNCTIONS = {
    "jnp.sin": jnp.sin,
    "jnp.cos": jnp.cos,
    "jnp.sin + jnp.cos": lambda a: jnp.sin(a) + jnp.cos(a),
    "trig.sin": trig.sin,
    "trig.cos": trig.cos,
    "trig.sin + trig.cos": lambda a: trig.sin(a) + trig.cos(a),
    "jnp.exp": jnp.exp,
    "multiply-add": lambda a: a * 1.0001 + 0.3,
}


def ns_per_element(f, x, calls: int = 20, runs: int = 5) -> float:
    g = jax.jit(f)
    g(x).block_until_ready()
    best = float("inf")
    for _ in range(runs):
        t0 = time.perf_counter()
        for _ in range(calls):
            g(x).block_until_ready()
        best = min(best, (time.perf_counter() - t0) / calls)
    return best / x.size * 1e9


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m experiments.trig_speed", description=__doc__.splitlines()[0])
    ap.add_argument("--size", type=int, default=1_000_000, help="arguments per call")
    ap.add_argument("--out", type=Path, help="also write trig_speed.json here")
    args = ap.parse_args(argv)
    x = jnp.asarray(np.random.default_rng(0).uniform(-4.0, 4.0, args.size))
    result = {name: ns_per_element(f, x) for name, f in FUNCTIONS.items()}
    for name, ns in result.items():
        print(f"{name:22s} {ns:7.2f} ns per element")
    if args.out:
        args.out.mkdir(parents=True, exist_ok=True)
        doc = {"ns_per_element": result, "size": args.size, "machine": describe()}
        (args.out / "trig_speed.json").write_text(json.dumps(doc, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
