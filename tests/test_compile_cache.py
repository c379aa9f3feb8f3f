"""The command-line tools' persistent compilation cache: where it lives, and that a second
process reads what the first compiled (real processes, a real cache directory)."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

from vhmpc_jax import compile_cache

ROOT = Path(__file__).resolve().parent.parent

# A process that turns the cache on as the tools do, compiles one program (and, with
# "cold", one more inside compile_cache.disabled()) and prints JAX's cache log lines.
PROGRAM = """
import logging, sys
from vhmpc_jax import compile_cache
print("DIR", compile_cache.enable())
import jax, jax.numpy as jnp
logging.basicConfig(level=logging.WARNING)
logging.getLogger("jax._src.compiler").setLevel(logging.DEBUG)
f = lambda x: jnp.cumsum(jnp.sin(x) @ x.T, axis=0)
jax.jit(f)(jnp.ones((64, 64))).block_until_ready()
if "cold" in sys.argv:
    with compile_cache.disabled():
        jax.jit(lambda x: f(x) + 1.0)(jnp.ones((64, 64))).block_until_ready()
    jax.jit(lambda x: f(x) * 2.0)(jnp.ones((64, 64))).block_until_ready()  # cached again
"""


def _run(env: dict, *args: str) -> str:
    out = subprocess.run(
        [sys.executable, "-c", PROGRAM, *args], env=env, cwd=ROOT, capture_output=True, text=True, timeout=300
    )
    assert out.returncode == 0, out.stderr
    return out.stdout + out.stderr


def _env(tmp_path: Path, **kw: str) -> dict:
    env = {k: v for k, v in os.environ.items() if not k.startswith(("JAX_", "VHMPC_COMPILE", "XDG_CACHE"))}
    # every program is written, however fast it compiled (the tools keep those over 1 s)
    fast = {"JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS": "0"}
    return env | {"XDG_CACHE_HOME": str(tmp_path / "xdg")} | fast | kw


def test_a_second_process_reads_what_the_first_compiled(tmp_path):
    env = _env(tmp_path)
    first = _run(env)
    where = tmp_path / "xdg" / "vhmpc_jax" / "xla" / compile_cache.machine_key()
    assert f"DIR {where}" in first
    entries = {p.name for p in where.iterdir() if "-cache" in p.name}
    assert entries and "Persistent compilation cache hit" not in first
    second = _run(env, "cold")
    assert "Persistent compilation cache hit" in second  # the first program, from disk
    # the program compiled inside disabled() was not written, the one after it was
    assert len({p.name for p in where.iterdir() if "-cache" in p.name} - entries) == 1


def test_the_cache_is_off_or_elsewhere_as_the_environment_says(tmp_path, monkeypatch):
    for k in ("JAX_COMPILATION_CACHE_DIR", compile_cache.ENV, "XDG_CACHE_HOME"):
        monkeypatch.delenv(k, raising=False)
    key = compile_cache.machine_key()
    assert compile_cache.directory() == Path.home() / ".cache" / "vhmpc_jax" / "xla" / key
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "x"))
    assert compile_cache.directory() == tmp_path / "x" / "vhmpc_jax" / "xla" / key
    monkeypatch.setenv(compile_cache.ENV, str(tmp_path / "mine"))
    assert compile_cache.directory() == tmp_path / "mine" / key
    for off in ("off", "0", "FALSE", "no"):
        monkeypatch.setenv(compile_cache.ENV, off)
        assert compile_cache.directory() is None
    monkeypatch.setenv("JAX_COMPILATION_CACHE_DIR", str(tmp_path / "jax"))  # JAX's own setting wins
    assert compile_cache.directory() == tmp_path / "jax"


def test_off_means_no_cache_directory_is_made(tmp_path):
    out = _run(_env(tmp_path, VHMPC_COMPILE_CACHE="off"))
    assert "DIR None" in out and not (tmp_path / "xdg").exists()
