"""The persistent XLA compilation cache of the command-line tools.

A JAX closed loop compiles for 25–45 s on a 2-core CPU (the pool's pass, the batched
loop's scan); with JAX's persistent compilation cache a later process that compiles the
same program (a resumed tuner, the next ``simulate --solver jax``, a second fidelity run)
reads it from disk instead. The tools enable it (:func:`enable`) in a directory per
machine kind, so that a home directory shared by nodes with other CPU features does not
serve code built for another one (XLA would refuse it and recompile):

- ``JAX_COMPILATION_CACHE_DIR`` set: that directory, as JAX itself reads it (the test
  suite sets one per session);
- else ``VHMPC_COMPILE_CACHE``: ``off`` (or ``0``, ``false``, ``no``) disables the cache,
  a path replaces the default base directory;
- else ``$XDG_CACHE_HOME/vhmpc_jax/xla/<machine>`` (``~/.cache`` without XDG_CACHE_HOME).

Only programs that took at least :data:`MIN_COMPILE_S` to compile are written (about
1 MB each). The cache is not bounded (JAX's default): bounding it makes JAX keep access
times beside the entries, and processes sharing a directory (the test suite's workers)
then race on them (JAX warns of entries it could not write); delete the directory to
reclaim its space. The cache is code that the process runs: like JAX's, it must not be
writable by anyone untrusted. The bench measures cold compilation and turns the cache
off for its own run (:func:`disabled`).
"""

from __future__ import annotations

import contextlib
import hashlib
import os
import platform
import sys
from pathlib import Path

ENV = "VHMPC_COMPILE_CACHE"
MIN_COMPILE_S = 1.0
OFF = {"0", "off", "false", "no"}


def machine_key() -> str:
    """What compiled CPU code depends on here: the architecture, the CPU model and its
    feature flags (Linux /proc/cpuinfo; the processor string elsewhere), hashed."""
    model, flags = platform.processor(), ""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            key = line.split(":", 1)[0].strip()
            if key == "model name" and not flags:
                model = line.split(":", 1)[1].strip()
            elif key in ("flags", "Features") and not flags:
                flags = " ".join(sorted(line.split(":", 1)[1].split()))
    except OSError:
        pass
    text = "|".join((platform.machine(), model, flags))
    return f"{platform.machine()}-{hashlib.sha256(text.encode()).hexdigest()[:12]}"


def directory() -> Path | None:
    """The cache directory the tools use here (see the module docstring), None when off."""
    if os.environ.get("JAX_COMPILATION_CACHE_DIR"):
        return Path(os.environ["JAX_COMPILATION_CACHE_DIR"])
    value = os.environ.get(ENV, "").strip()
    if value.lower() in OFF:
        return None
    base = (
        Path(value)
        if value
        else Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache") / "vhmpc_jax" / "xla"
    )
    return base / machine_key()


def enable() -> Path | None:
    """Turn the persistent compilation cache on for this process and its children (before
    the first compilation); the directory, or None where it is off or cannot be created
    (then everything compiles as without it)."""
    d = directory()
    if d is None:
        return None
    try:
        d.mkdir(parents=True, exist_ok=True)
    except OSError:
        return None
    settings = {
        "JAX_COMPILATION_CACHE_DIR": str(d),
        "JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS": str(MIN_COMPILE_S),
    }
    for k, v in settings.items():
        os.environ.setdefault(k, v)  # read by JAX when it is imported (here or in a child)
    if "jax" in sys.modules:  # already imported: its configuration, too
        import jax

        jax.config.update("jax_compilation_cache_dir", os.environ["JAX_COMPILATION_CACHE_DIR"])
        jax.config.update(
            "jax_persistent_cache_min_compile_time_secs",
            float(os.environ["JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS"]),
        )
    return d


@contextlib.contextmanager
def disabled():
    """No persistent compilation cache inside the block (every program compiles cold, as
    the bench's ``compile_s`` must), the previous setting after it."""
    import jax
    from jax.experimental.compilation_cache import compilation_cache as cc

    # JAX decides once per process whether the cache is used: reset_cache() makes it
    # decide again (under the flag) at the next compilation, here and after the block.
    before = jax.config.jax_enable_compilation_cache
    jax.config.update("jax_enable_compilation_cache", False)
    cc.reset_cache()
    try:
        yield
    finally:
        jax.config.update("jax_enable_compilation_cache", before)
        cc.reset_cache()
