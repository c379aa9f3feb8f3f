"""Figures, drawn from saved runs (:class:`~vhmpc_jax.io.results.SavedRun`) only."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.patches as mpatches  # noqa: E402
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from vhmpc_jax.io.results import SavedRun  # noqa: E402
from vhmpc_jax.obstacles import Obstacle  # noqa: E402


def draw_obstacles(ax, obstacles: Sequence[Obstacle], robot_radius: float | None = None) -> None:
    """Black obstacles, and (dashed) the region the robot centre must keep out of."""
    for ob in obstacles:
        cx, cy, a, b = ob.params
        if ob.kind == "box":
            ax.add_patch(mpatches.Rectangle((cx - a, cy - b), 2 * a, 2 * b, color="k"))
            if robot_radius:
                ax.add_patch(
                    mpatches.FancyBboxPatch(
                        (cx - a, cy - b),
                        2 * a,
                        2 * b,
                        boxstyle=f"round,pad={robot_radius}",
                        fill=False,
                        ls="--",
                        lw=0.6,
                        ec="0.5",
                    )
                )
        else:
            ax.add_patch(mpatches.Circle((cx, cy), a, color="k"))
            if robot_radius:
                ax.add_patch(
                    mpatches.Circle((cx, cy), a + robot_radius, fill=False, ls="--", lw=0.6, ec="0.5")
                )


def plot_paths(runs: Sequence[SavedRun], path: str | Path, title: str = "") -> Path:
    """All runs' paths over their (shared) scenario, like the paper's Fig. 1, 4 and 10."""
    fig, ax = plt.subplots(figsize=(6, 6))
    detail = runs[0].summary["scenario_detail"]
    draw_obstacles(ax, runs[0].obstacles, detail.get("robot_radius"))
    for run in runs:
        ax.plot(run.x[:, 0], run.x[:, 1], lw=1.4, label=run.label)
    ax.plot(*detail["start"][:2], "go", ms=6, label="start")
    ax.plot(*detail["goal"][:2], "r*", ms=10, label="goal")
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, loc="upper left")
    ax.set_title(title or detail["name"])
    return _save(fig, path)


def plot_horizon(runs: Sequence[SavedRun], path: str | Path, title: str = "Prediction horizon") -> Path:
    """Horizon of each solve over time, like the paper's Fig. 5."""
    fig, ax = plt.subplots(figsize=(7, 3))
    for run in runs:
        ax.step(run.t[: len(run.horizon)], run.horizon, where="post", label=run.label)
    ax.set_xlabel("time (s)")
    ax.set_ylabel("prediction horizon N")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    ax.set_title(title)
    return _save(fig, path)


def plot_run(run: SavedRun, path: str | Path) -> Path:
    """One run: the path, the commands and the horizon (written by ``simulate``)."""
    fig, axes = plt.subplots(1, 2, figsize=(11, 5), gridspec_kw={"width_ratios": [1, 1.2]})
    ax = axes[0]
    detail = run.summary["scenario_detail"]
    draw_obstacles(ax, run.obstacles, detail.get("robot_radius"))
    ax.plot(run.x[:, 0], run.x[:, 1], "b-", lw=1.4)
    ax.plot(*detail["start"][:2], "go")
    ax.plot(*detail["goal"][:2], "r*", ms=10)
    ax.set_aspect("equal")
    ax.grid(alpha=0.3)
    s = run.summary
    ax.set_title(f"{detail['name']}: {run.label}")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ts = run.t[: len(run.horizon)]
    ax2 = axes[1]
    ax2.plot(ts, run.u[:, 0], label="v (m/s)")
    ax2.plot(ts, run.u[:, 1], label="ω (rad/s)")
    ax2.step(ts, np.asarray(run.horizon) / 10.0, where="post", label="N / 10")
    ax2.set_xlabel("time (s)")
    ax2.grid(alpha=0.3)
    ax2.legend(fontsize=8)
    outcome = "goal" if s["reached_goal"] else ("collision" if s["collided"] else "timeout")
    ax2.set_title(
        f"{outcome}, {s['num_solves']} solves, RMS κ {s['rms_curvature']:.3g} 1/m, "
        f"clearance {s['min_clearance_m']:.3f} m",
        fontsize=9,
    )
    return _save(fig, path)


def boxplots(
    groups: dict[str, dict[str, Sequence[float]]],
    path: str | Path,
    title: str = "",
    log: Sequence[str] = (),
) -> Path:
    """One panel per metric, one box per configuration (the paper's Fig. 6 and 7)."""
    metrics = list(next(iter(groups.values())).keys())
    fig, axes = plt.subplots(1, len(metrics), figsize=(4.2 * len(metrics), 4), squeeze=False)
    labels = list(groups)
    for ax, metric in zip(axes[0], metrics, strict=True):
        data = [np.asarray(groups[lab][metric], dtype=float) for lab in labels]
        ax.boxplot(data, flierprops={"marker": "+", "markeredgecolor": "r"})
        ax.set_xticks(range(1, len(labels) + 1), labels, rotation=30, fontsize=8)
        ax.set_title(metric, fontsize=10)
        if metric in log:
            ax.set_yscale("log")
        ax.grid(alpha=0.3)
    fig.suptitle(title)
    return _save(fig, path)


def _save(fig, path: str | Path) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path
