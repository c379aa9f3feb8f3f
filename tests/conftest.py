from __future__ import annotations

from pathlib import Path

import pytest

from vhmpc_jax.config import load_robot, load_scenario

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
