"""Several processes (hosts) running one batch: ``jax.distributed`` for the batched simulator.

The batched loop (:func:`vhmpc_jax.loop.batched.make_runner`) and the pool of lanes
(:func:`vhmpc_jax.loop.pool.make_pool_runner`) shard a batch over ``jax.devices()``. After
:func:`initialize`, that is every device of every process of the run: each process
starts the same program on the same inputs (the same command line and files: the batch
is built on every host, which is cheap beside running it), holds the whole batch on the
host, gives its own devices their blocks (:func:`to_global`), and receives every
episode's result back (:func:`to_host`, an all-gather over the processes), so the code
after a runner is the same whether one process or several ran it. A batch that is not
the same on every process would silently mix two batches; :func:`check_same` refuses it
by name.

A process joins a run when its environment says so (:func:`initialize`):

- ``JAX_COORDINATOR_ADDRESS`` (``host:port`` of process 0, the variable JAX itself reads),
  with ``JAX_NUM_PROCESSES`` and ``JAX_PROCESS_ID`` (integers, 0 ≤ id < count);
- or ``VHMPC_DISTRIBUTED=auto``: JAX's own cluster detection (SLURM, Open MPI, ...)
  supplies all three.

On a CPU the processes' collectives go through Gloo (JAX's default), so a run of several
processes on one machine over loopback is a real test of it (tests/test_jax.py,
tests/test_tune.py).
Only process 0 writes a tool's output files (:func:`is_main`).
"""

from __future__ import annotations

import hashlib
import os
from collections.abc import Mapping

import numpy as np

ADDRESS = "JAX_COORDINATOR_ADDRESS"
COUNT = "JAX_NUM_PROCESSES"
ID = "JAX_PROCESS_ID"
AUTO = "VHMPC_DISTRIBUTED"


def settings(environ: Mapping[str, str] | None = None) -> dict | None:
    """The keyword arguments of ``jax.distributed.initialize`` the environment asks for,
    or None when it asks for no multi-process run. Raises ValueError naming the variable
    for a value that is not what it must be."""
    env = os.environ if environ is None else environ
    address = env.get(ADDRESS, "").strip()
    auto = env.get(AUTO, "").strip().lower()
    if auto not in ("", "auto", "0", "off"):
        raise ValueError(f"{AUTO}={env[AUTO]!r}: expected 'auto' (JAX's cluster detection) or unset")
    if not address and auto != "auto":
        for key in (COUNT, ID):
            if env.get(key, "").strip():
                raise ValueError(f"{key} is set but {ADDRESS} is not: expected host:port of process 0")
        return None
    kwargs: dict = {}
    if address:
        host, _, port = address.rpartition(":")
        if not host or not port.isdigit():
            raise ValueError(f"{ADDRESS}={address!r}: expected host:port (e.g. 10.0.0.1:1234)")
        kwargs["coordinator_address"] = address
    for key, name in ((COUNT, "num_processes"), (ID, "process_id")):
        text = env.get(key, "").strip()
        if not text:
            if address:
                raise ValueError(f"{ADDRESS} is set but {key} is not: expected an integer")
            continue
        try:
            kwargs[name] = int(text)
        except ValueError:
            raise ValueError(f"{key}={text!r}: expected an integer") from None
    if "num_processes" in kwargs and kwargs["num_processes"] < 1:
        raise ValueError(f"{COUNT}={kwargs['num_processes']}: expected at least 1")
    if "process_id" in kwargs and not 0 <= kwargs["process_id"] < kwargs.get("num_processes", 1 << 30):
        count = kwargs.get("num_processes", "the process count")
        raise ValueError(f"{ID}={kwargs['process_id']}: expected 0 <= id < {COUNT}={count}")
    return kwargs


def initialize(environ: Mapping[str, str] | None = None) -> bool:
    """Join the multi-process run the environment describes (:func:`settings`); True when
    this process is part of one (also when it had joined before), False otherwise."""
    import jax

    if jax.distributed.is_initialized():
        return True
    kwargs = settings(environ)
    if kwargs is None:
        return False
    jax.distributed.initialize(**kwargs)
    return True


def process_count() -> int:
    import jax

    return jax.process_count()


def is_main() -> bool:
    """True in the process that writes a tool's files (process 0, or the only one)."""
    import jax

    return jax.process_index() == 0


def to_global(tree, sharding):
    """Host arrays holding the whole batch (the same on every process) as global
    ``jax.Array``s with ``sharding``: each process places only its own devices' blocks."""
    import jax

    def one(a):
        a = np.asarray(a)
        return jax.make_array_from_callback(a.shape, sharding, lambda index: a[index])

    return jax.tree.map(one, tree)


def to_host(tree):
    """Every leaf as a NumPy array of its global shape, on every process: the leaves with
    blocks on another process's devices are all-gathered in one program (replicated
    outputs), not one collective per leaf."""
    import jax

    leaves, treedef = jax.tree.flatten(tree)
    remote = [i for i, a in enumerate(leaves) if isinstance(a, jax.Array) and not a.is_fully_addressable]
    if remote:
        shardings = [leaves[i].sharding.update(spec=jax.sharding.PartitionSpec()) for i in remote]
        gathered = jax.jit(lambda *xs: xs, out_shardings=tuple(shardings))(*(leaves[i] for i in remote))
        for i, a in zip(remote, gathered, strict=True):
            leaves[i] = a.addressable_data(0)
    return jax.tree.unflatten(treedef, [np.asarray(a) for a in leaves])


def digest(tree) -> np.ndarray:
    """(32,) uint8: SHA-256 of the tree's leaves (shapes, dtypes and bytes, in order)."""
    import jax

    h = hashlib.sha256()
    for leaf in jax.tree.leaves(tree):
        a = np.ascontiguousarray(np.asarray(leaf))
        h.update(f"{a.shape}{a.dtype}".encode())
        h.update(a.tobytes())
    return np.frombuffer(h.digest(), np.uint8)


def check_same(tree, what: str) -> None:
    """Raise ValueError on every process unless every process holds the same ``tree``
    (one 32-byte digest each, all-gathered); ``what`` names it in the message."""
    import jax
    from jax.experimental import multihost_utils

    if jax.process_count() == 1:
        return
    mine = digest(tree)
    every = np.asarray(multihost_utils.process_allgather(mine)).reshape(jax.process_count(), -1)
    differ = [i for i in range(len(every)) if not np.array_equal(every[i], every[0])]
    if differ:
        raise ValueError(
            f"{what}: processes {differ} hold another batch than process 0 (every process of a "
            f"jax.distributed run must build the same batch: the same command line and files)"
        )


def broadcast(tree):
    """Process 0's ``tree`` on every process (the others pass one of the same shapes and
    dtypes, whose values are ignored), as NumPy arrays; every process must use the
    result, process 0 too (a sum over the processes: −0.0 arrives as 0.0)."""
    import jax
    from jax.experimental import multihost_utils

    return jax.tree.map(np.asarray, multihost_utils.broadcast_one_to_all(tree))


# The leader/follower calls of a multi-process tuner (vhmpc_jax.tune.evaluate): process 0
# runs the search and announces each batch it evaluates; the others only run batches.
RUN, STOP = 1, 0


def announce(op: int, *values: int) -> np.ndarray:
    """Process 0's header of the next collective call (op, then up to 3 integers), the
    same on every process; a follower passes anything (:func:`broadcast`)."""
    header = np.zeros(4, np.int64)
    header[0], header[1 : 1 + len(values)] = op, values
    return broadcast(header)
