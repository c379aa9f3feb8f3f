"""The XLA flags vhmpc_jax sets before JAX starts (vhmpc_jax/__init__.py): the threshold
under which XLA's CPU backend compiles a whole while loop into one call."""

from __future__ import annotations

import subprocess
import sys

import pytest
from hypothesis import given
from hypothesis import strategies as st

import vhmpc_jax

KEY = "xla_cpu_small_while_loop_byte_threshold"
EXTRA = "--xla_backend_extra_options="


def _flags_after(monkeypatch, flags: str | None, bytes_: str | None = None) -> str:
    if flags is None:
        monkeypatch.delenv("XLA_FLAGS", raising=False)
    else:
        monkeypatch.setenv("XLA_FLAGS", flags)
    if bytes_ is None:
        monkeypatch.delenv("VHMPC_SMALL_LOOP_BYTES", raising=False)
    else:
        monkeypatch.setenv("VHMPC_SMALL_LOOP_BYTES", bytes_)
    vhmpc_jax._cpu_small_loops()
    import os

    return os.environ["XLA_FLAGS"]


def test_the_threshold_is_added_to_empty_flags(monkeypatch):
    assert _flags_after(monkeypatch, None) == f"{EXTRA}{KEY}={vhmpc_jax.SMALL_LOOP_BYTES}"
    assert _flags_after(monkeypatch, "", "1024") == f"{EXTRA}{KEY}=1024"


_word = st.sampled_from(
    ["--xla_force_host_platform_device_count=2", "--xla_cpu_use_thunk_runtime=false", "--xla_dump_to=/tmp/x"]
)


@given(
    words=st.lists(_word, max_size=3),
    extra=st.one_of(st.none(), st.sampled_from(["", "a=1", "a=1,b"])),
    at=st.integers(0, 3),
    value=st.integers(0, 10**9),
)
def test_other_flags_and_extra_options_are_kept_and_the_threshold_set_once(words, extra, at, value):
    """On drawn XLA_FLAGS: every word the user gave is kept in its place, the user's backend
    extra options keep theirs, and the threshold appears exactly once, with its value."""
    with pytest.MonkeyPatch.context() as mp:
        given_words = list(words)
        if extra is not None:
            given_words.insert(min(at, len(given_words)), EXTRA + extra)
        out = _flags_after(mp, " ".join(given_words), str(value)).split()
    assert out.count(f"{KEY}={value}") == 0  # it lives inside the extra options' word
    assert " ".join(out).count(f"{KEY}={value}") == 1
    extras = [w for w in out if w.startswith(EXTRA)]
    assert len(extras) == 1
    options = extras[0][len(EXTRA) :].split(",")
    assert options[-1] == f"{KEY}={value}"
    assert options[:-1] == ([o for o in extra.split(",") if o] if extra else [])
    assert [w for w in out if not w.startswith(EXTRA)] == list(words)


def test_a_threshold_the_user_set_wins(monkeypatch):
    flags = f"{EXTRA}{KEY}=4096 --xla_force_host_platform_device_count=2"
    assert _flags_after(monkeypatch, flags, "77") == flags


@pytest.mark.parametrize("bad", ["ten", "-5", "1e6", "10 000"])
def test_a_bad_threshold_is_refused_by_name(monkeypatch, bad):
    with pytest.raises(ValueError, match=r"VHMPC_SMALL_LOOP_BYTES: expected a whole number of bytes, got"):
        _flags_after(monkeypatch, None, bad)


PROBE = """
import vhmpc_jax, jax, jax.numpy as jnp
def body(P, a):
    return a @ P @ a.T + P, P[0]
f = jax.jit(jax.vmap(lambda P, A: jax.lax.scan(body, P, A)))
text = f.lower(jnp.zeros((64, 3, 3)), jnp.zeros((64, 20, 3, 3))).compile().as_text()
print("small" if "xla_cpu_small_call" in text else "kernel by kernel")
"""


@pytest.mark.parametrize("bytes_, expected", [(None, "small"), ("1024", "kernel by kernel")])
def test_a_stage_loop_of_64_lanes_is_one_call_unless_the_threshold_is_lowered(bytes_, expected):
    """In a fresh process (the flags act only before JAX starts): a Riccati-like loop over
    20 stages of 64 lanes (about 100 KB read and written) is compiled as one call by
    default, and kernel by kernel at XLA's own threshold."""
    import os

    env = {k: v for k, v in os.environ.items() if k not in ("XLA_FLAGS", "VHMPC_SMALL_LOOP_BYTES")}
    if bytes_ is not None:
        env["VHMPC_SMALL_LOOP_BYTES"] = bytes_
    out = subprocess.run([sys.executable, "-c", PROBE], env=env, capture_output=True, text=True, check=True)
    assert out.stdout.strip() == expected
