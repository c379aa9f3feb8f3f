"""Horizon policies: the relaxed Algorithm 1 and a small MLP, both ν = π_θ(HorizonInputs).

Notation
--------
d_j, d_j^prev : distance to obstacle j's boundary now and at the previous step, m
s_j           : size(obs_j), m;  h_j : cos of the angle between heading and the way to obstacle j
k, L          : Algorithm 1's parameters per metre of size (threshold k·s_j, horizon L·s_j)
τ             : temperature; τ_d = τ·distance_scale (m), τ_a = τ·approach_scale (m per step)
σ             : the logistic function

Relaxed Algorithm 1 (``kind = "rule"``): obstacle j triggers with weight
w_j = σ((k·s_j − d_j)/τ_d) · σ((d_j^prev − d_j)/τ_a) and asks for ν_j = N_min + w_j·(L·s_j + ½ − N_min);
ν = max_j ν_j (N_min without obstacles). As τ → 0, w_j is Algorithm 1's trigger and the
relaxed stage masks of :mod:`vhmpc_jax.solvers.jaxmpc` select round(L·s_j + ½) =
ceil(L·s_j) stages (where L·s_j is not an integer), Algorithm 1's horizon.

MLP (``kind = "mlp"``): per obstacle, features (d_j, closing speed (d_j^prev − d_j)/(v_max·T),
s_j, h_j) → tanh layers → ν_j = N_min + (N_max − N_min)·σ(out_j); ν = max_j ν_j. It sees the
rule's inputs and the heading, so it can express the rule and more.
"""

from __future__ import annotations

from dataclasses import dataclass

import jax
import jax.numpy as jnp
import numpy as np

from vhmpc_jax.config import RobotConfig
from vhmpc_jax.horizon import expanded_horizons
from vhmpc_jax.loop.batched import HorizonInputs


@dataclass(frozen=True)
class Relaxation:
    """The relaxed horizon's settings (static)."""

    temperature: float = 0.3  # 0: the hard rule (trigger and masks)
    distance_scale: float = 0.1  # m per unit of temperature, the threshold's sigmoid
    approach_scale: float = 0.01  # m per step per unit of temperature, the approach sigmoid
    relax: float = 1.0  # ρ, m: see jaxmpc.Options.relax


@dataclass(frozen=True)
class PolicySpec:
    """Which policy, and the sizes it needs (static, hashable)."""

    kind: str  # "rule" or "mlp"
    n_min: int
    n_max: int
    step_length: float  # v_max·T, m: the closing speed's unit
    hidden: tuple[int, ...] = (16, 16)
    relaxation: Relaxation = Relaxation()

    def __call__(self, theta, inp: HorizonInputs):
        return rule(self, theta, inp) if self.kind == "rule" else mlp(self, theta, inp)


def spec_for(
    robot: RobotConfig, kind: str, hidden=(16, 16), relaxation: Relaxation | None = None
) -> PolicySpec:
    if kind not in ("rule", "mlp"):
        raise ValueError(f"policy kind: expected 'rule' or 'mlp', got {kind!r}")
    return PolicySpec(
        kind,
        robot.horizon_min,
        robot.horizon_max,
        robot.v_max * robot.period,
        tuple(int(h) for h in hidden),
        relaxation or Relaxation(),
    )


def _step(x, scale, temperature):
    """σ(x/scale·τ), or the step x > 0 at τ = 0 (the hard rule; x = 0 counts as False)."""
    if temperature == 0.0:
        return (x > 0).astype(jnp.result_type(float))
    return jax.nn.sigmoid(x / (scale * temperature))


def rule(spec: PolicySpec, theta, inp: HorizonInputs):
    """The relaxed Algorithm 1; theta = {"k": k, "large": L} per metre of size."""
    rx = spec.relaxation
    # Algorithm 1's "d ≤ k·s": at τ = 0 the comparison must include equality
    near = _step(theta["k"] * inp.sizes - inp.dist + (1e-12 if rx.temperature == 0.0 else 0.0),
                 rx.distance_scale, rx.temperature)  # fmt: skip
    closing = jnp.where(jnp.isfinite(inp.prev_dist), inp.prev_dist - inp.dist, -1.0)
    approach = _step(closing, rx.approach_scale, rx.temperature)
    weight = jnp.where(inp.valid, near * approach, 0.0)
    if rx.temperature == 0.0:  # Algorithm 1's ceil(L·s), exactly
        target = expanded_horizons(jnp, theta["large"], inp.sizes, spec.n_min, spec.n_max)
    else:
        target = jnp.clip(theta["large"] * inp.sizes + 0.5, spec.n_min, spec.n_max)
    return jnp.max(spec.n_min + weight * (target - spec.n_min), initial=float(spec.n_min))


def features(spec: PolicySpec, inp: HorizonInputs):
    """(C, 4) per-obstacle features, each of order one."""
    closing = jnp.where(jnp.isfinite(inp.prev_dist), inp.prev_dist - inp.dist, 0.0) / spec.step_length
    dist = jnp.where(inp.valid, inp.dist, 10.0)
    return jnp.stack(
        [jnp.clip(dist, -1.0, 10.0), jnp.clip(closing, -2.0, 2.0), inp.sizes, inp.heading], axis=1
    )


def mlp(spec: PolicySpec, theta, inp: HorizonInputs):
    h = features(spec, inp)
    for i, (W, b) in enumerate(theta["layers"]):
        h = h @ W + b
        if i < len(theta["layers"]) - 1:
            h = jnp.tanh(h)
    nu_j = spec.n_min + (spec.n_max - spec.n_min) * jax.nn.sigmoid(h[:, 0])
    return jnp.max(jnp.where(inp.valid, nu_j, float(spec.n_min)), initial=float(spec.n_min))


def init(spec: PolicySpec, robot: RobotConfig, seed: int) -> dict:
    """Initial parameters: the robot file's Algorithm 1 (rule) or a seeded MLP (float64)."""
    if spec.kind == "rule":
        r = robot.horizon_rule
        return {"k": np.asarray(r.k, float), "large": np.asarray(r.large_per_size, float)}
    rng = np.random.default_rng(seed)
    sizes = (4, *spec.hidden, 1)
    layers = []
    for a, b in zip(sizes[:-1], sizes[1:], strict=True):
        layers.append((rng.normal(0.0, 1.0 / np.sqrt(a), (a, b)), np.zeros(b)))
    return {"layers": layers}


def hard(spec: PolicySpec) -> PolicySpec:
    """The same policy with the trigger's sigmoids replaced by steps (for evaluation)."""
    return PolicySpec(spec.kind, spec.n_min, spec.n_max, spec.step_length, spec.hidden,
                      Relaxation(0.0, *_rest(spec.relaxation)))  # fmt: skip


def _rest(r: Relaxation):
    return r.distance_scale, r.approach_scale, r.relax
