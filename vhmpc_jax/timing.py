"""The solve-time model: modelled IPOPT wall time per solve as a function of the horizon.

Notation
--------
N    : horizon of a solve
τ(N) : modelled wall time of one controller step at horizon N, s
       τ(N) = a + b·N   (fitted by ``python -m vhmpc_jax.calibrate``; a line is robust to
       the machine's timing noise and monotone in N)

In the fixed plant mode both closed loops (IPOPT and JAX) compute the solve rate, and so
realTimeFun, from this model: num_solves / Σ τ(N_t). That makes the objective
deterministic and identical for the two solvers; the real-time mode measures instead.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from vhmpc_jax.config import CONFIG_DIR, ConfigError

DEFAULT_MODEL = CONFIG_DIR / "timing" / "default.json"


@dataclass(frozen=True)
class TimingModel:
    """τ(N) = a + b·N in seconds, with the machine it was measured on."""

    a: float
    b: float
    machine: str = ""
    source: str = ""

    def solve_time(self, horizon):
        """Modelled seconds per solve; works on NumPy and JAX arrays of horizons."""
        return self.a + self.b * horizon

    def solves_per_s(self, horizons) -> float:
        """num_solves / Σ τ(N_t) over a run's horizons (NaN for an empty run)."""
        h = np.asarray(horizons, dtype=float)
        total = float(np.sum(self.solve_time(h)))
        return len(h) / total if total > 0 else float("nan")

    def to_json(self) -> dict:
        return {"model": "tau(N) = a + b*N seconds", "a": self.a, "b": self.b, "machine": self.machine}


def fit(horizons, seconds, machine: str = "") -> TimingModel:
    """Least-squares line τ(N) = a + b·N (with b ≥ 0) through measured (horizon, seconds) pairs."""
    n = np.asarray(horizons, dtype=float)
    t = np.asarray(seconds, dtype=float)
    A = np.stack([np.ones_like(n), n], axis=1)
    a, b = np.linalg.lstsq(A, t, rcond=None)[0]
    if b < 0:
        # A longer horizon is never cheaper to solve; a negative slope is timing noise
        # (seen with few horizons on a busy machine). Least squares with b = 0.
        a, b = float(np.mean(t)), 0.0
    return TimingModel(float(a), float(b), machine)


def load_timing(path: str | Path | None = None) -> TimingModel:
    """Read a model written by ``calibrate`` (the shipped default if ``path`` is None)."""
    path = Path(path) if path is not None else DEFAULT_MODEL
    try:
        data = json.loads(path.read_text())
    except FileNotFoundError:
        raise ConfigError(f"{path}: file not found") from None
    except json.JSONDecodeError as exc:
        raise ConfigError(f"{path}: not valid JSON ({exc})") from None
    for key in ("a", "b"):
        if not isinstance(data.get(key), (int, float)) or isinstance(data.get(key), bool):
            raise ConfigError(f"{path}: key '{key}': expected a number, got {data.get(key)!r}")
    model = TimingModel(float(data["a"]), float(data["b"]), str(data.get("machine", "")), str(path))
    if np.any(model.solve_time(np.arange(1, 41)) <= 0):
        raise ConfigError(f"{path}: expected a model with positive solve times for N = 1..40")
    return model
