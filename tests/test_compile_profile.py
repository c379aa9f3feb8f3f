"""experiments.compile_profile: the per-test compile report sums what each process wrote."""

from __future__ import annotations

import json

import pytest

from experiments import compile_profile as cp


def test_report_sums_the_processes_and_lists_the_slowest_first(tmp_path):
    (tmp_path / "gw0_1.json").write_text(
        json.dumps(
            {"t::a": {"wall": 3.0, cp.BACKEND: 2.0, cp.MISSES: 1.0}, "t::b": {"wall": 9.0, cp.HITS: 2.0}}
        )
    )
    (tmp_path / "gw1_2.json").write_text(json.dumps({"t::c": {"wall": 5.0, cp.BACKEND: 4.5, cp.TRACE: 0.5}}))
    lines = cp.report(tmp_path, top=2).splitlines()
    assert lines[0].startswith(
        "3 tests in 2 processes: 17.0 s of test time, XLA compile 6.5 s, tracing 0.5 s"
    )
    assert "cache hits 2, misses 1" in lines[0]
    assert [ln.split()[-1] for ln in lines[2:]] == ["t::b", "t::c"]  # the two slowest, slowest first
    assert lines[3].split()[5] == "gw1"


def test_report_of_an_empty_directory_says_how_to_make_one(tmp_path):
    with pytest.raises(SystemExit, match="-p experiments.compile_profile"):
        cp.report(tmp_path, top=5)
