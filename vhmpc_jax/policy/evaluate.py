"""Evaluating trained policies on the held-out scenarios, against the rule's NSGA-II front.

Notation
--------
F      : (realTimeFun, safeFun) on the held-out set, the tuner's definitions (mean over
         episodes; a failed episode scores the failure score on both, as in the tuner)
front  : the two-parameter rule's NSGA-II front, searched on the training set by the tuner
         (``tune`` in the policy config), then re-scored on the held-out set

A policy point is *better* when it dominates a front point and no front point dominates
it, *worse* when a front point dominates it, else *equal* (on the front's own level).
The policies run hard at evaluation: the trigger's steps and round(ν) stages, the same
closed loop as the tuner's. A sample of held-out episodes is re-run with the IPOPT
reference under the same policy (:class:`PolicyHorizon`).
"""

from __future__ import annotations

import csv
import dataclasses
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from vhmpc_jax.config import ConfigError
from vhmpc_jax.loop import batched
from vhmpc_jax.policy.policies import PolicySpec, hard
from vhmpc_jax.policy.train import PolicyConfig, Simulator, capacity, load_policy, params_of
from vhmpc_jax.tune.evaluate import aggregate


class PolicyHorizon:
    """A hard policy as the reference loop's ``horizon_fn`` (keeps the previous distances)."""

    def __init__(self, spec: PolicySpec, theta, p: batched.EpisodeParams):
        spec = hard(spec)
        sizes = batched.obstacle_sizes(jnp, p.codes, p.params)

        def fn(th, x, prev):
            d = batched._distances(p, x)
            inp = batched.HorizonInputs(d, prev, sizes, batched._headings(p, x), p.valid)
            return jnp.clip(spec(th, inp), spec.n_min, spec.n_max), d

        self.fn, self.theta = jax.jit(fn), theta
        self.prev = jnp.full(p.codes.shape, -jnp.inf)

    def __call__(self, x) -> int:
        nu, self.prev = self.fn(self.theta, jnp.asarray(x, float), self.prev)
        return int(np.rint(float(nu)))


def policy_dirs(out: Path) -> list[Path]:
    dirs = sorted((Path(out) / "policies").glob("w*"), key=lambda p: int(p.name[1:]))
    if not dirs:
        raise ConfigError(f"{out}: no trained policies (policies/w*/); run 'train' first")
    return dirs


def summaries_of(cfg: PolicyConfig, trace, scenarios) -> list[dict]:
    return [batched.to_episode(trace, j, s, cfg.robot, None, False).summary for j, s in enumerate(scenarios)]


def heldout_scores(cfg: PolicyConfig, sim: Simulator, theta) -> tuple[np.ndarray, dict, list[dict]]:
    """F (2,), metric columns and per-episode summaries of one policy on the held-out set."""
    trace = jax.tree.map(np.asarray, sim.hard(params_of(cfg, cfg.heldout), theta))
    eps = summaries_of(cfg, trace, cfg.heldout)
    F, cols = aggregate([eps], cfg.robot, "mean")
    return F[0], {k: float(v[0]) for k, v in cols.items()}, eps


def rule_scores(cfg: PolicyConfig, X: np.ndarray) -> tuple[np.ndarray, dict]:
    """F (len(X), 2) of Algorithm 1 with each (threshold, large horizon) on the held-out set."""
    from vhmpc_jax.tune.config import TuneConfig
    from vhmpc_jax.tune.evaluate import JaxEvaluator

    tcfg = TuneConfig(cfg.source, cfg.robot, cfg.heldout, "mean")
    return JaxEvaluator(tcfg, len(X))(X)


def rule_front(cfg: PolicyConfig, out: Path, progress: bool) -> np.ndarray:
    """The rule's NSGA-II front (x of rank 1) from the tuner config ``cfg.tune`` (run in out/rule_nsga2)."""
    from vhmpc_jax.tune.report import front
    from vhmpc_jax.tune.search import run_search

    tcfg = rule_tune_config(cfg)
    run_dir = Path(out) / "rule_nsga2"
    st = run_search(tcfg, run_dir, resume=run_dir.exists(), progress=progress)
    X, _ = front(st)
    return X


def rule_tune_config(cfg: PolicyConfig):
    """The tuner configuration of the rule's NSGA-II run, checked against the policy's."""
    from vhmpc_jax.tune.config import load_tune_config

    if cfg.tune is None:
        raise ConfigError(f"{cfg.source}: key 'tune' (the rule's NSGA-II run) is needed for 'eval'")
    tcfg = load_tune_config(cfg.tune)
    bare = lambda items: [dataclasses.replace(x, source="") for x in items]  # noqa: E731
    if bare(tcfg.scenarios) != bare(cfg.train) or bare([tcfg.robot]) != bare([cfg.robot]):
        raise ConfigError(f"{cfg.tune}: expected the robot and training set of {cfg.source}")
    return tcfg


def classify(f: np.ndarray, front_F: np.ndarray) -> str:
    dominates = lambda a, b: bool(np.all(a <= b) and np.any(a < b))  # noqa: E731
    if any(dominates(g, f) for g in front_F):
        return "worse"
    if any(dominates(f, g) for g in front_F):
        return "better"
    return "equal"


def ipopt_check(cfg: PolicyConfig, spec: PolicySpec, theta, eps_jax: list[dict], count: int) -> list[dict]:
    """The first ``count`` held-out episodes re-run with IPOPT under the same policy."""
    from vhmpc_jax.loop.reference import ControllerSpec, run_episode

    rows = []
    for j, s in enumerate(cfg.heldout[:count]):
        p = jax.tree.map(jnp.asarray, batched.episode_params(s, cfg.robot, None, False, capacity(cfg)))
        ep = run_episode(s, cfg.robot, ControllerSpec(None), horizon_fn=PolicyHorizon(spec, theta, p))
        ref, jx = ep.summary, eps_jax[j]
        rows.append(
            {
                "scenario": s.name,
                "reached_goal_ipopt": bool(ref["reached_goal"]),
                "reached_goal_jax": bool(jx["reached_goal"]),
                "real_time_fun_ipopt": ref["real_time_fun"],
                "real_time_fun_jax": jx["real_time_fun"],
                "safe_fun_ipopt": ref["safe_fun"],
                "safe_fun_jax": jx["safe_fun"],
                "time_to_goal_ipopt": ref["time_to_goal_s"],
                "time_to_goal_jax": jx["time_to_goal_s"],
                "mean_horizon_ipopt": float(np.mean(ref["horizons"])),
                "mean_horizon_jax": float(np.mean(jx["horizons"])),
            }
        )
    return rows


def evaluate(cfg: PolicyConfig, out: Path, progress: bool = True) -> dict:
    """Score every trained policy and the rule's front on the held-out set; write the files."""
    out = Path(out)
    dirs = policy_dirs(out)
    rule_tune_config(cfg)  # before anything runs
    sim = Simulator(cfg)
    rows, checks = [], []
    for d in dirs:
        spec, theta, info = load_policy(d, cfg.robot)
        if spec != sim.spec:
            raise ConfigError(f"{d}: a {spec.kind} policy, but {cfg.source} describes {sim.spec.kind}")
        F, cols, eps = heldout_scores(cfg, sim, theta)
        rows.append(
            {"policy": d.name, "weight": info["weight"], "real_time_fun": F[0], "safe_fun": F[1], **cols}
        )
        for r in ipopt_check(cfg, spec, theta, eps, cfg.ipopt_sample):
            checks.append({"policy": d.name, **r})
    X = rule_front(cfg, out, progress)
    paper = np.array([[cfg.robot.horizon_rule.threshold, cfg.robot.horizon_rule.large_horizon]], float)
    F_rule, cols_rule = rule_scores(cfg, np.concatenate([X, paper]))
    front_F = F_rule[:-1]
    for r in rows:
        r["versus_rule_front"] = classify(np.array([r["real_time_fun"], r["safe_fun"]]), front_F)
    rule_rows = []
    for i, (x, f) in enumerate(zip(np.concatenate([X, paper]), F_rule, strict=True)):
        rule_rows.append(
            {
                "threshold_m": float(x[0]),
                "large_horizon": int(round(x[1])),
                "real_time_fun": f[0],
                "safe_fun": f[1],
                "failed_episodes": int(cols_rule["failed_episodes"][i]),
                "paper_choice": i == len(X),
            }
        )
    _write_csv(out / "policies.csv", rows)
    _write_csv(out / "rule_front.csv", rule_rows)
    if checks:
        _write_csv(out / "ipopt_check.csv", checks)
    plot_fronts(out / "fronts.png", rows, rule_rows)
    result = {"policies": rows, "rule": rule_rows, "ipopt_check": checks}
    (out / "EVAL.md").write_text(report(cfg, result))
    return result


def _write_csv(path: Path, rows: list[dict]) -> None:
    tmp = path.with_suffix(".tmp")
    with open(tmp, "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    tmp.replace(path)


def plot_fronts(path: Path, rows: list[dict], rule_rows: list[dict]) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(5.5, 4))
    front = [r for r in rule_rows if not r["paper_choice"]]
    front.sort(key=lambda r: r["real_time_fun"])
    ax.plot([r["real_time_fun"] for r in front], [r["safe_fun"] for r in front], "o-", ms=4,
            label="Algorithm 1, NSGA-II front (train) on held-out")  # fmt: skip
    paper = [r for r in rule_rows if r["paper_choice"]][0]
    ax.plot(
        paper["real_time_fun"], paper["safe_fun"], "k*", ms=10, label="Algorithm 1, robot file's (0.9 m, 16)"
    )
    ax.plot([r["real_time_fun"] for r in rows], [r["safe_fun"] for r in rows], "s", color="tab:red",
            label="learned policy (λ sweep)")  # fmt: skip
    for r in rows:
        ax.annotate(f"λ={r['weight']:g}", (r["real_time_fun"], r["safe_fun"]), fontsize=7)
    ax.set_xlabel("realTimeFun (held-out mean)")
    ax.set_ylabel("safeFun (held-out mean)")
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def report(cfg: PolicyConfig, result: dict) -> str:
    lines = [
        "# Learned horizon policies on the held-out scenarios",
        "",
        f"Config: `{cfg.source}`; {len(cfg.train)} training and {len(cfg.heldout)} held-out episodes.",
        "",
        "| policy | λ | realTimeFun | safeFun | failed | vs the rule's front |",
        "|---|---|---|---|---|---|",
    ]
    for r in result["policies"]:
        lines.append(
            f"| {r['policy']} | {r['weight']:g} | {r['real_time_fun']:.2f} | {r['safe_fun']:.2f} | "
            f"{int(r['failed_episodes'])} | {r['versus_rule_front']} |"
        )
    lines += ["", "Algorithm 1 (NSGA-II front on the training set, scored on the held-out set):", ""]
    lines += ["| threshold (m) | large horizon | realTimeFun | safeFun | failed |", "|---|---|---|---|---|"]
    for r in result["rule"]:
        tag = " (robot file)" if r["paper_choice"] else ""
        lines.append(
            f"| {r['threshold_m']:.3f}{tag} | {r['large_horizon']} | {r['real_time_fun']:.2f} | "
            f"{r['safe_fun']:.2f} | {r['failed_episodes']} |"
        )
    if result["ipopt_check"]:
        lines += ["", "IPOPT re-runs under the same policy (ipopt_check.csv):", ""]
        lines += ["| policy | scenario | goal (IPOPT/JAX) | realTimeFun (IPOPT/JAX) | safeFun (IPOPT/JAX) |"]
        lines += ["|---|---|---|---|---|"]
        for c in result["ipopt_check"]:
            lines.append(
                f"| {c['policy']} | {c['scenario']} | {c['reached_goal_ipopt']}/{c['reached_goal_jax']} | "
                f"{c['real_time_fun_ipopt']:.2f}/{c['real_time_fun_jax']:.2f} | "
                f"{c['safe_fun_ipopt']:.2f}/{c['safe_fun_jax']:.2f} |"
            )
    return "\n".join(lines) + "\n"
