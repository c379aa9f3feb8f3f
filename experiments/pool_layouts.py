"""The bench's sharing pool in several layouts (widths, horizon classes and their split),
timed in turn in one process (docs/speed.md, "The stalled robot's plan").

    python -m experiments.pool_layouts [--batch 2000] [--rounds 2] [--out DIR]
        [--layouts "128:2,1;160:2,1;128:3,1,1:2,11,20"]

Each layout is ``W:S1,S2[:N1,N2,...]``: W lanes over all devices, at one width, split
between the horizon classes N1, N2, ... (default 2 and the robot's largest horizon) by
the shares S1, S2, ... (:func:`vhmpc_jax.loop.pool.make_pool_runner`). The bench's
population at ``--batch`` (drawn as ``python -m vhmpc_jax.bench`` draws it) runs through
each layout's pool, compiled first, then in ``--rounds`` rounds (the order reversed every
other round, since the machine's speed drifts): each run's wall time, episodes/s and
work, per class its busy lanes and blocked passes (``PoolStats``;
:func:`experiments.pool_ab.timed_run`) are printed, and written to ``pool_layouts.json``
under ``--out`` with whether each layout's Traces equal the first's to the bit
(:func:`experiments.pool_ab.same_trace`; the classes change the rounding, the width alone
does not). A
diagnostic, not a test.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import jax

from experiments.pool_ab import same_trace, timed_run
from vhmpc_jax import bench
from vhmpc_jax.io.machine import describe
from vhmpc_jax.io.results import write_json
from vhmpc_jax.loop import pool


def parse_layout(text: str, n_max: int) -> tuple[int, tuple[float, ...], tuple[int, ...]]:
    """``W:S1,S2[:N1,N2,...]`` as (lanes, shares, classes); a ValueError names the text."""
    parts = text.split(":")
    try:
        if len(parts) not in (2, 3):
            raise ValueError
        lanes = int(parts[0])
        shares = tuple(float(x) for x in parts[1].split(","))
        classes = tuple(int(x) for x in parts[2].split(",")) if len(parts) == 3 else (2, n_max)
        if lanes < 1 or len(shares) != len(classes) or min(shares) <= 0:
            raise ValueError
    except ValueError:
        raise ValueError(
            f"--layouts item {text!r}: expected W:S1,S2[:N1,N2,...] with one positive share per class"
        ) from None
    return lanes, shares, classes


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(
        prog="python -m experiments.pool_layouts", description=__doc__.splitlines()[0]
    )
    ap.add_argument("--batch", type=int, default=2000)
    ap.add_argument("--layouts", default="128:2,1;160:2,1;192:2,1")
    ap.add_argument("--rounds", type=int, default=2)
    ap.add_argument("--out", default="runs/pool_layouts")
    args = ap.parse_args(argv)
    robot, train, st = bench.training_setup([])
    try:
        layouts = [parse_layout(t, st.n_max) for t in args.layouts.split(";")]
    except ValueError as e:
        ap.error(str(e))
    if args.batch < 1 or args.rounds < 1:
        ap.error(f"--batch {args.batch}, --rounds {args.rounds}: expected positive numbers")
    pop = bench.draw_population(args.batch, 0)
    params = bench.population_params(robot, train, pop)
    names = [
        f"{w} lanes, classes {','.join(map(str, c))} split {','.join(f'{x:g}' for x in s)}"
        for w, s, c in layouts
    ]
    runners, first = {}, {}
    for name, (w, shares, classes) in zip(names, layouts, strict=True):
        runners[name] = pool.make_pool_runner(
            robot, st, (w,), share=True, classes=classes, class_shares=shares
        )
        t0 = time.perf_counter()
        first[name] = jax.block_until_ready(runners[name](params, args.batch))
        print(f"{name}: first call (compile and run) {time.perf_counter() - t0:.1f} s", flush=True)
    runs: list[dict] = []
    for r in range(args.rounds):
        for name in names if r % 2 == 0 else names[::-1]:
            runs.append({"layout": name, "round": r, **timed_run(runners[name], params, args.batch, name)})
    ref = first[names[0]]
    same = {n: not same_trace(ref, first[n], f"{names[0]}; {n}:")["max_abs_diff"] for n in names[1:]}
    for n in names:
        rates = [f"{x['episodes_per_s']:.1f}" for x in runs if x["layout"] == n]
        print(f"{n}: {', '.join(rates)} episodes/s")
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    write_json(
        {"batch": args.batch, "runs": runs, "same_as_first": same, "machine": describe()},
        out / "pool_layouts.json",
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
