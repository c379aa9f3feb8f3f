"""Run results on disk: ``summary.json`` and ``trajectory.csv``, and reading them back.

``trajectory.csv`` columns: t [s], x [m], y [m], theta [rad], v [m/s], omega [rad/s],
horizon, solve_ms [ms], status (a SolveStatus name). One row per solve, then one final
row (status ``end``) with the state at which the run ended and empty command fields.
"""

from __future__ import annotations

import csv
import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from vhmpc_jax.obstacles import Obstacle
from vhmpc_jax.problem import SolveStatus

if TYPE_CHECKING:  # io sits below the loops: it reads an Episode, never imports one at run time
    from vhmpc_jax.loop.reference import Episode

TRAJECTORY_COLUMNS = ("t", "x", "y", "theta", "v", "omega", "horizon", "solve_ms", "status")


def _clean(value):
    """JSON-safe: NaN and infinities become null."""
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, dict):
        return {k: _clean(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_clean(v) for v in value]
    return value


def scenario_record(ep: Episode) -> dict:
    sc = ep.scenario
    return {
        "name": sc.name,
        "source": sc.source,
        "start": list(sc.start),
        "goal": list(sc.goal),
        "time_limit": sc.time_limit,
        "obstacles": [{"kind": ob.kind, "params": list(ob.params)} for ob in sc.obstacles],
        "robot_radius": ep.robot.robot_radius,
        "robot_source": ep.robot.source,
    }


def write_episode(ep: Episode, out: str | Path, label: str | None = None) -> Path:
    """Write ``summary.json`` and ``trajectory.csv`` for one run into ``out``; returns ``out``."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    summary = dict(ep.summary)
    summary["label"] = label or ep.spec.label
    summary["scenario_detail"] = scenario_record(ep)
    (out / "summary.json").write_text(json.dumps(_clean(summary), indent=2) + "\n")
    with open(out / "trajectory.csv", "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(TRAJECTORY_COLUMNS)
        for i in range(len(ep.t)):
            w.writerow(
                [
                    f"{ep.t[i]:.6f}",
                    *(f"{c:.6f}" for c in ep.x[i]),
                    *(f"{c:.6f}" for c in ep.u[i]),
                    int(ep.horizon[i]),
                    f"{ep.solve_ms[i]:.4f}",
                    SolveStatus(int(ep.status[i])).name.lower(),
                ]
            )
        w.writerow([f"{ep.t_final:.6f}", *(f"{c:.6f}" for c in ep.x_final), "", "", "", "", "end"])
    return out


@dataclass(frozen=True)
class SavedRun:
    """A run read back from disk (enough to redraw every figure)."""

    summary: dict
    t: np.ndarray
    x: np.ndarray  # (M+1, 3) including the final state
    u: np.ndarray  # (M, 2)
    horizon: np.ndarray  # (M,)
    solve_ms: np.ndarray  # (M,)
    status: list[str]

    @property
    def label(self) -> str:
        return self.summary.get("label", "")

    @property
    def obstacles(self) -> tuple[Obstacle, ...]:
        obs = self.summary["scenario_detail"]["obstacles"]
        return tuple(Obstacle(o["kind"], tuple(o["params"])) for o in obs)


def read_run(path: str | Path) -> SavedRun:
    """Read a run directory written by :func:`write_episode`."""
    path = Path(path)
    summary = json.loads((path / "summary.json").read_text())
    with open(path / "trajectory.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    solves = [r for r in rows if r["status"] != "end"]
    return SavedRun(
        summary=summary,
        t=np.array([float(r["t"]) for r in rows]),
        x=np.array([[float(r["x"]), float(r["y"]), float(r["theta"])] for r in rows]).reshape(-1, 3),
        u=np.array([[float(r["v"]), float(r["omega"])] for r in solves]).reshape(-1, 2),
        horizon=np.array([int(r["horizon"]) for r in solves], dtype=int),
        solve_ms=np.array([float(r["solve_ms"]) for r in solves]),
        status=[r["status"] for r in solves],
    )


def write_json(data: dict | list, path: str | Path) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(_clean(data), indent=2) + "\n")
    return path


def append_json_line(data: dict, path: str | Path) -> Path:
    """Append ``data`` as one JSON line (as :func:`write_json` cleans it) and flush it, so
    that what a run has measured survives the run's being stopped."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with path.open("a") as f:
        f.write(json.dumps(_clean(data)) + "\n")
        f.flush()
    return path
