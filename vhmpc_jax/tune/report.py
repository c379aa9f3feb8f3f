"""The tuner's outputs: front, selection, grid, IPOPT validation, figures and REPORT.md.

Selection (the paper's rule): among the rank-1 members of the final population whose
safeFun is below ``safe_threshold``, the one with the best (lowest) realTimeFun.
"""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np

from vhmpc_jax.io.results import write_json
from vhmpc_jax.tune.config import TuneConfig
from vhmpc_jax.tune.evaluate import aggregate, ipopt_summaries, make_evaluator
from vhmpc_jax.tune.search import COLUMNS, State, hypervolume, ranks


def unique_rows(X: np.ndarray, F: np.ndarray, r: np.ndarray):
    _, idx = np.unique(np.round(X, 12), axis=0, return_index=True)
    idx = np.sort(idx)
    return X[idx], F[idx], r[idx]


def front(st: State, rank: int = 1):
    """Members of the final population with the given rank (unique x), sorted by realTimeFun."""
    # pymoo numbers fronts from 0; here the front is rank 1 as in the paper.
    X, F, r = unique_rows(st.pop_X, st.pop_F, st.pop_rank.astype(int) + 1)
    keep = r == rank
    order = np.argsort(F[keep, 0], kind="mergesort")
    return X[keep][order], F[keep][order]


def select(X: np.ndarray, F: np.ndarray, safe_threshold: float) -> int | None:
    """Index of the paper's choice among front members (X, F): lowest realTimeFun, safeFun < threshold."""
    ok = np.flatnonzero(F[:, 1] < safe_threshold)
    if len(ok) == 0:
        return None
    order = np.lexsort((F[ok, 1], F[ok, 0]))  # lowest realTimeFun; ties: lower safeFun
    return int(ok[order[0]])


def validation_members(X: np.ndarray, chosen: int | None, count: int) -> list[int]:
    """The selected member plus ``count`` others spread evenly along the front."""
    others = [i for i in range(len(X)) if i != chosen]
    if len(others) > count:
        others = [others[int(round(j))] for j in np.linspace(0, len(others) - 1, count)]
    return ([chosen] if chosen is not None else []) + others


def validate(cfg: TuneConfig, X: np.ndarray, F: np.ndarray, members: list[int], out: Path) -> list[dict]:
    """Re-evaluate front members with the IPOPT reference (process pool); validation.csv."""
    Xv = X[members]
    F_ip, cols = aggregate(ipopt_summaries(cfg, Xv), cfg.robot, cfg.aggregate)
    rows = []
    for j, i in enumerate(members):
        row = {
            "selected": j == 0 and len(members) > 0 and i == members[0],
            "threshold_m": float(X[i, 0]),
            "large_horizon": int(X[i, 1]),
            "tuner_real_time_fun": float(F[i, 0]),
            "ipopt_real_time_fun": float(F_ip[j, 0]),
            "tuner_safe_fun": float(F[i, 1]),
            "ipopt_safe_fun": float(F_ip[j, 1]),
            "ipopt_failed_episodes": int(cols["failed_episodes"][j]),
        }
        for key in ("real_time_fun", "safe_fun"):
            a, b = row[f"ipopt_{key}"], row[f"tuner_{key}"]
            row[f"{key}_rel_diff"] = abs(b - a) / abs(a) if a else float("nan")
        rows.append(row)
    with open(out / "validation.csv", "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=list(rows[0]) if rows else ["selected"])
        w.writeheader()
        w.writerows(rows)
    return rows


def grid_search(cfg: TuneConfig, evaluator=None):
    """A dense grid (distances × every horizon) evaluated in one batch: (X, F, front mask).

    ``evaluator``: an open one to use (an ``ipopt_tree`` evaluator that ran the search
    reuses its steps); by default a new one, closed after.
    """
    d = np.linspace(cfg.threshold[0], cfg.threshold[1], cfg.grid_distances)
    h = np.arange(cfg.large_horizon[0], cfg.large_horizon[1] + 1)
    X = np.array([(a, b) for a in d for b in h], float)
    own = evaluator is None
    if own:
        evaluator = make_evaluator(cfg, len(X))
    try:
        F, _ = evaluator(X)
    finally:
        if own:
            evaluator.close()
    return X, F, ranks(F) == 1


def plot_front(path: Path, st: State, chosen: tuple[float, float] | None, grid=None) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 4.5))
    if grid is not None:
        ax.scatter(grid[1][:, 0], grid[1][:, 1], s=6, c="0.8", label="grid")
        gf = grid[1][grid[2]]
        gf = gf[np.argsort(gf[:, 0])]
        ax.plot(gf[:, 0], gf[:, 1], "-", c="0.5", lw=1, label="grid front")
    for rank, style in ((2, dict(marker="s", c="tab:orange")), (1, dict(marker="o", c="tab:blue"))):
        _, F = front(st, rank)
        if len(F):
            ax.scatter(F[:, 0], F[:, 1], s=22, label=f"rank {rank}", **style)
    if chosen is not None:
        ax.scatter(
            [chosen[0]], [chosen[1]], s=160, facecolors="none", edgecolors="red", lw=2, label="selected"
        )
    ax.set_xlabel("realTimeFun (C1 − solves/s)")
    ax.set_ylabel("safeFun")
    ax.set_title("NSGA-II final population (cf. the paper's Fig. 3)")
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def plot_hypervolume(path: Path, st: State) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 3.5))
    ax.plot(np.arange(len(st.hypervolume)), st.hypervolume, "-o", ms=3)
    ax.set_xlabel("generation")
    ax.set_ylabel("hypervolume")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def write_outputs(cfg: TuneConfig, st: State, out: Path, grid=None, validation: bool = True) -> dict:
    """pareto.csv, pareto.png, hypervolume.png, selected.json, validation.csv, REPORT.md."""
    fronts = []
    for rank in (1, 2):
        X, F = front(st, rank)
        fronts += [(rank, x, f) for x, f in zip(X, F, strict=True)]
    with open(out / "pareto.csv", "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["rank", "threshold_m", "large_horizon", "real_time_fun", "safe_fun"])
        for rank, x, f in fronts:
            w.writerow([rank, f"{x[0]:.10g}", int(x[1]), f"{f[0]:.10g}", f"{f[1]:.10g}"])
    X1, F1 = front(st, 1)
    chosen = select(X1, F1, cfg.safe_threshold)
    summary: dict = {
        "config": cfg.source,
        "config_digest": cfg.digest(),
        "rule": "rank 1 of the final population, safeFun < safe_threshold, lowest realTimeFun",
        "safe_threshold": cfg.safe_threshold,
        "evaluations": int(len(st.history)),
        "generations": int(st.generation + 1),
        "evaluation_s": st.eval_s,
        "hypervolume": float(st.hypervolume[-1]) if len(st.hypervolume) else 0.0,
        "hv_reference": list(cfg.hv_reference),
        "front_size": int(len(X1)),
    }
    if chosen is None:
        summary["selected"] = None
        summary["reason"] = f"no rank-1 member has safeFun < {cfg.safe_threshold}"
    else:
        row = _history_row(st, X1[chosen])
        summary["selected"] = {
            "threshold_m": float(X1[chosen, 0]),
            "large_horizon": int(X1[chosen, 1]),
            "real_time_fun": float(F1[chosen, 0]),
            "safe_fun": float(F1[chosen, 1]),
            **{k: row[k] for k in COLUMNS[5:]},
        }
    if grid is not None:
        gX, gF, gfront = grid
        hv_grid = hypervolume(gF[gfront], cfg.hv_reference)
        summary["grid"] = {
            "points": int(len(gX)),
            "front_size": int(gfront.sum()),
            "hypervolume": hv_grid,
            "nsga_hv_fraction": summary["hypervolume"] / hv_grid if hv_grid > 0 else float("nan"),
        }
        with open(out / "grid.csv", "w", newline="") as fh:
            w = csv.writer(fh)
            w.writerow(["threshold_m", "large_horizon", "real_time_fun", "safe_fun", "front"])
            for x, f, m in zip(gX, gF, gfront, strict=True):
                w.writerow([f"{x[0]:.10g}", int(x[1]), f"{f[0]:.10g}", f"{f[1]:.10g}", int(m)])
    plot_front(out / "pareto.png", st, None if chosen is None else tuple(F1[chosen]), grid)
    plot_hypervolume(out / "hypervolume.png", st)
    rows = []
    if validation and (cfg.validate > 0 or chosen is not None) and len(X1):
        members = validation_members(X1, chosen, cfg.validate)
        rows = validate(cfg, X1, F1, members, out)
        summary["validation"] = {
            "members": len(rows),
            "max_rel_diff_real_time_fun": max(r["real_time_fun_rel_diff"] for r in rows),
            "max_rel_diff_safe_fun": max(r["safe_fun_rel_diff"] for r in rows),
        }
    write_json(summary, out / "selected.json")
    (out / "REPORT.md").write_text(_report(cfg, summary, rows))
    return summary


def _history_row(st: State, x) -> dict:
    hit = np.flatnonzero(np.all(np.isclose(st.history[:, 1:3], x, rtol=0, atol=1e-12), axis=1))
    return dict(zip(COLUMNS, st.history[hit[0]], strict=True))


def _report(cfg: TuneConfig, s: dict, rows: list[dict]) -> str:
    lines = [
        "# NSGA-II tuning report",
        "",
        f"Configuration `{cfg.source}` (digest {s['config_digest']}): population {cfg.population}, "
        f"{cfg.generations} generations after the initial one, {s['evaluations']} evaluations, "
        f"{len(cfg.scenarios)} scenario(s) per individual ({cfg.aggregate}), {cfg.mode} mode, "
        f"evaluator {cfg.solver}, seed {cfg.seed}.",
        "",
        f"- Evaluation wall time: {s['evaluation_s']:.1f} s "
        f"({s['evaluations'] * len(cfg.scenarios) / max(s['evaluation_s'], 1e-9):.2f} episodes/s).",
        f"- Final hypervolume (reference {tuple(cfg.hv_reference)}): {s['hypervolume']:.6g}; "
        f"front size {s['front_size']}.",
    ]
    sel = s.get("selected")
    if sel:
        lines.append(
            f"- Selected (safeFun < {cfg.safe_threshold:g}, best realTimeFun): threshold "
            f"{sel['threshold_m']:.3f} m, large horizon {sel['large_horizon']}, realTimeFun "
            f"{sel['real_time_fun']:.3f}, safeFun {sel['safe_fun']:.3f}."
        )
    else:
        lines.append(f"- No selection: {s.get('reason')}.")
    if "grid" in s:
        g = s["grid"]
        lines.append(
            f"- Grid: {g['points']} points, front of {g['front_size']}, hypervolume {g['hypervolume']:.6g}; "
            f"the NSGA-II front reaches {100 * g['nsga_hv_fraction']:.1f} % of it."
        )
    if rows:
        lines += [
            "",
            "## IPOPT validation (validation.csv)",
            "",
            f"| selected | threshold m | N | realTimeFun {cfg.solver} | realTimeFun IPOPT "
            f"| safeFun {cfg.solver} | safeFun IPOPT |",
            "|---|---|---|---|---|---|---|",
        ]
        for r in rows:
            lines.append(
                f"| {'yes' if r['selected'] else ''} | {r['threshold_m']:.3f} | {r['large_horizon']} | "
                f"{r['tuner_real_time_fun']:.3f} | {r['ipopt_real_time_fun']:.3f} | "
                f"{r['tuner_safe_fun']:.3f} | {r['ipopt_safe_fun']:.3f} |"
            )
        v = s["validation"]
        lines += [
            "",
            f"Largest relative difference: realTimeFun {v['max_rel_diff_real_time_fun']:.3g}, "
            f"safeFun {v['max_rel_diff_safe_fun']:.3g}.",
        ]
    return "\n".join(lines) + "\n"
