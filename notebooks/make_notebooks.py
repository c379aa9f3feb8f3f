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
