"""``python -m vhmpc_jax.policy train|eval --config FILE --out DIR``: gradient-trained horizon policies.

``train`` trains one policy per weight of the config through the relaxed closed loop
(optax Adam), checkpointing every step with orbax (``--resume`` continues from the
latest); it writes policies/w*/ (each an orbax checkpoint plus policy.json), history.csv
and loss.png. ``eval`` scores the trained policies on the held-out set (hard horizons),
runs the rule's NSGA-II on the training set (the config's ``tune``) and scores its front
on the held-out set, re-runs a sample with IPOPT under each policy, and writes
policies.csv, rule_front.csv, ipopt_check.csv, fronts.png and EVAL.md.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from vhmpc_jax import compile_cache
from vhmpc_jax.config import ConfigError


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m vhmpc_jax.policy", description=__doc__.splitlines()[0])
    ap.add_argument("command", choices=("train", "eval"))
    ap.add_argument("--config", required=True, help="policy TOML (e.g. configs/policy/demo.toml)")
    ap.add_argument("--out", required=True)
    ap.add_argument(
        "--resume", action="store_true", help="train: continue from the latest checkpoint in --out"
    )
    ap.add_argument("--steps", type=int, help="train: steps per weight (overrides the config's)")
    ap.add_argument("--stop-after", type=int, help=argparse.SUPPRESS)  # tests: end early, as a kill would
    ap.add_argument("--no-progress", action="store_true")
    args = ap.parse_args(argv)
    compile_cache.enable()  # a later run of the same programs reads them from disk

    import dataclasses

    from vhmpc_jax.policy.train import load_policy_config, train

    try:
        cfg = load_policy_config(args.config)
        if args.steps is not None:
            if args.steps < 1:
                raise ConfigError(f"--steps: expected an integer ≥ 1, got {args.steps}")
            cfg = dataclasses.replace(cfg, steps=args.steps)
        t0 = time.perf_counter()
        if args.command == "train":
            rec = train(cfg, Path(args.out), args.resume, not args.no_progress, args.stop_after)
            state = "finished" if rec["done"] == rec["total"] else "stopped"
            took = time.perf_counter() - t0
            print(f"{state} after {rec['done']}/{rec['total']} steps in {took:.1f} s: {args.out}")
        else:
            from vhmpc_jax.policy.evaluate import evaluate

            res = evaluate(cfg, Path(args.out), not args.no_progress)
            for r in res["policies"]:
                print(
                    f"{r['policy']} (λ = {r['weight']:g}): realTimeFun {r['real_time_fun']:.2f}, "
                    f"safeFun {r['safe_fun']:.2f}, {r['versus_rule_front']} than the rule's front"
                )
            print(f"eval in {time.perf_counter() - t0:.1f} s: {Path(args.out) / 'EVAL.md'}")
    except ConfigError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
