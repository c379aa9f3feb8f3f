"""Training horizon policies through the relaxed, differentiable closed loop.

Notation
--------
θ        : policy parameters (a pytree of float64 arrays)
ν_i      : the horizon the policy gives at step i of an episode (real under the relaxation)
a_i      : 1 where a solve happened (the episode still running), else 0
τ(N)     : the shipped timing model's solve time a + b·N (configs/timing/default.json)
rtf      : relaxed realTimeFun  C1 − Σa_i / Σa_i·τ(ν_i)   (the paper's, with ν for N)
safe     : safeFun over the recorded states (the paper's; differentiable in the states)
goal     : ‖x_final − goal‖ over (x, y), m
λ        : the weight on realTimeFun; loss = λ·rtf/rtf₀ + (1 − λ)·safe/safe₀ + w_goal·goal,
           rtf₀ and safe₀ the initial policy's values on the training set (so both terms
           start at one); sweeping λ traces a front

The closed loop is :func:`vhmpc_jax.loop.batched.episode` with the policy in place of
Algorithm 1, relaxed stage masks, and the solver's one-step derivatives
(``jaxmpc.Options.differentiable``); its scan runs every step (``early_stop=False``) so
reverse mode goes through it. Episodes freeze at the goal, a collision or the time limit
as in the hard loop; those events are steps in θ and carry no gradient.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
from dataclasses import dataclass
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from vhmpc_jax.config import (
    ConfigError,
    RobotConfig,
    Scenario,
    _read_toml,
    _Table,
    load_robot,
    load_scenario_set,
)
from vhmpc_jax.loop import batched
from vhmpc_jax.policy.policies import PolicySpec, Relaxation, hard, init, spec_for
from vhmpc_jax.solvers import jaxmpc


@dataclass(frozen=True)
class PolicyConfig:
    """A resolved policy experiment (see configs/policy/*.toml)."""

    source: str
    robot: RobotConfig
    train: tuple[Scenario, ...]
    heldout: tuple[Scenario, ...]
    kind: str = "mlp"
    hidden: tuple[int, ...] = (16, 16)
    seed: int = 0
    relaxation: Relaxation = Relaxation()
    steps: int = 30
    learning_rate: float = 0.02
    weights: tuple[float, ...] = (0.2, 0.5, 0.8)
    goal_weight: float = 1.0
    ipopt_sample: int = 2
    tune: str | None = None  # a tuner config: its NSGA-II front of the rule is the comparison

    def digest(self) -> str:
        skip = {"source", "ipopt_sample", "tune"}
        ident = {f.name: getattr(self, f.name) for f in dataclasses.fields(self) if f.name not in skip}
        ident["robot"] = repr(dataclasses.replace(self.robot, source=""))
        ident["train"] = [repr(dataclasses.replace(s, source="")) for s in self.train]
        ident["heldout"] = [repr(dataclasses.replace(s, source="")) for s in self.heldout]
        text = json.dumps(ident, sort_keys=True, default=str)
        return hashlib.sha256(text.encode()).hexdigest()[:16]


def load_policy_config(path: str | Path) -> PolicyConfig:
    """Read and validate a policy experiment file."""
    data, name = _read_toml(path)
    base = Path(name).parent
    top = _Table(data, name)
    d = PolicyConfig("", RobotConfig(), (), ())
    robot = load_robot(base / top.string("robot"))
    train = load_scenario_set(base / top.string("train_set")).scenarios
    heldout = load_scenario_set(base / top.string("heldout_set")).scenarios
    seed = top.integer("seed", d.seed, check=lambda v: v >= 0, expected="a non-negative integer")
    tune = top._raw("tune", None, "a tuner configuration file")
    if tune is not None and not isinstance(tune, str):
        raise top.fail("tune", "a tuner configuration file", tune)
    pos = dict(check=lambda v: v > 0, expected="a positive number")

    p = top.table("policy")
    kind = p.string("kind", d.kind, choices=("rule", "mlp"))
    hidden = p._raw("hidden", list(d.hidden), "a list of positive integers")
    if not (isinstance(hidden, list) and all(isinstance(h, int) and h > 0 for h in hidden)):
        raise p.fail("hidden", "a list of positive integers", hidden)
    p.finish()

    r = top.table("relax")
    dr = Relaxation()
    relaxation = Relaxation(
        r.number("temperature", dr.temperature, **pos),
        r.number("distance_scale", dr.distance_scale, **pos),
        r.number("approach_scale", dr.approach_scale, **pos),
        r.number("constraint_relax", dr.relax, **pos),
    )
    r.finish()

    t = top.table("train")
    steps = t.integer("steps", d.steps, check=lambda v: v >= 1, expected="an integer ≥ 1")
    lr = t.number("learning_rate", d.learning_rate, **pos)
    weights = t._raw("weights", list(d.weights), "a list of numbers in [0, 1]")
    if not (
        isinstance(weights, list)
        and weights
        and all(isinstance(w, (int, float)) and not isinstance(w, bool) and 0 <= w <= 1 for w in weights)
    ):
        raise t.fail("weights", "a non-empty list of numbers in [0, 1]", weights)
    goal_weight = t.number("goal_weight", d.goal_weight, check=lambda v: v >= 0, expected="a number ≥ 0")
    t.finish()

    e = top.table("eval")
    ipopt_sample = e.integer(
        "ipopt_sample", d.ipopt_sample, check=lambda v: v >= 0, expected="an integer ≥ 0"
    )
    e.finish()
    top.finish()
    return PolicyConfig(
        source=name,
        robot=robot,
        train=train,
        heldout=heldout,
        kind=kind,
        hidden=tuple(hidden),
        seed=seed,
        relaxation=relaxation,
        steps=steps,
        learning_rate=lr,
        weights=tuple(float(w) for w in weights),
        goal_weight=goal_weight,
        ipopt_sample=ipopt_sample,
        tune=None if tune is None else str((base / tune).resolve()),
    )


def capacity(cfg: PolicyConfig) -> int:
    return max(1, max(len(s.obstacles) for s in cfg.train + cfg.heldout))


def params_of(cfg: PolicyConfig, scenarios) -> batched.EpisodeParams:
    """Stacked episode inputs (Algorithm 1 from the robot file; a policy overrides it)."""
    items = [batched.episode_params(s, cfg.robot, None, False, capacity(cfg)) for s in scenarios]
    return jax.tree.map(jnp.asarray, batched.stack(items))


def relaxed_objectives(
    robot: RobotConfig, trace: batched.Trace, p: batched.EpisodeParams, temperature: float
):
    """(rtf, safe, goal) of one relaxed episode (see the module notation).

    The solve time is τ(Σ_k m_k), the stages in effect under the relaxed masks: as τ → 0
    it is τ(round(ν)), the hard loop's.
    """
    from vhmpc_jax.loop.reference import timing_model

    tm, obj = timing_model(), robot.objectives
    a = trace.active.astype(trace.x.dtype)
    if temperature == 0.0:
        stages = trace.horizon.astype(a.dtype)
    else:
        stages = jax.vmap(lambda nu: jaxmpc.masks(nu, robot.horizon_max, temperature)[0].sum())(trace.nu)
    compute = jnp.sum(a * (tm.a + tm.b * stages))
    rtf = obj.c1 - jnp.sum(a) / jnp.maximum(compute, 1e-12)
    safe = batched.safe_fun(trace, p, obj.c2, obj.c3)
    goal = jnp.linalg.norm(trace.x_final[:2] - p.goal[:2])
    return rtf, safe, goal


class Simulator:
    """The jitted closed loops a policy experiment needs (compiled once per shape)."""

    def __init__(self, cfg: PolicyConfig, relaxation: Relaxation | None = None):
        self.cfg = cfg
        robot = cfg.robot
        rx = relaxation or cfg.relaxation
        self.spec: PolicySpec = spec_for(robot, cfg.kind, cfg.hidden, rx)
        limit = max(s.time_limit for s in cfg.train + cfg.heldout)
        opt = jaxmpc.Options(n_max=robot.horizon_max, temperature=rx.temperature, relax=rx.relax,
                             differentiable=True)  # fmt: skip
        self.static = batched.static_for(robot, limit, "fixed", opt)._replace(early_stop=False)
        relaxed = batched.batched_episodes(robot, self.static, self.spec)

        def objectives(theta, params):
            """(rtf, safe, goal, gated) per episode; gated: solves whose derivative was dropped."""
            trace = relaxed(params, theta)
            rtf, safe, goal = jax.vmap(lambda tr, p: relaxed_objectives(robot, tr, p, rx.temperature))(
                trace, params
            )
            gated = jnp.sum(trace.active & (trace.residual >= opt.diff_tol), axis=1)
            return rtf, safe, goal, gated

        def loss(theta, params, lam, scales):
            rtf, safe, goal, gated = objectives(theta, params)
            value = lam * rtf / jnp.abs(scales[0]) + (1 - lam) * safe / scales[1] + cfg.goal_weight * goal
            return jnp.mean(value), (rtf, safe, goal, gated)

        self.objectives = jax.jit(objectives)
        self.loss = jax.jit(loss)
        self.value_and_grad = jax.jit(jax.value_and_grad(loss, has_aux=True))
        hard_static = batched.static_for(robot, limit, "fixed")
        self.hard_spec = hard(self.spec)
        self.hard = jax.jit(batched.batched_episodes(robot, hard_static, self.hard_spec))

    def initial(self) -> dict:
        return jax.tree.map(jnp.asarray, init(self.spec, self.cfg.robot, self.cfg.seed))


def to_numpy(tree):
    return jax.tree.map(np.asarray, tree)


# ---------------------------------------------------------------------------- training

CHECKPOINTS = "checkpoints"
HISTORY = ("weight_index", "step", "loss", "rtf", "safe", "goal_m", "gated_solves")


class Checkpoints:
    """orbax checkpoints of a training run (every step; the last two kept)."""

    def __init__(self, out: Path):
        import orbax.checkpoint as ocp

        self.ocp = ocp
        options = ocp.CheckpointManagerOptions(max_to_keep=2, enable_async_checkpointing=False, create=True)
        self.manager = ocp.CheckpointManager((out / CHECKPOINTS).absolute(), options=options)

    def latest(self, target) -> tuple[dict, dict] | None:
        step = self.manager.latest_step()
        if step is None:
            return None
        ocp = self.ocp
        got = self.manager.restore(
            step,
            args=ocp.args.Composite(arrays=ocp.args.StandardRestore(target), meta=ocp.args.JsonRestore()),
        )
        return got["arrays"], got["meta"]

    def save(self, step: int, arrays, meta: dict) -> None:
        ocp = self.ocp
        self.manager.save(
            step, args=ocp.args.Composite(arrays=ocp.args.StandardSave(arrays), meta=ocp.args.JsonSave(meta))
        )
        self.manager.wait_until_finished()

    def close(self) -> None:
        self.manager.close()


def optimizer(cfg: PolicyConfig):
    import optax

    return optax.chain(optax.clip_by_global_norm(1.0), optax.adam(cfg.learning_rate))


def train(
    cfg: PolicyConfig,
    out: Path,
    resume: bool,
    progress: bool = True,
    stop_after: int | None = None,
    sim: Simulator | None = None,
) -> dict:
    """Train one policy per weight λ (in order), checkpointing every step; returns the run's record.

    Each weight's saved policy is its best iterate: the parameters with the lowest training
    loss among those evaluated (the loss is not monotone: an episode that stops reaching
    the goal is a cliff in θ, which a step can go over).

    ``stop_after`` ends the run after that many (global) steps, as an interruption would;
    ``sim`` reuses a Simulator of this configuration (and its compilations).
    """
    import optax
    from tqdm import tqdm

    out = Path(out)
    sim = sim or Simulator(cfg)
    P = params_of(cfg, cfg.train)
    opt = optimizer(cfg)
    theta0 = sim.initial()
    W, S = len(cfg.weights), cfg.steps
    target = {
        "thetas": [theta0] * W,
        "best": [theta0] * W,
        "best_loss": np.full(W, np.inf),
        "opt_state": opt.init(theta0),
        "history": np.zeros((W * S, len(HISTORY))),
    }
    if out.exists() and any(out.iterdir()) and not resume:
        raise ConfigError(f"{out}: already holds a run; pass --resume to continue it, or a new --out")
    out.mkdir(parents=True, exist_ok=True)
    ck = Checkpoints(out)
    got = ck.latest(jax.tree.map(np.asarray, target))
    if got is not None:
        state, meta = got
        if meta["digest"] != cfg.digest():
            ck.close()
            raise ConfigError(
                f"{out}: its checkpoints are of another configuration (digest {meta['digest']}, "
                f"this one {cfg.digest()}); use a new --out"
            )
        done, scales = int(meta["done"]), np.asarray(meta["scales"], float)
        thetas = [jax.tree.map(jnp.asarray, t) for t in state["thetas"]]
        best = [jax.tree.map(jnp.asarray, t) for t in state["best"]]
        best_loss = np.asarray(state["best_loss"], float)
        opt_state = jax.tree.map(jnp.asarray, state["opt_state"])
        history = np.asarray(state["history"])
    else:
        # The scales from the aux of the program the steps run (the objectives do not depend
        # on them): training compiles one closed loop, not a second for the objectives alone.
        (_, (rtf0, safe0, _, _)), _ = sim.value_and_grad(theta0, P, cfg.weights[0], jnp.ones(2))
        scales = np.array([float(jnp.mean(rtf0)), float(jnp.mean(safe0))])
        done, thetas, opt_state, history = 0, [theta0] * W, opt.init(theta0), target["history"]
        best, best_loss = [theta0] * W, np.full(W, np.inf)
    bar = tqdm(total=W * S, initial=done, disable=not progress, desc="policy", unit="step")
    try:
        while done < W * S and (stop_after is None or done < stop_after):
            i, s = divmod(done, S)
            if s == 0:
                opt_state = opt.init(thetas[i])
            lam = cfg.weights[i]
            (loss, (rtf, safe, goal, gated)), grads = sim.value_and_grad(
                thetas[i], P, lam, jnp.asarray(scales)
            )
            if float(loss) < best_loss[i]:
                best[i], best_loss[i] = thetas[i], float(loss)
            updates, opt_state = opt.update(grads, opt_state, thetas[i])
            thetas[i] = optax.apply_updates(thetas[i], updates)
            history = np.array(history)
            means = [float(jnp.mean(a)) for a in (rtf, safe, goal)]
            history[done] = [i, s, float(loss), *means, float(jnp.sum(gated))]
            done += 1
            arrays = {
                "thetas": thetas,
                "best": best,
                "best_loss": best_loss,
                "opt_state": opt_state,
                "history": history,
            }
            ck.save(done, arrays, {"digest": cfg.digest(), "done": done, "scales": scales.tolist()})
            bar.update(1)
            bar.set_postfix(weight=cfg.weights[i], loss=f"{float(loss):.4f}")
    finally:
        bar.close()
        ck.close()
    record = {
        "done": done,
        "total": W * S,
        "scales": scales.tolist(),
        "history": history[:done],
        "best_loss": best_loss.tolist(),
    }
    if done == W * S:
        for i, w in enumerate(cfg.weights):
            meta = {"weight": w, "config": cfg.source, "training_loss": best_loss[i]}
            save_policy(out / "policies" / f"w{i}", sim.spec, best[i], meta)
        write_history(out, history)
        plot_loss(out / "loss.png", history, cfg.weights)
    return record


def write_history(out: Path, history: np.ndarray) -> None:
    np.savetxt(
        out / "history.csv", history, delimiter=",", header=",".join(HISTORY), comments="", fmt="%.10g"
    )


def plot_loss(path: Path, history: np.ndarray, weights) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(5, 3.5))
    for i, w in enumerate(weights):
        rows = history[history[:, 0] == i]
        ax.plot(rows[:, 1], rows[:, 2], label=f"λ = {w:g}")
    ax.set_xlabel("step")
    ax.set_ylabel("relaxed loss (training set)")
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


# ---------------------------------------------------------------------------- saved policies


def save_policy(path: Path, spec: PolicySpec, theta, meta: dict) -> None:
    """A policy as an orbax checkpoint of θ plus policy.json (what it is and how it was made)."""
    import orbax.checkpoint as ocp

    path = Path(path).absolute()
    path.mkdir(parents=True, exist_ok=True)
    with ocp.StandardCheckpointer() as ckpt:
        ckpt.save(path / "theta", jax.tree.map(np.asarray, theta), force=True)
    info = {"spec": spec_json(spec), **meta}
    (path / "policy.json").write_text(json.dumps(info, indent=2) + "\n")


def spec_json(spec: PolicySpec) -> dict:
    d = dataclasses.asdict(spec)
    d["hidden"] = list(spec.hidden)
    return d


def load_policy(path: Path, robot: RobotConfig) -> tuple[PolicySpec, dict, dict]:
    """(spec, θ, metadata) of a policy written by :func:`save_policy`."""
    import orbax.checkpoint as ocp

    path = Path(path).absolute()
    info_path = path / "policy.json"
    if not info_path.exists():
        raise ConfigError(f"{path}: not a saved policy (no policy.json)")
    info = json.loads(info_path.read_text())
    s = info["spec"]
    spec = PolicySpec(
        s["kind"], int(s["n_min"]), int(s["n_max"]), float(s["step_length"]), tuple(s["hidden"]),
        Relaxation(**s["relaxation"]),
    )  # fmt: skip
    if (spec.n_min, spec.n_max) != (robot.horizon_min, robot.horizon_max):
        raise ConfigError(
            f"{info_path}: horizons [{spec.n_min}, {spec.n_max}] differ from the robot file's "
            f"[{robot.horizon_min}, {robot.horizon_max}]"
        )
    target = jax.tree.map(np.asarray, init(spec, robot, 0))
    with ocp.StandardCheckpointer() as ckpt:
        theta = ckpt.restore(path / "theta", target)
    return spec, jax.tree.map(jnp.asarray, theta), info
