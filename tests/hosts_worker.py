"""One process of a jax.distributed run for tests/test_jax.py (the multi-process tests).

``python tests/hosts_worker.py OUT KIND`` with the JAX_* variables of vhmpc_jax.hosts set:
joins the run, first passes a batch that differs on process 1 (which the runner must
refuse on every process) and writes the message, then runs the closed-loop tests'
three episodes (KIND ``batched``: the lockstep loop; ``pool``: the pool of widths 4, 2)
and writes the result it got, ``OUT/<KIND>-<process>.npz``.
"""

from __future__ import annotations

import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
from test_jax import CAP, _loop_static, _multi_process_jobs  # noqa: E402

from vhmpc_jax import hosts  # noqa: E402
from vhmpc_jax.config import load_robot, load_scenario  # noqa: E402
from vhmpc_jax.loop import batched, pool  # noqa: E402


def main(out: Path, kind: str) -> None:
    assert hosts.initialize(), "no multi-process run in the environment"
    me = jax.process_index()
    configs = HERE.parent / "configs"
    robot = load_robot(configs / "robot" / "paper_sim.toml")
    train = load_scenario(configs / "scenarios" / "paper_train.toml")
    evaluation = load_scenario(configs / "scenarios" / "paper_eval.toml")
    eps = [
        batched.episode_params(s, robot, spec.horizon, spec.cbf, CAP)
        for s, spec in _multi_process_jobs(train, evaluation)
    ]
    if kind == "batched":
        run = batched.make_runner(robot, _loop_static(robot))
    else:
        run = pool.make_pool_runner(robot, _loop_static(robot), (4, 2))
    wrong = eps[::-1] if me == 1 else eps
    try:
        run(jax.tree.map(jnp.asarray, batched.stack(wrong)))
        refused = ""
    except ValueError as e:
        refused = str(e)
    # as a one-process caller reads a result: the runner must have gathered every episode
    trace = jax.tree.map(np.asarray, run(jax.tree.map(jnp.asarray, batched.stack(eps))))
    np.savez(
        out / f"{kind}-{me}.npz",
        refused=np.asarray(refused),
        devices=np.asarray([len(jax.devices()), len(jax.local_devices())]),
        **trace._asdict(),
    )
    jax.distributed.shutdown()


if __name__ == "__main__":
    main(Path(sys.argv[1]), sys.argv[2])
