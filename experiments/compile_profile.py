"""Where the test suite's time goes: XLA compilations per test (a pytest plugin).

    .venv/bin/python -m pytest -p experiments.compile_profile -n auto --maxprocesses 4 \
        --dist loadgroup -o compile_profile_dir=runs/compile_profile
    .venv/bin/python -m experiments.compile_profile runs/compile_profile [--top 40]

Each test process (every xdist worker) records, per test, its wall time and what
``jax.monitoring`` reports: XLA backend compile seconds, tracing and lowering seconds,
and the persistent compilation cache's hits and misses, and writes them as one JSON file
per process. The report sums them and lists the slowest tests. Subprocesses (notebook
kernels, CLI runs, multi-process tests) are not seen: their compilations show only in
the test's wall time. This is how the tests that compile the same programs were found
and grouped (tests marked ``xdist_group``).
"""

from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path

import pytest

BACKEND = "/jax/core/compile/backend_compile_duration"
TRACE = "/jax/core/compile/jaxpr_trace_duration"
LOWER = "/jax/core/compile/jaxpr_to_mlir_module_duration"
HITS = "/jax/compilation_cache/cache_hits"
MISSES = "/jax/compilation_cache/cache_misses"

_current: dict = {"test": None}
_stats: dict[str, dict[str, float]] = {}


def _record(key: str, value: float) -> None:
    test = _current["test"]
    if test is not None:
        d = _stats.setdefault(test, {})
        d[key] = d.get(key, 0.0) + value


def pytest_addoption(parser):
    parser.addini(
        "compile_profile_dir", "where experiments.compile_profile writes", default="runs/compile_profile"
    )


def pytest_configure(config):
    import jax.monitoring

    jax.monitoring.register_event_duration_secs_listener(lambda event, secs, **_: _record(event, secs))
    jax.monitoring.register_event_listener(lambda event, **_: _record(event, 1.0))


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_protocol(item, nextitem):
    _current["test"] = item.nodeid
    t0 = time.perf_counter()
    yield
    _record("wall", time.perf_counter() - t0)
    _current["test"] = None


def pytest_unconfigure(config):
    if not _stats:
        return
    out = Path(config.rootpath) / config.getini("compile_profile_dir")
    out.mkdir(parents=True, exist_ok=True)
    worker = os.environ.get("PYTEST_XDIST_WORKER", "main")
    (out / f"{worker}_{os.getpid()}.json").write_text(json.dumps(_stats))


def report(directory: Path, top: int) -> str:
    files = sorted(directory.glob("*.json"))
    if not files:
        raise SystemExit(f"{directory}: no profile files (run pytest with -p experiments.compile_profile)")
    stats: dict[str, dict] = {}
    for f in files:
        for test, d in json.loads(f.read_text()).items():
            stats[test] = d | {"process": f.stem.split("_")[0]}
    total = {
        k: sum(d.get(k, 0.0) for d in stats.values()) for k in ("wall", BACKEND, TRACE, LOWER, HITS, MISSES)
    }
    lines = [
        f"{len(stats)} tests in {len(files)} processes: {total['wall']:.1f} s of test time, "
        f"XLA compile {total[BACKEND]:.1f} s, tracing {total[TRACE]:.1f} s, lowering {total[LOWER]:.1f} s, "
        f"cache hits {total[HITS]:.0f}, misses {total[MISSES]:.0f}",
        f"{'wall s':>7} {'compile':>8} {'trace':>6} {'hits':>5} {'miss':>5}  process  test",
    ]
    for test, d in sorted(stats.items(), key=lambda kv: -kv[1]["wall"])[:top]:
        lines.append(
            f"{d['wall']:7.1f} {d.get(BACKEND, 0):8.1f} {d.get(TRACE, 0):6.1f} {d.get(HITS, 0):5.0f} "
            f"{d.get(MISSES, 0):5.0f}  {d['process']:7s}  {test}"
        )
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(
        prog="python -m experiments.compile_profile", description=__doc__.splitlines()[0]
    )
    ap.add_argument("directory", type=Path, help="the pytest run's compile_profile_dir")
    ap.add_argument("--top", type=int, default=40, help="how many of the slowest tests to list")
    args = ap.parse_args(argv)
    print(report(args.directory, args.top))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
