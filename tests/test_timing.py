"""The solve-time model: fitting, reading, and rejecting bad files."""

from __future__ import annotations

import json

import numpy as np
import pytest

from vhmpc_jax.config import ConfigError
from vhmpc_jax.timing import fit, load_timing


def test_fit_recovers_a_line():
    n = np.arange(2, 21)
    model = fit(n, 1e-3 + 2e-4 * n)
    assert model.a == pytest.approx(1e-3) and model.b == pytest.approx(2e-4)
    assert model.solves_per_s([2, 2]) == pytest.approx(1 / (1e-3 + 4e-4))


def test_fit_never_makes_longer_horizons_cheaper():
    model = fit([2, 6], [2e-3, 1e-3])  # noise: the longer horizon measured faster
    assert model.b == 0.0 and model.a == pytest.approx(1.5e-3)


def test_shipped_model_is_positive_and_increasing():
    model = load_timing()
    t = model.solve_time(np.arange(2, 21))
    assert np.all(t > 0) and np.all(np.diff(t) > 0)


@pytest.mark.parametrize(
    "text, message",
    [("{", "not valid JSON"), ('{"a": 1}', "key 'b': expected a number"), ('{"a": -1, "b": 0}', "positive")],
)
def test_bad_model_files(tmp_path, text, message):
    path = tmp_path / "t.json"
    path.write_text(text)
    with pytest.raises(ConfigError, match=message):
        load_timing(path)


def test_calibrate_writes_a_model(tmp_path):
    from vhmpc_jax.calibrate import main

    out = tmp_path / "model.json"
    assert main(["--horizons", "2,6", "--out", str(out)]) == 0
    data = json.loads(out.read_text())
    assert data["horizons"] == [2, 6] and len(data["median_step_s"]) == 2
    assert load_timing(out).solve_time(2) > 0
