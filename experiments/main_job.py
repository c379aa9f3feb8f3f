"""The main job (``make demo``): tune, validate, then evaluate the tuned controller.

    python -m experiments.main_job --out runs/demo [--config configs/tune/paper.toml]
                                   [--eval-mode fixed|realtime]

1. the paper's NSGA-II (population 50, 200 generations) on the training scenario
   (``--config``; resumes ``OUT/tune`` when it holds a run of the same configuration),
   evaluated by the configuration's evaluator (``ipopt_tree``: the IPOPT reference whose
   episodes share their common steps), and a grid over the decision space
   (``grid.distances`` × every horizon) for the front's reference;
2. the selected solution and front members re-evaluated by the IPOPT reference
   (``OUT/tune/validation.csv``);
3. the evaluation scenario with the selected (threshold, horizon) beside the fixed
   horizons 2, 10, 20 and 10 with the CBF, by the IPOPT reference (``OUT/eval``);
4. ``OUT/REPORT.md`` with every stage's wall time, the tuning summary, the evaluation
   table and the figures (pareto.png, hypervolume.png, paths.png, horizon.png).
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import time
from pathlib import Path

from experiments.common import EVAL_SPECS, PATH_METRICS, SCENARIOS, machine, metrics_table, run_jobs
from vhmpc_jax import compile_cache
from vhmpc_jax.config import load_scenario
from vhmpc_jax.io.plots import plot_horizon, plot_paths
from vhmpc_jax.io.results import write_json
from vhmpc_jax.tune.config import load_tune_config
from vhmpc_jax.tune.evaluate import make_evaluator
from vhmpc_jax.tune.report import grid_search, write_outputs
from vhmpc_jax.tune.search import run_search

ROOT = Path(__file__).resolve().parent.parent


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m experiments.main_job", description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="runs/demo")
    ap.add_argument("--config", default=str(ROOT / "configs" / "tune" / "paper.toml"))
    ap.add_argument("--eval-mode", choices=("fixed", "realtime"), default="fixed")
    ap.add_argument("--no-grid", action="store_true", help="skip the grid over the decision space")
    ap.add_argument("--no-progress", action="store_true")
    args = ap.parse_args(argv)
    compile_cache.enable()  # a later run of the same programs reads them from disk
    out = Path(args.out)
    # shown relative to the working directory when it lies below it (REPORT.md, selected.json)
    rel = os.path.relpath(args.config)
    args.config = rel if not rel.startswith("..") else args.config
    cfg = load_tune_config(args.config)
    stages: dict[str, float] = {}
    reuse = ""

    # the IPOPT episode trees serve the search and then the grid, which reuses their steps
    shared = make_evaluator(cfg, cfg.population) if cfg.solver == "ipopt_tree" else None
    try:
        t0 = time.perf_counter()
        st = run_search(cfg, out / "tune", resume=True, progress=not args.no_progress, evaluator=shared)
        stages[f"tune (NSGA-II, {cfg.evaluations} evaluations, {cfg.solver} evaluator)"] = (
            time.perf_counter() - t0
        )
        grid = None
        if not args.no_grid:
            t0 = time.perf_counter()
            grid = grid_search(cfg, shared)
            stages[f"grid ({cfg.grid_distances} distances x every horizon, {cfg.solver})"] = (
                time.perf_counter() - t0
            )
        if shared is not None:
            p = shared.pool
            reuse = (
                f"Episode trees: {p.solves} steps solved, {p.reused} read from the trees "
                f"({p.reused / max(p.solves + p.reused, 1):.1%} of all steps), "
                f"largest worker tree {p.largest_tree()} steps."
            )
    finally:
        if shared is not None:
            shared.close()
    t0 = time.perf_counter()
    summary = write_outputs(cfg, st, out / "tune", grid=grid)
    stages["IPOPT validation and tuning outputs"] = time.perf_counter() - t0

    sel = summary["selected"]
    robot = cfg.robot
    if sel is not None:
        robot = robot.with_rule(sel["threshold_m"], sel["large_horizon"])
        chosen = f"the selected threshold {sel['threshold_m']:.3f} m and horizon {sel['large_horizon']}"
    else:
        chosen = (
            f"no selection ({summary['reason']}); the robot file's rule "
            f"({robot.horizon_rule.threshold} m, {robot.horizon_rule.large_horizon})"
        )
    t0 = time.perf_counter()
    scenario = load_scenario(SCENARIOS / "paper_eval.toml")
    specs = [dataclasses.replace(s, mode=args.eval_mode) for s in EVAL_SPECS]
    runs = run_jobs([(scenario, robot, s, out / "eval" / s.slug) for s in specs], workers=cfg.workers)
    plot_paths(runs, out / "eval" / "paths.png", "Evaluation scenario, tuned N vary vs fixed horizons")
    plot_horizon(
        [r for r in runs if r.summary["horizon"] == "var"],
        out / "eval" / "horizon.png",
        "Tuned N vary: horizon",
    )
    table = {r.label: {k: r.summary[k] for k in PATH_METRICS} for r in runs}
    stages["evaluation scenario (IPOPT, 5 controllers)"] = time.perf_counter() - t0
    write_json(
        {"stages_s": stages, "tune": summary, "evaluation": table, "episode_trees": reuse},
        out / "main_job.json",
    )

    total = sum(stages.values())
    lines = [
        "# Main job: tune, validate, evaluate",
        "",
        f"Machine: {machine()}. Configuration `{cfg.source}`. Command: `python -m experiments.main_job "
        f"--out {args.out} --config {args.config} --eval-mode {args.eval_mode}`.",
        "",
        "| stage | wall time (s) |",
        "|---|---|",
        *(f"| {k} | {v:.1f} |" for k, v in stages.items()),
        f"| total | {total:.1f} |",
        "",
        reuse,
        "",
        "## Tuning",
        "",
        (out / "tune" / "REPORT.md").read_text().split("\n", 2)[2].strip(),
        "",
        "![front](tune/pareto.png) ![hypervolume](tune/hypervolume.png)",
        "",
        f"## Evaluation scenario ({args.eval_mode} mode), N vary with {chosen}",
        "",
        metrics_table(table),
        "",
        "![paths](eval/paths.png) ![horizon](eval/horizon.png)",
        "",
    ]
    (out / "REPORT.md").write_text("\n".join(lines))
    print(
        "\n".join(f"{k}: {v:.1f} s" for k, v in stages.items())
        + f"\ntotal {total:.1f} s -> {out / 'REPORT.md'}"
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
