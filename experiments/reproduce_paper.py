"""Run every paper experiment and write ``REPORT.md`` beside the paper's numbers.

    python -m experiments.reproduce_paper --solver ipopt --out runs/paper [--starts 20] [--jobs 1]

Fig. 1, Fig. 4-5 and Fig. 10 run in the fixed plant mode (deterministic paths); Fig. 6-7
and Table 1 in the real-time mode, the paper's measurement, which takes about as long as
the simulated runs themselves (20 starts × 5 controllers × ~19 s ≈ 35 min with one job).
"""

from __future__ import annotations

import datetime
import json
import sys
import time
from pathlib import Path

from experiments import fig1, fig4_5, fig6_7_table1, fig10
from experiments.common import machine, markdown_table, metrics_table, parser
from experiments.paper_numbers import CLAIMS, TABLE1
from vhmpc_jax import compile_cache
from vhmpc_jax.io.results import read_run
from vhmpc_jax.metrics import hausdorff


def _path(out: Path, sub: str):
    return read_run(out / sub).x


def report(out: Path, r1: dict, r45: dict, t1: dict, r10: dict, meta: dict) -> str:
    lines = [
        "# Reproducing the paper with the IPOPT reference",
        "",
        f"Command: `{meta['command']}`  ",
        f"Machine: {meta['machine']}  ",
        f"Date: {meta['date']}; wall time {meta['wall_s']:.0f} s. {meta.get('table_note', '')}",
        "",
        "Every number below was written by this command into the run directories beside this",
        "file (`summary.json` per run); the figures are redrawn from those files.",
        "",
        "## Fig. 1: training scenario, fixed horizons (fixed plant mode)",
        "",
        f"Paper: {CLAIMS['fig1']}",
        "",
        metrics_table(r1, "N"),
        "",
    ]
    f1 = out / "fig1"
    h_15_20 = hausdorff(_path(f1, "N15"), _path(f1, "N20"))
    h_2_20 = hausdorff(_path(f1, "N2"), _path(f1, "N20"))
    lines += [
        f"Measured: Hausdorff distance between the N = 15 and N = 20 paths {h_15_20 * 100:.1f} cm, "
        f"between N = 2 and N = 20 {h_2_20 * 100:.1f} cm. ![fig1](fig1/fig1.png)",
        "",
        "## Fig. 4–5: evaluation scenario (fixed plant mode)",
        "",
        f"Paper: {CLAIMS['fig4']} {CLAIMS['fig5']}",
        "",
        metrics_table(r45),
        "",
    ]
    f45 = out / "fig4_5"
    h_var_20 = hausdorff(_path(f45, "var"), _path(f45, "N20"))
    h_var_2 = hausdorff(_path(f45, "var"), _path(f45, "N2"))
    lines += [
        f"Measured: the N vary path is {h_var_20 * 100:.1f} cm (Hausdorff) from N = 20's and "
        f"{h_var_2 * 100:.1f} cm from N = 2's; horizons used by N vary: "
        f"{r45['N vary']['horizons_used']}. ![fig4](fig4_5/fig4.png) ![fig5](fig4_5/fig5.png)",
        "",
        f"## Fig. 6–7 and Table 1: {meta['starts']} starts, {t1 and next(iter(t1.values()))['runs']} runs "
        f"per controller ({meta['table_mode']} plant mode)",
        "",
        f"Paper: {CLAIMS['fig6']} {CLAIMS['fig7']}",
        "",
        markdown_table(
            [
                "controller",
                "solves (ours)",
                "solves (paper)",
                "time s (ours)",
                "time s (paper)",
                "solves/s (ours)",
                "solves/s (paper)",
                "RMS κ median",
                "RMS κ en route median",
                "goal",
                "collided",
            ],
            [
                [
                    k,
                    v["num_solves"],
                    TABLE1[k]["num_solves"],
                    v["total_time_s"],
                    TABLE1[k]["total_time_s"],
                    v["solves_per_s"],
                    TABLE1[k]["solves_per_s"],
                    v["rms_curvature_median"],
                    v["rms_curvature_en_route_median"],
                    f"{v['reached_goal']}/{v['runs']}",
                    v["collided"],
                ]
                for k, v in t1.items()
            ],
        ),
        "",
    ]
    rate = {k: v["solves_per_s"] for k, v in t1.items()}
    paper_rate = {k: v["solves_per_s"] for k, v in TABLE1.items()}
    curv = {k: v["rms_curvature_median"] for k, v in t1.items()}
    curv_er = {k: v["rms_curvature_en_route_median"] for k, v in t1.items()}

    def ratio(d, a, b):
        return d[a] / d[b]

    lines += [
        "Ratios, which compare across machines better than absolute rates:",
        "",
        markdown_table(
            ["ratio", "ours", "paper"],
            [
                [
                    "solves/s, N vary / N = 2",
                    ratio(rate, "N vary", "N = 2"),
                    ratio(paper_rate, "N vary", "N = 2"),
                ],
                [
                    "solves/s, N = 20 / N = 2",
                    ratio(rate, "N = 20", "N = 2"),
                    ratio(paper_rate, "N = 20", "N = 2"),
                ],
                [
                    "solves/s, N = 10 (barrier) / N = 10",
                    ratio(rate, "N = 10 (barrier)", "N = 10"),
                    ratio(paper_rate, "N = 10 (barrier)", "N = 10"),
                ],
                ["RMS κ median, N vary / N = 2", ratio(curv, "N vary", "N = 2"), "“far below” 1"],
                ["RMS κ median, N vary / N = 20", ratio(curv, "N vary", "N = 20"), "“close to” 1"],
                [
                    "RMS κ median, N = 10 (barrier) / N = 10",
                    ratio(curv, "N = 10 (barrier)", "N = 10"),
                    "“slightly” above 1",
                ],
                [
                    "RMS κ en route median, N vary / N = 2",
                    ratio(curv_er, "N vary", "N = 2"),
                    "“far below” 1",
                ],
                [
                    "RMS κ en route median, N vary / N = 20",
                    ratio(curv_er, "N vary", "N = 20"),
                    "“close to” 1",
                ],
                [
                    "RMS κ en route median, N = 10 (barrier) / N = 10",
                    ratio(curv_er, "N = 10 (barrier)", "N = 10"),
                    "“slightly” above 1",
                ],
            ],
        ),
        "",
        "![fig6](table1/fig6.png) ![fig7](table1/fig7.png)",
        "",
        "## Fig. 10: real-world scenario in simulation (paper_real robot: 0.1 m/s, T = 0.5 s)",
        "",
        metrics_table(r10),
        "",
        f"Horizons used: {r10['N vary']['horizons_used']}.",
        "",
        "![fig10](fig10/fig10.png)",
        "",
        "## Where this differs from the paper, and why",
        "",
        "- **Absolute solve rates** are higher than Table 1's: the paper called IPOPT from MATLAB",
        "  on an i5-12500; here CasADi's `nlpsol` is called from Python with one solver built per",
        "  horizon and reused, so each solve costs a few milliseconds. The ordering of the",
        "  controllers and the ratios above are the comparable quantities.",
        "- **RMS curvature** follows the paper's definition exactly (central differences along the",
        "  index, points closer than 1 mm dropped). Runs that end by reversing a few millimetres",
        "  onto the goal have a cusp whose curvature dominates the mean, and in the real-time",
        "  mode, where a point is recorded every few millimetres, the second differences are",
        "  dominated by noise. The table therefore gives medians over the starts and a",
        "  companion metric, *RMS κ en route*: the same computation over the path before it",
        "  first comes within 0.5 m of the goal (not the paper's metric). The box plots (log",
        "  scale) show every run.",
        "- The obstacle constraint is the exact signed clearance for boxes and circles (the",
        "  released code used square-cornered inflated boxes and squared distances for circles),",
        "  and the CBF uses the same clearance as h; see `docs/method.md`.",
        "",
    ]
    return "\n".join(lines)


def main(argv=None) -> int:
    ap = parser(__doc__.splitlines()[0], "runs/paper")
    ap.add_argument("--starts", type=int, default=20, help="evaluation starts for Table 1 (1..20)")
    ap.add_argument("--jobs", type=int, default=1, help="parallel workers for Table 1")
    ap.add_argument("--table-mode", choices=("fixed", "realtime"), default="realtime")
    ap.add_argument(
        "--reuse-table",
        action="store_true",
        help="take Table 1 from OUT/table1/table1.json of an earlier run instead of re-running it",
    )
    args = ap.parse_args(argv)
    compile_cache.enable()  # a later run of the same programs reads them from disk
    out = Path(args.out)
    t0 = time.time()
    print("Fig. 1 ...", flush=True)
    r1 = fig1.run(out / "fig1")
    print("Fig. 4-5 ...", flush=True)
    r45 = fig4_5.run(out / "fig4_5")
    print("Fig. 10 ...", flush=True)
    r10 = fig10.run(out / "fig10")
    saved = out / "table1" / "table1.json"
    if args.reuse_table:
        if not saved.exists():
            ap.error(f"--reuse-table: {saved} does not exist; run without --reuse-table first")
        table = json.loads(saved.read_text())
        t1, starts, table_mode = table["table"], table["starts"], table["mode"]
        table_note = f"Table 1 reused from {saved} (measured on {table['machine']})."
    else:
        print(
            f"Fig. 6-7 / Table 1 ({args.starts} starts, {args.table_mode} mode, {args.jobs} jobs) ...",
            flush=True,
        )
        t1 = fig6_7_table1.run(out / "table1", args.starts, args.jobs, args.table_mode)
        starts, table_mode, table_note = args.starts, args.table_mode, ""
    meta = {
        "command": "python -m experiments.reproduce_paper "
        + " ".join(argv if argv is not None else sys.argv[1:]),
        "machine": machine(),
        "date": datetime.date.today().isoformat(),
        "wall_s": time.time() - t0,
        "starts": starts,
        "table_mode": table_mode,
        "table_note": table_note,
    }
    text = report(out, r1, r45, t1, r10, meta)
    (out / "REPORT.md").write_text(text)
    print(f"wrote {out / 'REPORT.md'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
