"""Real jax.distributed runs for the tests: several processes of one command on loopback."""

from __future__ import annotations

import os
import socket
import subprocess


def env(port: int, count: int, i: int) -> dict:
    """The environment of process ``i`` of ``count`` (vhmpc_jax.hosts; one CPU device each)."""
    e = os.environ | {
        "JAX_COORDINATOR_ADDRESS": f"127.0.0.1:{port}",
        "JAX_NUM_PROCESSES": str(count),
        "JAX_PROCESS_ID": str(i),
        "VHMPC_CPU_DEVICES": "1",
    }
    e.pop("XLA_FLAGS", None)
    return e


def free_port() -> int:
    """A free loopback port for the coordinator."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def start(commands: list[list[str]], **popen) -> list[subprocess.Popen]:
    """Each command started as one process of a run (process i: ``commands[i]``) with a
    coordinator on a free port; ``popen``: further arguments of each ``subprocess.Popen``."""
    port = free_port()
    return [subprocess.Popen(cmd, env=env(port, len(commands), i), **popen) for i, cmd in enumerate(commands)]


def run(commands: list[list[str]], timeout: float = 600) -> list[str]:
    """Each command as one process of a run (:func:`start`); asserts that every process
    exits 0 and returns their outputs (a process still running at the timeout, e.g. one
    waiting for a dead peer, is killed)."""
    procs = start(commands, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        logs = [p.communicate(timeout=timeout)[0] for p in procs]
    finally:
        for p in procs:
            p.kill()
    for p, log in zip(procs, logs, strict=True):
        assert p.returncode == 0, log[-3000:]
    return logs
