"""The bench's pool under two process environments, in fresh processes taken in turn
(docs/jax.md).

    python -m experiments.process_ab [--base-env KEY=VALUE ...] [--new-env KEY=VALUE ...]
                                     [--batch 2000] [--runs 2] [--order base,new,base,new]
                                     [--out DIR]

:mod:`experiments.pool_ab` compares two versions of the code in one process. Some changes
act only when a process starts, before JAX does (XLA's flags, through the environment
that ``vhmpc_jax/__init__.py`` reads): those need a process per run. Each entry of
``--order`` starts one, ``base`` with the ``--base-env`` variables set and ``new`` with
the ``--new-env`` ones (a variable set empty, ``KEY=``, is removed); the process draws the
bench's population at ``--batch`` as ``python -m vhmpc_jax.bench`` does, compiles the
sharing pool with its first call, then times ``--runs`` runs of it. Every run's wall time,
episodes/s and work are printed and written to ``process_ab.json`` under ``--out``, with
the best and the mean of ``new`` over ``base``; so is each process's first call (compile
and run). For instance ``--base-env VHMPC_SMALL_LOOP_BYTES=1024`` against the default
measures the loops compiled as one call (docs/speed.md, "Loops as one call").

A diagnostic, not a test.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

MARK = "process_ab result: "
# The environment this process started with: importing vhmpc_jax (the parent does, for its
# summary) writes its XLA flags into os.environ, which must not reach the processes it starts.
START_ENV = dict(os.environ)


def child(batch: int, runs: int, name: str) -> int:
    """In the fresh process: compile the pool, time ``runs`` runs, print them as JSON."""
    import jax

    from experiments.pool_ab import timed_run
    from vhmpc_jax import bench
    from vhmpc_jax.loop import pool

    robot, train, st = bench.training_setup([])
    params = bench.population_params(robot, train, bench.draw_population(batch, 0))
    runner = pool.make_pool_runner(robot, st, pool.default_lanes(batch, 1), share=True)
    t0 = time.perf_counter()
    jax.block_until_ready(runner(params, batch))
    first = time.perf_counter() - t0
    print(f"{name}: first call (compile and run) {first:.1f} s", flush=True)
    done = [timed_run(runner, params, batch, name) for _ in range(runs)]
    flags = os.environ.get("XLA_FLAGS", "")
    print(MARK + json.dumps({"first_call_s": first, "runs": done, "xla_flags": flags}))
    return 0


def env_items(items: list[str], flag: str) -> dict[str, str]:
    """``KEY=VALUE`` items as a dict; a ValueError names the item without ``=``."""
    out = {}
    for item in items:
        key, eq, value = item.partition("=")
        if not eq or not key:
            raise ValueError(f"{flag} {item!r}: expected KEY=VALUE")
        out[key] = value
    return out


def environment(changes: dict[str, str]) -> dict[str, str]:
    """The environment this process started with (:data:`START_ENV`), ``changes`` applied
    (an empty value removes the key)."""
    env = dict(START_ENV)
    for key, value in changes.items():
        if value:
            env[key] = value
        else:
            env.pop(key, None)
    return env


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m experiments.process_ab", description=__doc__.splitlines()[0])
    ap.add_argument("--base-env", action="append", default=[], metavar="KEY=VALUE")
    ap.add_argument("--new-env", action="append", default=[], metavar="KEY=VALUE")
    ap.add_argument("--batch", type=int, default=2000)
    ap.add_argument("--runs", type=int, default=2, help="timed runs per process, after its first call")
    ap.add_argument("--order", default="base,new,base,new", help="comma-separated processes: base or new")
    ap.add_argument("--out", default="runs/process_ab")
    ap.add_argument("--child", default=None, help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.child is not None:
        return child(args.batch, args.runs, args.child)
    order = args.order.split(",")
    if args.batch < 1 or args.runs < 1 or set(order) - {"base", "new"}:
        ap.error(
            f"--batch and --runs must be >= 1 and --order a list of base and new, got {args.batch}, "
            f"{args.runs}, {args.order!r}"
        )
    try:
        envs = {"base": env_items(args.base_env, "--base-env"), "new": env_items(args.new_env, "--new-env")}
    except ValueError as e:
        ap.error(str(e))
    from experiments.pool_ab import compare
    from vhmpc_jax.io.machine import describe
    from vhmpc_jax.io.results import write_json

    runs, processes = [], []
    for name in order:
        cmd = [sys.executable, "-m", "experiments.process_ab", "--child", name]
        cmd += ["--batch", str(args.batch), "--runs", str(args.runs)]
        out = subprocess.run(cmd, env=environment(envs[name]), capture_output=True, text=True)
        if out.returncode != 0:
            sys.stderr.write(out.stderr[-4000:])
            print(f"process_ab: the {name} process failed (exit {out.returncode})", file=sys.stderr)
            return 1
        lines = [ln for ln in out.stdout.splitlines() if ln.startswith(MARK)]
        print("\n".join(ln for ln in out.stdout.splitlines() if not ln.startswith(MARK)), flush=True)
        result = json.loads(lines[-1][len(MARK) :])
        runs += result["runs"]
        processes.append(
            {"code": name, "first_call_s": result["first_call_s"], "xla_flags": result["xla_flags"]}
        )
    summary = compare(runs)
    dest = Path(args.out)
    dest.mkdir(parents=True, exist_ok=True)
    write_json(
        {
            "batch": args.batch,
            "env": envs,
            "processes": processes,
            "runs": runs,
            **summary,
            "machine": describe(),
        },
        dest / "process_ab.json",
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
