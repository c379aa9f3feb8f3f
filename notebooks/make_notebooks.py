"""Writes the notebooks of this folder (stored without outputs): ``python notebooks/make_notebooks.py``.

The notebooks are generated from this file so their code is reviewed as code; the test
suite executes each one with ``VHMPC_NOTEBOOK_SMALL=1`` (small sizes) so they never rot.
"""

from pathlib import Path

import nbformat as nbf

HERE = Path(__file__).resolve().parent

SMALL = """import os
SMALL = os.environ.get("VHMPC_NOTEBOOK_SMALL") == "1"  # the test suite runs every notebook small"""

NOTEBOOKS = {
    "01_quickstart.ipynb": [
        (
            "md",
            "# Quickstart: one closed loop, its plot and its metrics\n\nThe paper's variable-horizon MPC "
            "(IPOPT reference) on the evaluation scenario, then the same loop in the batched JAX simulator.",
        ),
        ("code", SMALL),
        (
            "code",
            """from vhmpc_jax.config import CONFIG_DIR, load_robot, load_scenario
from vhmpc_jax.loop.reference import ControllerSpec, run_episode

robot = load_robot()  # configs/robot/paper_sim.toml: the paper's simulation settings
scenario = load_scenario(CONFIG_DIR / "scenarios" / "paper_eval.toml")
episode = run_episode(scenario, robot, ControllerSpec(None))  # None: Algorithm 1 (N vary)
s = episode.summary
print({k: s[k] for k in ("reached_goal", "time_to_goal_s", "num_solves", "rms_curvature_en_route", "min_clearance_m", "safe_fun")})""",
        ),
        (
            "code",
            """import matplotlib.pyplot as plt
from vhmpc_jax.io.plots import draw_obstacles

fig, (ax, bx) = plt.subplots(1, 2, figsize=(11, 4.5))
draw_obstacles(ax, scenario.obstacles, robot.robot_radius)
ax.plot(episode.x[:, 0], episode.x[:, 1], label="N vary (IPOPT)")
ax.set_aspect("equal"); ax.legend()
bx.step(episode.t, episode.horizon, where="post"); bx.set_xlabel("t (s)"); bx.set_ylabel("horizon N")
plt.show()""",
        ),
        (
            "md",
            "The same closed loop in the batched JAX simulator (compiles once, ~10-20 s), compared with IPOPT's path:",
        ),
        (
            "code",
            """from vhmpc_jax.loop.batched import run_scenarios
from vhmpc_jax.metrics import hausdorff

(jax_episode,) = run_scenarios(robot, [(scenario, None, False)])
print("Hausdorff distance to the IPOPT path: %.4f m" % hausdorff(jax_episode.points, episode.points))
assert jax_episode.reached_goal""",
        ),
    ],
    "02_paper_figures.ipynb": [
        (
            "md",
            "# Reproducing the paper's figures\n\nFig. 4-5 (the evaluation scenario, five controllers) in the "
            "fixed plant mode. `python -m experiments.reproduce_paper` runs every figure and Table 1.",
        ),
        ("code", SMALL),
        (
            "code",
            """from pathlib import Path
from experiments import fig4_5
from experiments.common import metrics_table

out = Path("runs/notebook_fig4_5")
result = fig4_5.run(out)
print(metrics_table(result))""",
        ),
        (
            "code",
            """from IPython.display import Image, display
display(Image(filename=str(out / "fig4.png")))
display(Image(filename=str(out / "fig5.png")))""",
        ),
    ],
    "03_tuning.ipynb": [
        (
            "md",
            "# Tuning Algorithm 1 with NSGA-II\n\nA small search over the batched JAX simulator, its front, and "
            "the IPOPT validation of the selected solution. `configs/tune/paper.toml` is the paper's full size.",
        ),
        ("code", SMALL),
        (
            "code",
            """from pathlib import Path
import shutil
from vhmpc_jax.config import CONFIG_DIR
from vhmpc_jax.tune.config import load_tune_config
from vhmpc_jax.tune.report import write_outputs
from vhmpc_jax.tune.search import run_search

cfg = load_tune_config(CONFIG_DIR / "tune" / "demo.toml").with_overrides(
    population=4 if SMALL else 20, generations=1 if SMALL else 10
)
cfg = type(cfg)(**{**cfg.__dict__, "validate": 1})
out = Path("runs/notebook_tune")
shutil.rmtree(out, ignore_errors=True)  # a fresh search each time the notebook runs
state = run_search(cfg, out, resume=False, progress=False)
summary = write_outputs(cfg, state, out)
print(summary["selected"])""",
        ),
        (
            "code",
            """import csv
rows = list(csv.DictReader(open(out / "evaluations.csv")))
print(len(rows), "evaluations; the first:", {k: rows[0][k] for k in ("threshold_m", "large_horizon", "real_time_fun", "safe_fun")})
from IPython.display import Image, display
display(Image(filename=str(out / "pareto.png")))""",
        ),
    ],
    "04_policy.ipynb": [
        (
            "md",
            "# Gradient-trained horizon policies\n\nAlgorithm 1 made differentiable: relaxed stage masks "
            "(a temperature τ), one-step derivatives of every solve, and a small MLP that outputs the horizon, "
            "trained with optax through the closed loop (docs/policy.md). `python -m vhmpc_jax.policy train|eval` "
            "is the full experiment, with the comparison against the rule's NSGA-II front and IPOPT re-runs.",
        ),
        ("code", SMALL),
        (
            "code",
            """import numpy as np, matplotlib.pyplot as plt
from vhmpc_jax.solvers import jaxmpc

# The relaxed stage masks of a horizon ν = 7.3 at three temperatures; τ → 0 gives round(ν) = 7 stages.
fig, ax = plt.subplots(figsize=(5, 3))
for tau in (1.0, 0.3, 0.05):
    m, _ = jaxmpc.masks(7.3, 20, tau)
    ax.plot(np.arange(20), np.asarray(m), "o-", ms=3, label=f"τ = {tau}")
ax.set_xlabel("stage k"); ax.set_ylabel("mask m_k"); ax.legend(); plt.show()""",
        ),
        (
            "code",
            """import dataclasses, shutil
from pathlib import Path
from vhmpc_jax.config import CONFIG_DIR
from vhmpc_jax.policy.train import Simulator, load_policy, load_policy_config, params_of, train

cfg = load_policy_config(CONFIG_DIR / "policy" / "demo.toml")
if SMALL:  # two short episodes, two steps, an 8-unit MLP: the shapes of tests/test_policy.py,
    # so the test suite compiles these closed loops once for both
    short = lambda ss: tuple(dataclasses.replace(s, time_limit=6.0) for s in ss[:2])
    cfg = dataclasses.replace(cfg, train=short(cfg.train), heldout=short(cfg.heldout), steps=2, weights=(0.5,),
                              hidden=(8,))
else:
    cfg = dataclasses.replace(cfg, weights=(0.5,))
out = Path("runs/notebook_policy")
shutil.rmtree(out, ignore_errors=True)
sim = Simulator(cfg)
record = train(cfg, out, resume=False, progress=False, sim=sim)
h = record["history"]
plt.figure(figsize=(5, 3)); plt.plot(h[:, 1], h[:, 2], "o-"); plt.xlabel("step"); plt.ylabel("relaxed loss"); plt.show()""",
        ),
        (
            "code",
            """import jax
from vhmpc_jax.loop import batched
from vhmpc_jax.policy.train import relaxed_objectives

spec, theta, info = load_policy(out / "policies" / "w0", cfg.robot)
P = params_of(cfg, cfg.heldout)
learned = sim.hard(P, theta)  # hard horizons: the deployable policy
limit = max(s.time_limit for s in cfg.train + cfg.heldout)  # the learned policy's episodes' limit
rule = jax.jit(batched.batched_episodes(cfg.robot, batched.static_for(cfg.robot, limit, "fixed")))(P)
for name, tr in (("learned", learned), ("Algorithm 1", rule)):
    rtf, safe, goal = jax.vmap(lambda t, p: relaxed_objectives(cfg.robot, t, p, 0.0))(tr, P)
    print(f"{name:12s} realTimeFun {np.mean(rtf):8.2f}  safeFun {np.mean(safe):7.2f}  goal reached {np.asarray(tr.reached_goal).tolist()}")
m = np.asarray(learned.active[0])
plt.figure(figsize=(5, 3))
plt.step(np.asarray(learned.t[0])[m], np.asarray(learned.horizon[0])[m], where="post", label="learned")
m2 = np.asarray(rule.active[0])
plt.step(np.asarray(rule.t[0])[m2], np.asarray(rule.horizon[0])[m2], where="post", label="Algorithm 1")
plt.xlabel("t (s)"); plt.ylabel("horizon N"); plt.legend(); plt.show()""",
        ),
    ],
}


def main() -> None:
    for name, cells in NOTEBOOKS.items():
        nb = nbf.v4.new_notebook()
        nb.metadata["kernelspec"] = {"name": "python3", "display_name": "Python 3", "language": "python"}
        nb.cells = [
            nbf.v4.new_markdown_cell(src) if kind == "md" else nbf.v4.new_code_cell(src)
            for kind, src in cells
        ]
        nbf.write(nb, HERE / name)
        print("wrote", HERE / name)


if __name__ == "__main__":
    main()
