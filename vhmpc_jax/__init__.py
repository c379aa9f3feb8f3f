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


_cpu_devices()
