"""Arithmetic of a JAX function, counted on its jaxpr with loop trip counts, and the CPU's peak.

XLA's cost analysis counts a loop body once, not once per trip, so it cannot count a
closed loop. This walks the jaxpr instead:

- ``dot_general``: 2·(output size)·(contracted size) flops;
- elementwise arithmetic and transcendentals (among them :mod:`vhmpc_jax.trig`'s sine
  and cosine, calls named in ``trig.CALLS``, not the arithmetic inside them, so that the
  count is the same as with ``jnp.sin``): one flop per output element; reductions:
  one per input element; data movement (slices, gathers, broadcasts, selects of whole
  arrays counted as elementwise) as listed in ``FREE`` costs nothing;
- ``scan``: its length times its body; ``while``: its trip count times its body (the
  caller says how many trips the loops it times made: ``while_trips`` is one number for
  the outermost whiles, or one per level of while nesting; deeper whiles count once);
  ``cond``: its cheapest branch (the common case in this
  project: the inertia bracket runs only in the solver's rare indefinite iterations).

An estimate of the arithmetic the program asks for, not of what XLA executes after
fusion; enough to say what fraction of the CPU's peak a benchmark reaches.
"""

from __future__ import annotations

import math
import os
from pathlib import Path

import jax

from vhmpc_jax import trig

FREE = {
    "broadcast_in_dim",
    "reshape",
    "squeeze",
    "expand_dims",
    "slice",
    "dynamic_slice",
    "dynamic_update_slice",
    "gather",
    "scatter",
    "concatenate",
    "pad",
    "transpose",
    "convert_element_type",
    "iota",
    "copy",
    "copy_p",
    "rev",
    "stop_gradient",
    "select_and_scatter_add",
    "device_put",
    "pmax",
    "psum",
    "sharding_constraint",
}
REDUCE = {
    "reduce_sum",
    "reduce_max",
    "reduce_min",
    "reduce_and",
    "reduce_or",
    "argmin",
    "argmax",
    "reduce_prod",
}


def _size(aval) -> int:
    return int(math.prod(getattr(aval, "shape", ()) or (1,)))


def _sub(params: dict):
    for key in ("jaxpr", "call_jaxpr", "fun_jaxpr"):
        j = params.get(key)
        if j is not None:
            return getattr(j, "jaxpr", j)
    return None


def count_jaxpr(jaxpr, while_trips: float | tuple[float, ...] = 1.0, _depth: int = 0) -> float:
    """Flops of a jaxpr; ``_depth`` counts the while loops it is nested in."""
    trips_by_level = (while_trips,) if isinstance(while_trips, int | float) else tuple(while_trips)
    total = 0.0
    for eqn in jaxpr.eqns:
        name = eqn.primitive.name
        p = eqn.params
        if name == "dot_general":
            (lc, _), _ = p["dimension_numbers"]
            lhs = eqn.invars[0].aval.shape
            k = math.prod(lhs[i] for i in lc) if lc else 1
            total += 2.0 * _size(eqn.outvars[0].aval) * k
        elif name == "scan":
            total += p["length"] * count_jaxpr(p["jaxpr"].jaxpr, while_trips, _depth)
        elif name == "while":
            trips = trips_by_level[_depth] if _depth < len(trips_by_level) else 1.0
            body = count_jaxpr(p["body_jaxpr"].jaxpr, while_trips, _depth + 1)
            cond = count_jaxpr(p["cond_jaxpr"].jaxpr, while_trips, _depth + 1)
            total += trips * (body + cond)
        elif name == "cond":
            total += min(count_jaxpr(b.jaxpr, while_trips, _depth) for b in p["branches"])
        elif name in ("jit", "pjit") and p.get("name") in trig.CALLS:
            total += sum(_size(v.aval) for v in eqn.outvars)
        elif _sub(p) is not None:
            total += count_jaxpr(_sub(p), while_trips, _depth)
        elif name in REDUCE:
            total += sum(_size(v.aval) for v in eqn.invars)
        elif name in FREE:
            continue
        else:
            total += sum(_size(v.aval) for v in eqn.outvars)
    return total


def count(fn, *args, while_trips: float | tuple[float, ...] = 1.0) -> float:
    """Flops of ``fn(*args)`` (see the module docstring for what is counted)."""
    closed = jax.make_jaxpr(fn)(*args)
    return count_jaxpr(closed.jaxpr, while_trips)


def cpu_peak_flops() -> dict:
    """The CPU's nominal float64 peak: cores × clock × flops per cycle from its vector units.

    Flops per cycle per core: 32 with AVX-512 and FMA (assuming two 512-bit FMA units, so
    the fraction reported against it is a lower bound), 16 with AVX2 and FMA, 4 otherwise.
    The clock is /proc/cpuinfo's current "cpu MHz".
    """
    cores = len(os.sched_getaffinity(0))
    mhz, flags = float("nan"), set()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("cpu MHz") and math.isnan(mhz):
                mhz = float(line.split(":", 1)[1])
            elif line.startswith("flags") and not flags:
                flags = set(line.split(":", 1)[1].split())
    except OSError:
        pass
    per_cycle = 32 if {"avx512f", "fma"} <= flags else 16 if {"avx2", "fma"} <= flags else 4
    return {
        "cores": cores,
        "mhz": mhz,
        "fp64_flops_per_cycle_per_core": per_cycle,
        "peak_fp64_flops": cores * mhz * 1e6 * per_cycle,
    }
