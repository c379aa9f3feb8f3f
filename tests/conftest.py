from __future__ import annotations

import os
import tempfile
from pathlib import Path

# One persistent JAX compilation cache for the session (before JAX is imported): the same
# program compiled by several tests, notebooks and subprocesses is compiled once.
os.environ.setdefault("JAX_COMPILATION_CACHE_DIR", tempfile.mkdtemp(prefix="vhmpc-jax-cache-"))

import pytest
from hypothesis import settings

from vhmpc_jax.config import load_robot, load_scenario

# On CI the drawn inputs are derandomized (the same examples every run, so a result
# never depends on the draw); locally hypothesis explores new ones each run.
settings.register_profile("ci", derandomize=True, print_blob=True)
if os.environ.get("CI"):
    settings.load_profile("ci")

ROOT = Path(__file__).resolve().parent.parent
SCENARIOS = ROOT / "configs" / "scenarios"
ROBOTS = ROOT / "configs" / "robot"


@pytest.fixture(scope="session")
def robot():
    return load_robot(ROBOTS / "paper_sim.toml")


@pytest.fixture(scope="session")
def real_robot():
    return load_robot(ROBOTS / "paper_real.toml")


@pytest.fixture(scope="session")
def train():
    return load_scenario(SCENARIOS / "paper_train.toml")


@pytest.fixture(scope="session")
def evaluation():
    return load_scenario(SCENARIOS / "paper_eval.toml")


@pytest.fixture(scope="session")
def real():
    return load_scenario(SCENARIOS / "paper_real.toml")
