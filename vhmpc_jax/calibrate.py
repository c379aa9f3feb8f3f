"""``python -m vhmpc_jax.calibrate``: time the IPOPT reference per horizon and fit τ(N).

Runs the fixed-horizon closed loop on the training scenario for each horizon in
``--horizons`` (default 2..20), takes the median controller-step time of each run, fits
τ(N) = a + b·N, and writes the model (and the measurements) to ``--out``.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from vhmpc_jax.config import CONFIG_DIR, ConfigError, load_robot, load_scenario
from vhmpc_jax.io.machine import describe
from vhmpc_jax.loop.reference import ControllerSpec, run_episode
from vhmpc_jax.timing import fit


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m vhmpc_jax.calibrate", description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", default=str(CONFIG_DIR / "scenarios" / "paper_train.toml"))
    ap.add_argument("--robot", default=None)
    ap.add_argument("--horizons", default="2-20", help="range 'A-B' or comma list")
    ap.add_argument("--out", required=True, help="model file to write (JSON)")
    args = ap.parse_args(argv)
    try:
        scenario = load_scenario(args.scenario)
        robot = load_robot(args.robot)
        if "-" in args.horizons:
            lo, hi = (int(v) for v in args.horizons.split("-"))
            horizons = list(range(lo, hi + 1))
        else:
            horizons = [int(v) for v in args.horizons.split(",")]
    except (ConfigError, ValueError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    medians = []
    for n in horizons:
        ep = run_episode(scenario, robot, ControllerSpec(n))
        medians.append(float(np.median(ep.solve_ms)) / 1e3)
        print(
            f"N = {n:2d}: median step {medians[-1] * 1e3:.3f} ms over {len(ep.solve_ms)} solves", flush=True
        )
    model = fit(horizons, medians, describe())
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    data = model.to_json() | {"horizons": horizons, "median_step_s": medians, "scenario": scenario.source}
    out.write_text(json.dumps(data, indent=2) + "\n")
    print(f"tau(N) = {model.a * 1e3:.3f} + {model.b * 1e3:.4f} N ms -> {out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
