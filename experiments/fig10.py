"""Fig. 10: the real-world scenario, in simulation, with the real robot's settings.

    python -m experiments.fig10 --out runs/fig10

Uses ``configs/robot/paper_real.toml`` (0.1 m/s, T = 0.5 s) and Algorithm 1 with the
paper's parameters. Writes the run, ``fig10.png`` (path) and ``fig10.json``.
"""

from __future__ import annotations

from pathlib import Path

from experiments.common import ROBOTS, SCENARIOS, parser, run_jobs
from vhmpc_jax.config import load_robot, load_scenario
from vhmpc_jax.io.plots import plot_horizon, plot_paths
from vhmpc_jax.io.results import write_json
from vhmpc_jax.loop.reference import ControllerSpec

KEYS = (
    "reached_goal",
    "collided",
    "time_to_goal_s",
    "num_solves",
    "rms_curvature",
    "rms_curvature_en_route",
    "min_clearance_m",
    "path_length_m",
    "safe_fun",
)


def run(out: str | Path, mode: str = "fixed") -> dict:
    out = Path(out)
    scenario = load_scenario(SCENARIOS / "paper_real.toml")
    robot = load_robot(ROBOTS / "paper_real.toml")
    runs = run_jobs([(scenario, robot, ControllerSpec(None, mode=mode), out / "var")])
    plot_paths(runs, out / "fig10.png", "Fig. 10: real-world scenario (simulated)")
    plot_horizon(runs, out / "fig10_horizon.png", "Real-world scenario: horizon over time")
    result = {k: runs[0].summary[k] for k in KEYS}
    result["horizons_used"] = sorted(set(runs[0].horizon.tolist()))
    write_json(
        {"scenario": scenario.source, "robot": robot.source, "mode": mode, "run": result},
        out / "fig10.json",
    )
    return result


def main(argv=None) -> int:
    args = parser(__doc__.splitlines()[0], "runs/fig10").parse_args(argv)
    print(run(args.out))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
