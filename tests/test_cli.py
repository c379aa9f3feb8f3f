"""The command-line entry points write the documented files."""

from __future__ import annotations

import csv
import json
import subprocess
import sys

import numpy as np
import pytest

from vhmpc_jax.config import CONFIG_DIR, load_scenario
from vhmpc_jax.obstacles import nearest_distance

SUMMARY_KEYS = {
    "reached_goal",
    "collided",
    "timed_out",
    "time_to_goal_s",
    "num_solves",
    "solves_per_s",
    "rms_curvature",
    "min_clearance_m",
    "path_length_m",
    "real_time_fun",
    "safe_fun",
    "horizons",
}


def _trajectory(path):
    """(positions (S, 2), horizons (S,)) of a run's trajectory.csv, its solved steps."""
    with open(path) as f:
        rows = [r for r in csv.DictReader(f) if r["horizon"]]
    return np.array([[float(r["x"]), float(r["y"])] for r in rows]), np.array(
        [int(r["horizon"]) for r in rows]
    )


def _simulate(tmp_path, *args):
    out = tmp_path / "run"
    proc = subprocess.run(
        [sys.executable, "-m", "vhmpc_jax.simulate", *args, "--out", str(out)],
        capture_output=True,
        text=True,
        timeout=300,
    )
    return proc, out


def test_simulate_writes_summary_trajectory_and_plot(tmp_path):
    proc, out = _simulate(
        tmp_path,
        "--scenario",
        str(CONFIG_DIR / "scenarios" / "paper_train.toml"),
        "--solver",
        "ipopt",
        "--horizon",
        "var",
        "--threshold",
        "1.2",
        "--large-horizon",
        "12",
    )
    assert proc.returncode == 0, proc.stderr
    summary = json.loads((out / "summary.json").read_text())
    assert SUMMARY_KEYS <= set(summary)
    assert summary["reached_goal"] is True and set(summary["horizons"]) == {2, 12}
    with open(out / "trajectory.csv") as fh:
        rows = list(csv.DictReader(fh))
    assert list(rows[0]) == ["t", "x", "y", "theta", "v", "omega", "horizon", "solve_ms", "status"]
    assert len(rows) == summary["num_solves"] + 1 and rows[-1]["status"] == "end"
    assert {r["status"] for r in rows[:-1]} <= {"solved", "cold_restart", "fallback", "stall_restart"}
    assert (out / "run.png").stat().st_size > 10_000


def test_simulate_cbf_fixed_horizon(tmp_path):
    proc, out = _simulate(
        tmp_path,
        "--scenario",
        str(CONFIG_DIR / "scenarios" / "paper_eval.toml"),
        "--horizon",
        "10",
        "--cbf",
        "--mode",
        "fixed",
    )
    assert proc.returncode == 0, proc.stderr
    summary = json.loads((out / "summary.json").read_text())
    assert summary["cbf"] is True and summary["horizons"] == [10] * summary["num_solves"]


@pytest.mark.parametrize(
    "args, message",
    [
        (["--horizon", "25"], "--horizon: expected 'var' or an integer in [2, 20]"),
        (["--horizon", "abc"], "expected an integer horizon or 'var'"),
        (["--large-horizon", "40"], "--large-horizon: expected an integer in [2, 20]"),
        (["--threshold", "-1"], "--threshold: expected a non-negative distance"),
        (["--robot", "/nonexistent/robot.toml"], "/nonexistent/robot.toml: file not found"),
    ],
)
def test_simulate_rejects_bad_flags(tmp_path, args, message):
    proc, out = _simulate(tmp_path, "--scenario", str(CONFIG_DIR / "scenarios" / "paper_train.toml"), *args)
    assert proc.returncode == 2
    assert message in proc.stderr and "Traceback" not in proc.stderr
    assert not out.exists()


def test_reproduce_paper_writes_the_report(tmp_path):
    # Small: one start, fixed plant mode for Table 1 (the full run is `make reproduce`).
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "experiments.reproduce_paper",
            "--out",
            str(tmp_path),
            "--starts",
            "1",
            "--table-mode",
            "fixed",
        ],
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert proc.returncode == 0, proc.stderr
    report = (tmp_path / "REPORT.md").read_text()
    for heading in ("Fig. 1", "Fig. 4–5", "Table 1", "Fig. 10", "differs from the paper"):
        assert heading in report
    for fig in (
        "fig1/fig1.png",
        "fig4_5/fig4.png",
        "fig4_5/fig5.png",
        "table1/fig6.png",
        "table1/fig7.png",
        "fig10/fig10.png",
        "table1/table1.csv",
        "fig1/fig1.json",
    ):
        assert (tmp_path / fig).stat().st_size > 0, fig
    table = json.loads((tmp_path / "table1" / "table1.json").read_text())["table"]
    assert set(table) == {"N = 2", "N = 10", "N = 10 (barrier)", "N = 20", "N vary"}
    assert all(row["reached_goal"] == 1 and row["collided"] == 0 for row in table.values())


def test_simulate_with_the_jax_solver_writes_the_same_files(tmp_path):
    scenario = str(CONFIG_DIR / "scenarios" / "paper_train.toml")
    proc, out = _simulate(tmp_path, "--scenario", scenario, "--solver", "jax", "--horizon", "var")
    assert proc.returncode == 0, proc.stderr
    jax_summary = json.loads((out / "summary.json").read_text())
    assert SUMMARY_KEYS <= set(jax_summary) and jax_summary["solver"] == "jax"
    assert (out / "run.png").exists() and (out / "trajectory.csv").exists()
    ref_proc, ref_out = _simulate(
        tmp_path / "ref", "--scenario", scenario, "--solver", "ipopt", "--horizon", "var"
    )
    assert ref_proc.returncode == 0
    ref = json.loads((ref_out / "summary.json").read_text())
    assert jax_summary["num_solves"] == ref["num_solves"]
    # The same horizons, but where Algorithm 1's test "approaching" is a tie: at the
    # robot's closest point to the box its distance changes by ~1e-8 m between two steps,
    # below the two solvers' agreement (their paths differ by ~1e-7 m), so either side of
    # it is right. A tie is a step whose distance change in IPOPT's trajectory.csv is
    # under 1e-5 m (the file keeps 6 decimals); the paths agree to 1e-5 m throughout.
    paths = [_trajectory(o / "trajectory.csv") for o in (out, ref_out)]
    (xy, n), (xy_ref, n_ref) = paths
    assert xy.shape == xy_ref.shape and np.abs(xy - xy_ref).max() <= 1e-5
    d = nearest_distance(load_scenario(scenario).obstacles, xy_ref)
    tie = np.concatenate([[False], np.abs(np.diff(d)) <= 1e-5])
    assert np.array_equal(n[~tie], n_ref[~tie]) and tie.sum() <= 2, (np.nonzero(n != n_ref)[0], tie.sum())
    assert jax_summary["horizons"] == n.tolist() and ref["horizons"] == n_ref.tolist()
    assert jax_summary["safe_fun"] == pytest.approx(ref["safe_fun"], rel=0.01)
    bad, _ = _simulate(tmp_path / "bad", "--scenario", scenario, "--solver", "jax", "--horizon", "99")
    assert bad.returncode == 2 and "--horizon" in bad.stderr
