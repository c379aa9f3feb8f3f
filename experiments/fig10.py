"""Fig. 10: the real-world scenario, in simulation, with the real robot's settings.

    python -m experiments.fig10 --out runs/fig10
    python -m experiments.fig10 --log runs/deploy [--out DIR]   # a deploy run's log

Uses ``configs/robot/paper_real.toml`` (0.1 m/s, T = 0.5 s) and Algorithm 1 with the
paper's parameters. Writes the run, ``fig10.png`` (path), ``fig10_horizon.png`` and
``fig10.json``.
"""

from __future__ import annotations

from pathlib import Path

from experiments.common import ROBOTS, SCENARIOS, metrics_table, parser, path_experiment
from vhmpc_jax.io.plots import plot_horizon
from vhmpc_jax.loop.reference import ControllerSpec


def run(out: str | Path, mode: str = "fixed") -> dict:
    runs, result = path_experiment(
        out,
        "fig10",
        "paper_real.toml",
        "paper_real.toml",
        [ControllerSpec(None, mode=mode)],
        "Fig. 10: real-world scenario (simulated)",
    )
    plot_horizon(runs, Path(out) / "fig10_horizon.png", "Real-world scenario: horizon over time")
    return result


def plot_log(log: str | Path, out: str | Path, scenario_file: str) -> Path:
    """Fig. 10 from a deploy log (``deploy.csv`` of ``python -m vhmpc_jax.deploy --log``)."""
    import csv

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from vhmpc_jax.config import load_robot, load_scenario
    from vhmpc_jax.io.plots import draw_obstacles

    log, out = Path(log), Path(out)
    with open(log / "deploy.csv") as fh:
        rows = list(csv.DictReader(fh))
    if not rows:
        raise SystemExit(f"{log / 'deploy.csv'}: no cycles logged")
    scenario = load_scenario(scenario_file)
    robot = load_robot(ROBOTS / "paper_real.toml")
    t = [float(r["t"]) for r in rows]
    fig, (ax, bx) = plt.subplots(1, 2, figsize=(11, 5), gridspec_kw={"width_ratios": [1, 1.2]})
    draw_obstacles(ax, scenario.obstacles, robot.robot_radius)
    ax.plot([float(r["x"]) for r in rows], [float(r["y"]) for r in rows], lw=1.5, label="robot (deploy log)")
    ax.plot(*scenario.start[:2], "go", label="start")
    ax.plot(*scenario.goal[:2], "r*", ms=10, label="goal")
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.legend()
    bx.step(t, [int(float(r["horizon"])) for r in rows], where="post")
    bx.set_xlabel("t (s)")
    bx.set_ylabel("horizon N (0: hold)")
    fig.suptitle("Fig. 10 from a deploy log")
    fig.tight_layout()
    out.mkdir(parents=True, exist_ok=True)
    path = out / "fig10_deploy.png"
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def main(argv=None) -> int:
    ap = parser(__doc__.splitlines()[0], "runs/fig10")
    ap.add_argument("--log", help="draw a deploy run's log directory instead of simulating")
    ap.add_argument("--scenario", default=str(SCENARIOS / "paper_real.toml"), help="with --log: its scenario")
    args = ap.parse_args(argv)
    if args.log:
        out = args.out if args.out != "runs/fig10" else args.log  # by default beside the log
        print(f"wrote {plot_log(args.log, out, args.scenario)}")
        return 0
    print(metrics_table(run(args.out)))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
