"""``python -m vhmpc_jax.simulate``: one closed-loop run, written to ``--out``.

Writes ``summary.json`` (metrics), ``trajectory.csv`` (one row per solve) and ``run.png``.
Bad input (a missing or invalid file, a bad flag) exits with status 2 and one line on
stderr naming the file, key or flag.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from vhmpc_jax import compile_cache
from vhmpc_jax.config import ConfigError, check_compatible, load_robot, load_scenario


def _horizon(text: str) -> int | None:
    if text == "var":
        return None
    try:
        n = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer horizon or 'var', got {text!r}") from None
    if n < 1:
        raise argparse.ArgumentTypeError(f"expected a horizon ≥ 1, got {n}")
    return n


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="python -m vhmpc_jax.simulate", description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", required=True, help="scenario TOML (configs/scenarios/...)")
    ap.add_argument(
        "--robot", default=None, help="robot/controller TOML (default configs/robot/paper_sim.toml)"
    )
    ap.add_argument(
        "--solver",
        choices=("ipopt", "jax"),
        default="ipopt",
        help="MPC backend: the CasADi/IPOPT reference or the batched JAX solver (its real-time mode "
        "takes each solve's duration from the timing model)",
    )
    ap.add_argument(
        "--horizon",
        type=_horizon,
        default=None,
        metavar="{N|var}",
        help="fixed horizon N (horizon_min..horizon_max) or 'var' for Algorithm 1 (default var)",
    )
    ap.add_argument(
        "--cbf", action="store_true", help="discrete CBF obstacle constraint (robot file's gamma)"
    )
    ap.add_argument("--mode", choices=("fixed", "realtime"), default="fixed", help="plant mode")
    ap.add_argument(
        "--threshold",
        type=float,
        default=None,
        metavar="M",
        help="Algorithm 1 switching distance at the training obstacle, m",
    )
    ap.add_argument(
        "--large-horizon",
        type=int,
        default=None,
        metavar="N",
        help="Algorithm 1 expanded horizon at the training obstacle",
    )
    ap.add_argument("--out", required=True, help="output directory")
    return ap


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    compile_cache.enable()  # a later run of the same programs reads them from disk
    try:
        scenario = load_scenario(args.scenario)
        robot = load_robot(args.robot)
        if args.threshold is not None and args.threshold < 0:
            raise ConfigError(f"--threshold: expected a non-negative distance in m, got {args.threshold}")
        if args.large_horizon is not None and not (
            robot.horizon_min <= args.large_horizon <= robot.horizon_max
        ):
            raise ConfigError(
                f"--large-horizon: expected an integer in [{robot.horizon_min}, {robot.horizon_max}], "
                f"got {args.large_horizon}"
            )
        if args.horizon is not None and not robot.horizon_min <= args.horizon <= robot.horizon_max:
            raise ConfigError(
                f"--horizon: expected 'var' or an integer in [{robot.horizon_min}, {robot.horizon_max}] "
                f"(horizon_min/horizon_max of {robot.source}), got {args.horizon}"
            )
        robot = robot.with_rule(args.threshold, args.large_horizon)
    except ConfigError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2

    # Imported after validation so a bad file is reported without loading CasADi.
    from vhmpc_jax.io.plots import plot_run
    from vhmpc_jax.io.results import read_run, write_episode
    from vhmpc_jax.loop.reference import ControllerSpec, run_episode

    spec = ControllerSpec(horizon=args.horizon, cbf=args.cbf, mode=args.mode)
    try:
        check_compatible(scenario, robot)
        if args.solver == "jax":
            from vhmpc_jax.loop.batched import run_scenarios

            episode = run_scenarios(robot, [(scenario, args.horizon, args.cbf)], mode=args.mode)[0]
        else:
            episode = run_episode(scenario, robot, spec)
    except ConfigError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    out = write_episode(episode, Path(args.out))
    plot_run(read_run(out), out / "run.png")
    s = episode.summary
    outcome = "reached the goal" if s["reached_goal"] else ("collided" if s["collided"] else "timed out")
    print(
        f"{scenario.name} {spec.label} [{spec.mode}]: {outcome} at t = {s['total_time_s']:.2f} s, "
        f"{s['num_solves']} solves ({s['solves_per_s']:.1f}/s), RMS curvature {s['rms_curvature']:.4g} 1/m, "
        f"min clearance {s['min_clearance_m']:.4f} m -> {out}"
    )
    print(json.dumps({k: s[k] for k in ("real_time_fun", "safe_fun", "path_length_m")}))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
