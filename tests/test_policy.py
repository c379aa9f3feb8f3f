"""Gradient-trained horizon policies: the relaxed horizon, its derivatives, training, saved policies.

The episodes are short (a 2.4 m run, 6 s) so that the compilations, not the runs, set the
time; one Simulator per relaxation serves several tests (module fixtures).
"""

from __future__ import annotations

import dataclasses
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from vhmpc_jax.config import ConfigError
from vhmpc_jax.loop import batched
from vhmpc_jax.policy.evaluate import PolicyHorizon, classify
from vhmpc_jax.policy.policies import Relaxation, hard
from vhmpc_jax.policy.train import (
    Simulator,
    load_policy,
    load_policy_config,
    params_of,
    relaxed_objectives,
    save_policy,
    train,
)

# One xdist worker runs this module and notebooks/04_policy.ipynb (the same shapes): the
# module fixtures' Simulators compile once, and the notebook's closed loops are cached.
pytestmark = pytest.mark.xdist_group("policy")

ROOT = Path(__file__).resolve().parent.parent
CONFIGS = ROOT / "configs"


def _write_config(d: Path, kind: str = "mlp", steps: int = 3, weights=(0.5,)) -> Path:
    """A small policy experiment: 2 training and 2 held-out fields of one obstacle."""
    d.mkdir(parents=True, exist_ok=True)
    (d / "base.toml").write_text(
        'name = "small"\nstart = [0.0, 0.0, 0.0]\ngoal = [2.4, 0.6, 0.0]\ntime_limit = 6.0\n'
        '[[obstacles]]\ntype = "circle"\ncenter = [1.2, 0.3]\nradius = 0.2\n'
    )
    for name, seed in (("train", 5), ("heldout", 6)):
        (d / f"{name}.toml").write_text(
            f'name = "small-{name}"\nscenario = "base.toml"\n[random_obstacles]\nfields = 2\ncount = 1\n'
            f'seed = {seed}\nx = [0.9, 1.5]\ny = [-0.2, 0.9]\nsize = [0.3, 0.5]\nkinds = ["box", "circle"]\n'
            "clearance = 0.5\nkeep_base = false\n"
        )
    robot = (CONFIGS / "robot" / "paper_sim.toml").as_posix()
    (d / "policy.toml").write_text(
        f'robot = "{robot}"\ntrain_set = "train.toml"\nheldout_set = "heldout.toml"\n'
        "seed = 0\n"
        f'[policy]\nkind = "{kind}"\nhidden = [8]\n[relax]\ntemperature = 0.3\n'
        f"[train]\nsteps = {steps}\nlearning_rate = 0.05\nweights = {list(weights)}\n"
        "[eval]\nipopt_sample = 1\n"
    )
    return d / "policy.toml"


@pytest.fixture(scope="module")
def small(tmp_path_factory):
    return load_policy_config(_write_config(tmp_path_factory.mktemp("policy")))


@pytest.fixture(scope="module")
def mlp_sim(small):
    return Simulator(small)


def _loss(sim: Simulator, theta, P, scales, weight: float = 0.5) -> float:
    """The relaxed loss from the program training runs (value and gradient): one
    compilation serves the gradients, the differences and the saved iterate's check."""
    return float(sim.value_and_grad(theta, P, weight, scales)[0][0])


def test_relaxed_rule_tends_to_algorithm1_as_the_temperature_falls(small, mlp_sim):
    # The relaxed Algorithm 1 at the robot file's parameters against the hard loop
    # (Algorithm 1 itself, no policy). Tolerance: at τ = 1e-3 the trigger's sigmoids are
    # 1e-4 m wide and the stage masks differ from 0/1 by e^-500, so the runs must agree
    # to the solver's precision; 1e-6 relative leaves room for its last digits.
    cfg = dataclasses.replace(small, kind="rule")
    P = params_of(cfg, cfg.train)
    st = batched.static_for(cfg.robot, 6.0, "fixed")
    tr = jax.jit(batched.batched_episodes(cfg.robot, st))(P)

    def hard_objectives(trace):  # (rtf, safe, goal) of hard episodes
        return np.array(jax.vmap(lambda t, p: relaxed_objectives(cfg.robot, t, p, 0.0))(trace, P))

    ref = hard_objectives(tr)
    assert np.asarray(tr.reached_goal).all()
    sim = Simulator(cfg, Relaxation(temperature=1e-3))
    got = np.array(sim.objectives(sim.initial(), P)[:3])
    error, tol = np.max(np.abs(got - ref) / np.abs(ref)), 1e-6
    assert error <= tol, error
    # The hard policy is Algorithm 1: on the hard loop's states it picks the loop's
    # horizons, step for step. (That the batched loop's hook runs a hard policy as
    # PolicyHorizon does is the training test's check, on the MLP.)
    for j in range(len(cfg.train)):
        fn = PolicyHorizon(sim.spec, sim.initial(), jax.tree.map(lambda v, j=j: v[j], P))
        m = np.asarray(tr.active[j])
        assert [fn(x) for x in np.asarray(tr.x[j])[m]] == np.asarray(tr.horizon[j])[m].tolist(), j
    # The relaxation is not a no-op: at the experiment's τ = 0.3 the relaxed loop (the MLP
    # policy's, from the program training runs, which the module compiles anyway; the
    # temperature is static, so a second relaxed rule loop would be a compilation of its
    # own) is far from the hard loop of the same policy: a hundred times the tolerance.
    th = mlp_sim.initial()
    (_, aux), _ = mlp_sim.value_and_grad(th, P, 0.5, jnp.ones(2))
    hard_ref = hard_objectives(mlp_sim.hard(P, th))
    relaxed_error = np.max(np.abs(np.array(aux[:3]) - hard_ref) / np.abs(hard_ref))
    assert relaxed_error > 100 * tol, (relaxed_error, error)


def test_gradient_agrees_with_finite_differences(small, mlp_sim):
    # Directional derivatives along 2 seeded random directions of the MLP's parameters,
    # against central differences of the same relaxed loss (h = 1e-4; the differences
    # agree to 3 digits for h from 1e-3 to 1e-5). The one-step derivative is exact at a
    # solution; the solves end within |Δu| ~ 1e-2 of one, which costs ~1e-3 relative:
    # tolerance 5e-3.
    P = params_of(small, small.train)
    th = mlp_sim.initial()
    scales = jnp.asarray([-300.0, 20.0])
    (_, aux), g = mlp_sim.value_and_grad(th, P, 0.5, scales)
    assert int(jnp.sum(aux[3])) < int(
        jnp.sum(mlp_sim.hard(P, th).active)
    )  # most solves keep their derivative
    rng = np.random.default_rng(7)
    h = 1e-4
    for _ in range(2):
        d = jax.tree.map(lambda a: jnp.asarray(rng.normal(size=np.shape(a))), th)
        ad = sum(float(jnp.vdot(a, b)) for a, b in zip(jax.tree.leaves(g), jax.tree.leaves(d), strict=True))
        plus = jax.tree.map(lambda a, b: a + h * b, th, d)
        minus = jax.tree.map(lambda a, b: a - h * b, th, d)
        fd = (_loss(mlp_sim, plus, P, scales) - _loss(mlp_sim, minus, P, scales)) / (2 * h)
        assert abs(fd - ad) <= 5e-3 * abs(ad) + 1e-8, (fd, ad)
        assert abs(ad) > 1e-6


def test_short_training_lowers_the_objective_and_saved_policies_restore(small, mlp_sim, tmp_path):
    P = params_of(small, small.train)
    rec = train(small, tmp_path / "run", resume=False, progress=False, sim=mlp_sim)
    assert rec["done"] == rec["total"] == 3
    spec, theta, info = load_policy(tmp_path / "run" / "policies" / "w0", small.robot)
    assert spec == mlp_sim.spec and info["weight"] == 0.5
    scales = jnp.asarray(rec["scales"])
    before, after = _loss(mlp_sim, mlp_sim.initial(), P, scales), _loss(mlp_sim, theta, P, scales)
    assert after < before, (before, after)
    # the best iterate is what was saved: the program training ran gives its recorded loss
    assert after == info["training_loss"]
    assert (tmp_path / "run" / "loss.png").stat().st_size > 0
    # save → restore → the same hard horizons, step for step
    save_policy(tmp_path / "copy", spec, theta, {"weight": 0.5})
    _, theta2, _ = load_policy(tmp_path / "copy", small.robot)
    a, b = mlp_sim.hard(P, theta), mlp_sim.hard(P, theta2)
    assert np.array_equal(np.asarray(a.horizon), np.asarray(b.horizon))
    assert len(np.unique(np.asarray(a.horizon)[np.asarray(a.active)])) >= 1
    # the reference loop's horizon_fn gives the JAX policy's horizons on the JAX states
    p0 = jax.tree.map(lambda v: v[0], P)
    fn = PolicyHorizon(spec, theta, p0)
    m = np.asarray(a.active[0])
    got = [fn(x) for x in np.asarray(a.x[0])[m]]
    assert got == np.asarray(a.horizon[0])[m].tolist()
    # a run directory is not overwritten without --resume, nor resumed under another config
    listing = sorted(p.relative_to(tmp_path) for p in (tmp_path / "run").rglob("*"))
    with pytest.raises(ConfigError, match="already holds a run"):
        train(small, tmp_path / "run", resume=False, progress=False)
    with pytest.raises(ConfigError, match="another configuration"):
        train(dataclasses.replace(small, learning_rate=0.5), tmp_path / "run", resume=True, progress=False)
    assert sorted(p.relative_to(tmp_path) for p in (tmp_path / "run").rglob("*")) == listing


@pytest.mark.slow  # three training subprocesses, each compiling: ~2 min of the default suite's 15
def test_training_killed_and_resumed_ends_as_an_uninterrupted_run(tmp_path):
    cfg_path = _write_config(tmp_path / "cfg", steps=2, weights=(0.3, 0.7))
    env = dict(os.environ)  # with the session's compilation cache (conftest.py)
    base = [sys.executable, "-m", "vhmpc_jax.policy", "train", "--config", str(cfg_path), "--no-progress"]
    full = subprocess.run([*base, "--out", str(tmp_path / "full")], env=env, capture_output=True, text=True,
                          timeout=900)  # fmt: skip
    assert full.returncode == 0, full.stderr
    proc = subprocess.Popen([*base, "--out", str(tmp_path / "cut")], env=env, stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL)  # fmt: skip
    ck = tmp_path / "cut" / "checkpoints"
    deadline = time.monotonic() + 900
    while time.monotonic() < deadline and not (ck.exists() and any(p.name.isdigit() for p in ck.iterdir())):
        time.sleep(0.05)
    proc.send_signal(signal.SIGKILL)
    proc.wait(timeout=30)
    steps_done = max(int(p.name) for p in ck.iterdir() if p.name.isdigit())
    assert 1 <= steps_done < 4  # killed mid-run
    again = subprocess.run([*base, "--out", str(tmp_path / "cut")], env=env, capture_output=True, text=True,
                           timeout=900)  # fmt: skip
    assert again.returncode == 2 and "--resume" in again.stderr
    resume = [*base, "--out", str(tmp_path / "cut"), "--resume"]
    resumed = subprocess.run(resume, env=env, capture_output=True, text=True, timeout=900)
    assert resumed.returncode == 0, resumed.stderr
    assert (tmp_path / "full" / "history.csv").read_text() == (tmp_path / "cut" / "history.csv").read_text()
    cfg = load_policy_config(cfg_path)
    for w in ("w0", "w1"):
        a = load_policy(tmp_path / "full" / "policies" / w, cfg.robot)[1]
        b = load_policy(tmp_path / "cut" / "policies" / w, cfg.robot)[1]
        assert all(np.array_equal(x, y) for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b), strict=True))


def test_bad_policy_configs_name_the_file_and_key(tmp_path):
    path = _write_config(tmp_path)
    text = path.read_text()
    for old, new, match in (
        ('kind = "mlp"', 'kind = "tree"', "kind"),
        ("temperature = 0.3", "temperature = -1", "temperature"),
        ("weights = [0.5]", "weights = [1.5]", "weights"),
        ("hidden = [8]", "hidden = [0]", "hidden"),
    ):
        path.write_text(text.replace(old, new))
        with pytest.raises(ConfigError, match=rf"policy.toml.*{match}"):
            load_policy_config(path)


def test_front_classification():
    front = np.array([[1.0, 3.0], [2.0, 2.0], [3.0, 1.0]])
    assert classify(np.array([1.5, 1.5]), front) == "better"
    assert classify(np.array([2.5, 2.5]), front) == "worse"
    assert classify(np.array([2.0, 2.0]), front) == "equal"
    assert classify(np.array([0.5, 3.5]), front) == "equal"


def test_hard_policy_is_the_hard_rule():
    from vhmpc_jax.policy.policies import spec_for

    spec = spec_for(load_policy_config(CONFIGS / "policy" / "demo.toml").robot, "rule")
    assert hard(spec).relaxation.temperature == 0.0 and spec.relaxation.temperature > 0.0
    json.dumps(dataclasses.asdict(spec))  # the spec is what policy.json stores
