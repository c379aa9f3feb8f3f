"""Fig. 6-7 and Table 1: 20 evaluation starts × 5 controllers in the real-time plant mode.

    python -m experiments.fig6_7_table1 --out runs/table1 [--starts 20] [--jobs 1] [--mode realtime]

The real-time mode is the paper's measurement (the plant moves while IPOPT solves), so
the numbers depend on this machine's speed; ``--jobs 2`` halves the wall time but then
two runs share the CPU. Writes every run, ``table1.csv``/``table1.json`` (means, with
the paper's values beside them), ``fig6.png`` (solves, time, solves/s) and ``fig7.png``
(RMS curvature).
"""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np

from experiments.common import EVAL_SPECS, ROBOTS, SCENARIOS, machine, parser, run_jobs
from experiments.paper_numbers import TABLE1
from vhmpc_jax.config import load_robot, load_scenario_set
from vhmpc_jax.io.plots import boxplots
from vhmpc_jax.io.results import write_json
from vhmpc_jax.loop.reference import ControllerSpec

COLUMNS = ("num_solves", "total_time_s", "solves_per_s")


def run(out: str | Path, starts: int = 20, jobs: int = 1, mode: str = "realtime") -> dict:
    out = Path(out)
    sset = load_scenario_set(SCENARIOS / "paper_eval_starts.toml")
    robot = load_robot(ROBOTS / "paper_sim.toml")
    scenarios = sset.scenarios[:starts]
    specs = [ControllerSpec(s.horizon, s.cbf, mode) for s in EVAL_SPECS]
    # Interleave controllers so parallel workers see the same mix of load.
    job_list = [
        (sc, robot, spec, out / spec.slug / f"start{i:02d}")
        for i, sc in enumerate(scenarios)
        for spec in specs
    ]
    runs = run_jobs(job_list, workers=jobs)
    by_label: dict[str, list] = {s.label: [] for s in specs}
    for run_ in runs:
        by_label[run_.label].append(run_)

    table = {}
    for label, group in by_label.items():
        row = {c: float(np.mean([r.summary[c] for r in group])) for c in COLUMNS}
        row["rms_curvature_median"] = float(np.median([r.summary["rms_curvature"] for r in group]))
        row["rms_curvature_en_route_median"] = float(
            np.median([r.summary["rms_curvature_en_route"] for r in group])
        )
        row["rms_curvature_mean"] = float(np.mean([r.summary["rms_curvature"] for r in group]))
        row["reached_goal"] = int(sum(r.summary["reached_goal"] for r in group))
        row["collided"] = int(sum(r.summary["collided"] for r in group))
        row["min_clearance_m"] = float(min(r.summary["min_clearance_m"] for r in group))
        row["runs"] = len(group)
        row["paper"] = TABLE1.get(label, {})
        table[label] = row

    with open(out / "table1.csv", "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(
            [
                "config",
                *COLUMNS,
                *(f"paper_{c}" for c in COLUMNS),
                "rms_curvature_median",
                "rms_curvature_en_route_median",
                "reached_goal",
                "collided",
                "runs",
            ]
        )
        for label, row in table.items():
            w.writerow(
                [
                    label,
                    *(f"{row[c]:.4f}" for c in COLUMNS),
                    *(row["paper"].get(c, "") for c in COLUMNS),
                    f"{row['rms_curvature_median']:.4f}",
                    f"{row['rms_curvature_en_route_median']:.4f}",
                    row["reached_goal"],
                    row["collided"],
                    row["runs"],
                ]
            )
    write_json(
        {
            "mode": mode,
            "starts": len(scenarios),
            "jobs": jobs,
            "machine": machine(),
            "scenario_set": sset.source,
            "robot": robot.source,
            "table": table,
        },
        out / "table1.json",
    )
    boxplots(
        {
            lab: {
                "Num of Opti": [r.summary["num_solves"] for r in g],
                "Total Time (s)": [r.summary["total_time_s"] for r in g],
                "Num of Opti / Total Time": [r.summary["solves_per_s"] for r in g],
            }
            for lab, g in by_label.items()
        },
        out / "fig6.png",
        f"Fig. 6: real-time performance ({mode} mode, {len(scenarios)} starts)",
    )
    boxplots(
        {
            lab: {
                "RMS curvature (1/m), paper's metric": [r.summary["rms_curvature"] for r in g],
                "RMS curvature en route (1/m)": [r.summary["rms_curvature_en_route"] for r in g],
            }
            for lab, g in by_label.items()
        },
        out / "fig7.png",
        "Fig. 7: trajectory smoothness",
        log=("RMS curvature (1/m), paper's metric", "RMS curvature en route (1/m)"),
    )
    return table


def main(argv=None) -> int:
    ap = parser(__doc__.splitlines()[0], "runs/table1")
    ap.add_argument("--starts", type=int, default=20, help="how many of the 20 starts to run")
    ap.add_argument("--jobs", type=int, default=1, help="parallel worker processes")
    ap.add_argument("--mode", choices=("fixed", "realtime"), default="realtime")
    args = ap.parse_args(argv)
    if not 1 <= args.starts <= 20:
        ap.error(f"--starts: expected 1..20, got {args.starts}")
    for label, row in run(args.out, args.starts, args.jobs, args.mode).items():
        print(
            f"{label:18s} "
            + "  ".join(f"{c} {row[c]:.2f} (paper {row['paper'].get(c, '–')})" for c in COLUMNS)
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
