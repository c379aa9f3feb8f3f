"""Where the bench's compile time goes: tracing, lowering and XLA's compilation of the
bench's pool, timed apart (docs/jax.md).

    python -m experiments.compile_parts [--batches 50,500,2000] [--runs 1] [--base VARIANT]
                                        [--out DIR]

For each batch the program is the one ``python -m vhmpc_jax.bench`` compiles: the sharing
pool at the bench's default widths (:func:`vhmpc_jax.loop.pool.default_lanes`) over the
bench's population. Its three stages are timed one after the other, cold (JAX's in-memory
caches cleared before each run, the persistent compilation cache off):

- ``trace_s``: Python tracing the pool into a jaxpr (one core);
- ``lower_s``: the jaxpr lowered to StableHLO;
- ``compile_s``: XLA's compilation (its HLO passes run on one core, LLVM's code
  generation on several).

The bench's ``compile_s`` is about their sum (its first call less its best run). With
each run come the compiled program's HLO instruction count and the temporary buffer XLA
allocates for it (``temp_bytes``, from ``memory_analysis()``). ``--base VARIANT``
compiles the code before one of :mod:`experiments.pool_ab`'s changes (its ``base``)
instead of the code as it is. Each run's figures are printed and written to
``compile_parts.json`` under ``--out``, with the machine's description. A diagnostic, not
a test.
"""

from __future__ import annotations

import argparse
import contextlib
import time
from pathlib import Path

import jax

from experiments import pool_ab
from vhmpc_jax import bench, compile_cache
from vhmpc_jax.io.machine import describe
from vhmpc_jax.io.results import write_json
from vhmpc_jax.loop import pool


def parts(runner, args) -> dict:
    """Seconds of each stage of ``runner``'s program (:func:`pool.make_pool_runner`) at
    ``args``, from cold."""
    jax.clear_caches()
    t0 = time.perf_counter()
    traced = runner.jitted.trace(*args)
    t1 = time.perf_counter()
    lowered = traced.lower()
    t2 = time.perf_counter()
    compiled = lowered.compile()
    t3 = time.perf_counter()
    return {
        "trace_s": t1 - t0,
        "lower_s": t2 - t1,
        "compile_s": t3 - t2,
        "total_s": t3 - t0,
        "hlo_instructions": compiled.as_text().count(" = "),
        "temp_bytes": int(compiled.memory_analysis().temp_size_in_bytes),
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(
        prog="python -m experiments.compile_parts", description=__doc__.splitlines()[0]
    )
    ap.add_argument("--batches", default="50,500,2000", help="comma-separated batch sizes")
    ap.add_argument("--runs", type=int, default=1, help="cold runs per batch")
    variants = sorted(pool_ab.VARIANTS | pool_ab.STATIC_VARIANTS)
    ap.add_argument("--base", choices=variants, help="the code before this pool_ab change")
    ap.add_argument("--out", default="runs/compile_parts")
    args = ap.parse_args(argv)
    try:
        batches = [int(b) for b in args.batches.split(",")]
    except ValueError:
        ap.error(f"--batches {args.batches!r}: expected comma-separated whole numbers")
    if min(batches) < 1 or args.runs < 1:
        ap.error(f"--batches and --runs must be >= 1, got {args.batches!r}, {args.runs}")
    robot, train, st = bench.training_setup([])
    pop = bench.draw_population(max(batches), 0)
    rows = []
    code, st = pool_ab.base_of(args.base, st) if args.base else (contextlib.nullcontext(), st)
    with compile_cache.disabled(), code:
        for b in batches:
            lanes = pool.default_lanes(b, 1)
            runner = pool.make_pool_runner(robot, st, lanes, share=True)
            program_args = runner.arguments(bench.population_params(robot, train, pop[:b]), b)[0]
            for r in range(args.runs):
                row = {"batch": b, "lanes": list(lanes), "run": r, **parts(runner, program_args)}
                print(
                    f"batch {b} (lanes {','.join(map(str, lanes))}), run {r}: trace {row['trace_s']:.1f} s, "
                    f"lower {row['lower_s']:.1f} s, XLA compile {row['compile_s']:.1f} s, "
                    f"total {row['total_s']:.1f} s ({row['hlo_instructions']} HLO instructions, "
                    f"{row['temp_bytes'] / 2**20:.1f} MiB of temporaries)",
                    flush=True,
                )
                rows.append(row)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    write_json({"base": args.base, "runs": rows, "machine": describe()}, out / "compile_parts.json")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
