"""Fig. 4-5: the evaluation scenario with N = 2, 10, 10 (barrier), 20 and N vary.

    python -m experiments.fig4_5 --out runs/fig4_5

Writes one run directory per controller, ``fig4.png`` (paths), ``fig5.png`` (horizon over
time of the variable-horizon run) and ``fig4_5.json`` (metrics per controller).
"""

from __future__ import annotations

from pathlib import Path

from experiments.common import EVAL_SPECS, ROBOTS, SCENARIOS, markdown_table, parser, run_jobs
from vhmpc_jax.config import load_robot, load_scenario
from vhmpc_jax.io.plots import plot_horizon, plot_paths
from vhmpc_jax.io.results import write_json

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
    "mean_solve_ms",
)


def run(out: str | Path, mode: str = "fixed") -> dict:
    out = Path(out)
    scenario = load_scenario(SCENARIOS / "paper_eval.toml")
    robot = load_robot(ROBOTS / "paper_sim.toml")
    specs = [s.__class__(s.horizon, s.cbf, mode) for s in EVAL_SPECS]
    runs = run_jobs([(scenario, robot, s, out / s.slug) for s in specs])
    plot_paths(runs, out / "fig4.png", "Fig. 4: evaluation scenario")
    var = [r for r in runs if r.summary["horizon"] == "var"]
    plot_horizon(var, out / "fig5.png", "Fig. 5: horizon over time (N vary)")
    result = {r.label: {k: r.summary[k] for k in KEYS} for r in runs}
    result["N vary"]["horizons_used"] = sorted(set(var[0].horizon.tolist()))
    write_json(
        {"scenario": scenario.source, "robot": robot.source, "mode": mode, "runs": result},
        out / "fig4_5.json",
    )
    return result


def main(argv=None) -> int:
    ap = parser(__doc__.splitlines()[0], "runs/fig4_5")
    ap.add_argument("--mode", choices=("fixed", "realtime"), default="fixed")
    args = ap.parse_args(argv)
    result = run(args.out, args.mode)
    cols = (
        "reached_goal",
        "collided",
        "time_to_goal_s",
        "rms_curvature_en_route",
        "min_clearance_m",
        "safe_fun",
        "mean_solve_ms",
    )
    print(
        markdown_table(("controller", *cols), [[lab, *(row[c] for c in cols)] for lab, row in result.items()])
    )
    print(f"N vary used horizons {result['N vary']['horizons_used']}")
    print(f"figures: {Path(args.out) / 'fig4.png'}, {Path(args.out) / 'fig5.png'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
