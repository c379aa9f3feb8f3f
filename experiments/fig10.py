"""Fig. 10: the real-world scenario, in simulation, with the real robot's settings.

    python -m experiments.fig10 --out runs/fig10

Uses ``configs/robot/paper_real.toml`` (0.1 m/s, T = 0.5 s) and Algorithm 1 with the
paper's parameters. Writes the run, ``fig10.png`` (path), ``fig10_horizon.png`` and
``fig10.json``.
"""

from __future__ import annotations

from pathlib import Path

from experiments.common import metrics_table, parser, path_experiment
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


def main(argv=None) -> int:
    args = parser(__doc__.splitlines()[0], "runs/fig10").parse_args(argv)
    print(metrics_table(run(args.out)))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
