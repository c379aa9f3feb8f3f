"""Fig. 4-5: the evaluation scenario with N = 2, 10, 10 (barrier), 20 and N vary.

    python -m experiments.fig4_5 --out runs/fig4_5 [--mode fixed|realtime]

Writes one run directory per controller, ``fig4.png`` (paths), ``fig5.png`` (horizon over
time of the variable-horizon run) and ``fig4_5.json`` (metrics per controller).
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

from experiments.common import EVAL_SPECS, metrics_table, parser, path_experiment
from vhmpc_jax.io.plots import plot_horizon


def run(out: str | Path, mode: str = "fixed") -> dict:
    specs = [dataclasses.replace(s, mode=mode) for s in EVAL_SPECS]
    runs, result = path_experiment(
        out, "fig4_5", "paper_eval.toml", "paper_sim.toml", specs, "Fig. 4: evaluation scenario"
    )
    # paths.png is Fig. 4 under the paper's name
    (Path(out) / "fig4_5.png").replace(Path(out) / "fig4.png")
    var = [r for r in runs if r.summary["horizon"] == "var"]
    plot_horizon(var, Path(out) / "fig5.png", "Fig. 5: horizon over time (N vary)")
    return result


def main(argv=None) -> int:
    ap = parser(__doc__.splitlines()[0], "runs/fig4_5")
    ap.add_argument("--mode", choices=("fixed", "realtime"), default="fixed")
    args = ap.parse_args(argv)
    result = run(args.out, args.mode)
    print(metrics_table(result))
    print(f"N vary used horizons {result['N vary']['horizons_used']}")
    print(f"figures: {Path(args.out) / 'fig4.png'}, {Path(args.out) / 'fig5.png'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
