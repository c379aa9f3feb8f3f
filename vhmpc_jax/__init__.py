"""vhmpc_jax: variable-horizon model predictive control for differential-drive robots.

The reference stack (CasADi + IPOPT) lives in :mod:`vhmpc_jax.solvers.ipopt` and
:mod:`vhmpc_jax.loop.reference`; the shared problem definition in :mod:`vhmpc_jax.problem`,
Algorithm 1 in :mod:`vhmpc_jax.horizon`, metrics in :mod:`vhmpc_jax.metrics`.
"""

__version__ = "0.1.0"

import os as _os


def _cpu_devices() -> None:
    """One XLA CPU device per core this process may use, unless the user chose otherwise.

    XLA runs a batched closed loop on one thread per device; the batched simulator shards
    its batch over all devices (:func:`vhmpc_jax.loop.batched.make_runner`), so on a CPU
    this uses every core (``VHMPC_CPU_DEVICES=1`` against the default in ``python -m
    vhmpc_jax.bench`` measures the gain). It only
    takes effect if set before JAX starts; ``VHMPC_CPU_DEVICES=N`` overrides the count and
    an ``XLA_FLAGS`` that already sets it wins. Accelerator backends are unaffected.
    """
    flags = _os.environ.get("XLA_FLAGS", "")
    if "xla_force_host_platform_device_count" in flags:
        return
    count = _os.environ.get("VHMPC_CPU_DEVICES") or str(len(_os.sched_getaffinity(0)))
    _os.environ["XLA_FLAGS"] = f"{flags} --xla_force_host_platform_device_count={count}".strip()


# XLA's CPU runtime executes a while loop's body kernel by kernel, one dispatch each, unless
# the loop reads and writes fewer bytes than this threshold: then the whole loop is compiled
# into one function (a "small call"). The solver's loops over the stages (the rollouts, the
# Riccati recursions, the LQ forward pass, the adjoint) run about ten small kernels per
# stage, whose dispatches cost more than their arithmetic; at 1 MB every one of them is one
# call up to 128 lanes a device. Not higher: a loop over a whole episode's steps compiled
# as one function makes LLVM take several times as long over it (the gradient programs of
# the differentiable loop), and 1 MB leaves those loops as they were (docs/jax.md, "Loops
# as one call").
SMALL_LOOP_BYTES = 1_000_000
_SMALL_LOOP_KEY = "xla_cpu_small_while_loop_byte_threshold"


def _cpu_small_loops() -> None:
    """Loops below :data:`SMALL_LOOP_BYTES` compiled whole (``VHMPC_SMALL_LOOP_BYTES=N``
    overrides it; 1024 is XLA's own default), unless ``XLA_FLAGS`` already sets the
    threshold. It is one of XLA's backend extra options: a list of them the user gave is
    kept and this one added to it. It only takes effect if set before JAX starts; other
    backends ignore it."""
    flags = _os.environ.get("XLA_FLAGS", "")
    if _SMALL_LOOP_KEY in flags:
        return
    text = _os.environ.get("VHMPC_SMALL_LOOP_BYTES") or str(SMALL_LOOP_BYTES)
    if not text.isdigit():
        raise ValueError(f"VHMPC_SMALL_LOOP_BYTES: expected a whole number of bytes, got {text!r}")
    option = f"{_SMALL_LOOP_KEY}={int(text)}"
    prefix = "--xla_backend_extra_options="
    words = flags.split()
    for i, word in enumerate(words):
        if word.startswith(prefix):
            words[i] = word + option if word == prefix else f"{word},{option}"
            break
    else:
        words.append(prefix + option)
    _os.environ["XLA_FLAGS"] = " ".join(words)


_cpu_devices()
_cpu_small_loops()
