"""Fig. 1: the training scenario with fixed horizons N = 2, 8, 15, 20 (fixed plant mode).

    python -m experiments.fig1 --out runs/fig1

Writes one run directory per horizon, ``fig1.png`` and ``fig1.json`` (metrics per N).
"""

from __future__ import annotations

from pathlib import Path

from experiments.common import metrics_table, parser, path_experiment
from vhmpc_jax.loop.reference import ControllerSpec

HORIZONS = (2, 8, 15, 20)


def run(out: str | Path, mode: str = "fixed") -> dict:
    specs = [ControllerSpec(n, mode=mode) for n in HORIZONS]
    _, result = path_experiment(
        out, "fig1", "paper_train.toml", "paper_sim.toml", specs, "Fig. 1: training scenario, fixed horizons"
    )
    return result


def main(argv=None) -> int:
    args = parser(__doc__.splitlines()[0], "runs/fig1").parse_args(argv)
    print(metrics_table(run(args.out), "N"))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
