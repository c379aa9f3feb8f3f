"""``python -m vhmpc_jax.tune --config FILE --out DIR``: NSGA-II over the batched simulator.

Writes evaluations.csv (every individual evaluated, every generation), checkpoints/
(orbax, every generation; ``--resume`` continues from the latest), pareto.csv,
pareto.png, hypervolume.png, selected.json, validation.csv (IPOPT re-evaluation of the
selected solution and front members) and REPORT.md. ``--grid`` also evaluates a dense
grid of the decision space and reports the NSGA-II front's hypervolume as a fraction of
the grid front's.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from vhmpc_jax import compile_cache, hosts
from vhmpc_jax.config import ConfigError


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m vhmpc_jax.tune", description=__doc__.splitlines()[0])
    ap.add_argument("--config", required=True, help="tuner TOML (e.g. configs/tune/paper.toml)")
    ap.add_argument("--out", required=True)
    ap.add_argument("--resume", action="store_true", help="continue from the latest checkpoint in --out")
    ap.add_argument("--seed", type=int)
    ap.add_argument("--pop", type=int, help="population size")
    ap.add_argument("--generations", type=int, help="generations after the initial population")
    ap.add_argument("--mode", choices=("fixed", "realtime"))
    ap.add_argument(
        "--solver", choices=("jax", "ipopt", "ipopt_tree"), help="evaluator (default: the config's)"
    )
    ap.add_argument("--grid", action="store_true", help="also evaluate a dense grid of the decision space")
    ap.add_argument("--no-validate", action="store_true", help="skip the IPOPT re-evaluation")
    ap.add_argument("--no-progress", action="store_true")
    args = ap.parse_args(argv)
    compile_cache.enable()  # a later run of the same programs reads them from disk

    from vhmpc_jax.tune.config import load_tune_config

    out = Path(args.out)
    try:
        cfg = load_tune_config(args.config).with_overrides(
            seed=args.seed,
            population=args.pop,
            generations=args.generations,
            mode=args.mode,
            solver=args.solver,
        )
        multi = _join(cfg)
        if multi and not hosts.is_main():
            from vhmpc_jax.tune.evaluate import JaxEvaluator

            JaxEvaluator(cfg, cfg.population, cache=False).follow()  # process 0 writes everything
            return 0
        try:
            return _run(args, cfg, out)
        finally:
            if multi:
                hosts.announce(hosts.STOP)  # the other processes' evaluators end
    except ConfigError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2


def _join(cfg) -> bool:
    """Join a multi-process run the environment asks for (vhmpc_jax.hosts): process 0 runs
    the search and writes, the others run its JAX evaluations' share of the devices."""
    try:
        asked = hosts.settings() is not None
    except ValueError as exc:
        raise ConfigError(str(exc)) from None
    if asked and cfg.solver != "jax":  # refused before joining: no process waits for this one
        raise ConfigError(
            f"a jax.distributed run ({hosts.ADDRESS} set) evaluates with solver = 'jax'; "
            f"the {cfg.solver} evaluator runs on one host"
        )
    return hosts.initialize()


def _run(args, cfg, out: Path) -> int:
    from vhmpc_jax.tune.report import grid_search, write_outputs
    from vhmpc_jax.tune.search import run_search

    try:
        stages = {}
        t0 = time.perf_counter()
        st = run_search(cfg, out, resume=args.resume, progress=not args.no_progress)
        stages["search_s"] = time.perf_counter() - t0
        grid = None
        if args.grid:
            t0 = time.perf_counter()
            grid = grid_search(cfg)
            stages["grid_s"] = time.perf_counter() - t0
        t0 = time.perf_counter()
        summary = write_outputs(cfg, st, out, grid=grid, validation=not args.no_validate)
        stages["outputs_and_validation_s"] = time.perf_counter() - t0
    except ConfigError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    sel = summary["selected"]
    pick = "none" if sel is None else f"threshold {sel['threshold_m']:.3f} m, N {sel['large_horizon']}"
    times = ", ".join(f"{k[:-2]} {v:.1f} s" for k, v in stages.items())
    print(f"{summary['evaluations']} evaluations; selected {pick}; {times} -> {out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
