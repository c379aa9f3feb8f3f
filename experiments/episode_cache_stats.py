"""What a JAX tuner run's episode cache holds, read from its latest checkpoint.

    python -m experiments.episode_cache_stats --run DIR

``DIR`` is the ``--out`` of ``python -m vhmpc_jax.tune ... --solver jax``. Per scenario:
the trie's nodes (distinct horizon prefixes), the episodes run and the solves they held
(so the share of solves that reusing unfinished prefixes, not only whole episodes, could
at most have saved), and where each episode run left the trie of the episodes before it
(the depth at which its first new node was added, quartiles). Then the time to write
one checkpoint of that state with and without the cache (best of three, into a
temporary directory). A diagnostic, not a test.
"""

from __future__ import annotations

import argparse
import dataclasses
import tempfile
import time
from pathlib import Path

import numpy as np

from vhmpc_jax.tune.search import Checkpoints


def trie_stats(nodes: np.ndarray, ends: np.ndarray, solves: list[int]) -> dict:
    """Statistics of one scenario's trie as checkpointed (nodes in the order added)."""
    depth = np.zeros(len(nodes), int)
    for i in range(1, len(nodes)):
        depth[i] = depth[nodes[i, 0]] + 1
    # an episode's new nodes were appended together, its end last: those after the
    # highest node index seen so far
    forks, seen = [], 0
    for end in ends:
        new = end - seen if end > seen else 0
        seen = max(seen, end)
        forks.append(depth[end] - new)
    return {
        "nodes": int(len(nodes)),
        "episodes": int(len(ends)),
        "solves": int(sum(solves)),
        "distinct_share": len(nodes) / max(sum(solves), 1),
        "fork_depth_quartiles": np.percentile(forks, [25, 50, 75]).tolist(),
        "mean_solves": float(np.mean(solves)) if solves else float("nan"),
    }


def write_time(st, with_cache: bool) -> float:
    best = float("inf")
    for _ in range(3):
        with tempfile.TemporaryDirectory() as d:
            ck = Checkpoints(Path(d))
            t0 = time.perf_counter()
            ck.save(st if with_cache else dataclasses.replace(st, evaluator=None))
            best = min(best, time.perf_counter() - t0)
            ck.close()
    return best


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(
        prog="python -m experiments.episode_cache_stats", description=__doc__.splitlines()[0]
    )
    ap.add_argument("--run", required=True, help="a tuner run's --out directory")
    args = ap.parse_args(argv)
    ck = Checkpoints(Path(args.run))
    st = ck.latest()
    ck.close()
    if st is None or st.evaluator is None:
        ap.error(f"{args.run}: no checkpoint with an episode cache (a --solver jax run of this version)")
    arrays, data = st.evaluator
    print(f"{args.run}: generation {st.generation}, {len(st.history)} evaluations")
    for key, table in arrays.items():
        summaries = data["summaries"][key]
        s = trie_stats(
            table["nodes"], table.get("ends", np.zeros(0, int)), [x["num_solves"] for x in summaries]
        )
        q = s["fork_depth_quartiles"]
        print(
            f"  scenario {key[1:]}: {s['episodes']} episodes run, {s['solves']} solves "
            f"(mean {s['mean_solves']:.0f}), {s['nodes']} distinct prefixes ({s['distinct_share']:.0%}); "
            f"an episode left the trie after {q[1]:.0f} solves (quartiles {q[0]:.0f}, {q[2]:.0f})"
        )
    print(
        f"  one checkpoint written in {write_time(st, True):.3f} s with the cache, "
        f"{write_time(st, False):.3f} s without"
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
