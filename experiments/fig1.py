"""Fig. 1: the training scenario with fixed horizons N = 2, 8, 15, 20 (fixed plant mode).

    python -m experiments.fig1 --out runs/fig1

Writes one run directory per horizon, ``fig1.png`` and ``fig1.json`` (metrics per N).
"""

from __future__ import annotations

from pathlib import Path

from experiments.common import ROBOTS, SCENARIOS, parser, run_jobs
from vhmpc_jax.config import load_robot, load_scenario
from vhmpc_jax.io.plots import plot_paths
from vhmpc_jax.io.results import write_json
from vhmpc_jax.loop.reference import ControllerSpec

HORIZONS = (2, 8, 15, 20)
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
    scenario = load_scenario(SCENARIOS / "paper_train.toml")
    robot = load_robot(ROBOTS / "paper_sim.toml")
    specs = [ControllerSpec(n, mode=mode) for n in HORIZONS]
    runs = run_jobs([(scenario, robot, s, out / s.slug) for s in specs])
    plot_paths(runs, out / "fig1.png", "Fig. 1: training scenario, fixed horizons")
    result = {r.label: {k: r.summary[k] for k in KEYS} for r in runs}
    write_json(
        {"scenario": scenario.source, "robot": robot.source, "mode": mode, "runs": result},
        out / "fig1.json",
    )
    return result


def main(argv=None) -> int:
    args = parser(__doc__.splitlines()[0], "runs/fig1").parse_args(argv)
    for label, row in run(args.out).items():
        print(label, row)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
