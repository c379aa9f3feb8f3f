"""``python -m vhmpc_jax.bench --out DIR``: episodes per second, JAX batched vs IPOPT serial.

Training scenario, fixed plant mode, Algorithm 1 over a tuner-like population: the
(threshold, expanded horizon) of each episode drawn over the paper's decision space
(``--seed``), the same individuals for both solvers. For each batch size the JAX
evaluator (a batch of that many episodes through the pool of lanes of
:mod:`vhmpc_jax.loop.pool`, over every device, on a CPU one per core; the episodes share
the steps their horizon choices have in common unless ``--no-share``; lanes and horizon
classes as the tuner's evaluator takes them, :func:`vhmpc_jax.loop.pool.evaluator_layout`,
unless ``--lanes`` or ``--classes``) is compiled once
(timed: ``compile_s``, always cold: the persistent compilation cache of
:mod:`vhmpc_jax.compile_cache` is off for the bench's run) and then run ``--repeats``
times (best time kept), and so is the lockstep batch
(:func:`vhmpc_jax.loop.batched.sharded`: every member's control step together) for
comparison; the IPOPT reference runs ``--ipopt-episodes`` of the
individuals one after another in the same process, the same ones before the first batch
and again after each (its rate then comes from the same minutes as the JAX rates;
``0``: none, and then the bench needs no CasADi: the accelerator run, on a machine where
it is not installed, reports episodes/s alone).
Writes ``bench.json``: ``episodes_per_s`` (batch → value), ``ipopt_episodes_per_s``
(over all its slots; ``ipopt_runs``: each slot's episodes and seconds),
``ratio_vs_ipopt`` (best batch over IPOPT; ``ratio_vs_ipopt_nearby``: each batch over
IPOPT's rate in the slots just before and after it, :func:`nearby_rates`), ``compile_s``,
``peak_rss_mb``,
``projected_search_s`` (10,050 evaluations at the best rate), ``flops_per_episode``
(counted on the jaxpr with loop trip counts: :mod:`vhmpc_jax.flops`), the achieved
flop rate and its fraction of the CPU's nominal float64 peak, and the machine.
Each batch's figures are also appended to ``batches.jsonl`` as soon as they are
measured, so that a run stopped at a time limit keeps the batches it finished.
A benchmark, not a test: compare ratios measured in one run.
"""

from __future__ import annotations

import argparse
import resource
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from vhmpc_jax import compile_cache, flops, hosts
from vhmpc_jax.config import CONFIG_DIR, load_robot, load_scenario
from vhmpc_jax.io.machine import describe
from vhmpc_jax.io.results import append_json_line, write_json
from vhmpc_jax.loop import batched, pool
from vhmpc_jax.obstacles import one_kind
from vhmpc_jax.solvers import jaxmpc

PAPER_EVALUATIONS = 10_050


def add_solver_option(ap: argparse.ArgumentParser, what: str = "for the JAX runs") -> None:
    """The repeatable ``--solver-option KEY=VALUE`` flag (:func:`solver_options` parses its
    items) of the bench, the fidelity command and the diagnostics of ``experiments/``."""
    ap.add_argument(
        "--solver-option",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help=f"a jaxmpc.Options field {what} (repeatable), e.g. tol=1e-8",
    )


def solver_options(items: list[str]) -> dict:
    """``KEY=VALUE`` strings as :class:`jaxmpc.Options` fields, each value parsed as its
    field's default type (booleans: true/false; ``none`` for a field that may be None); a
    ValueError names a bad item."""
    defaults = jaxmpc.Options()._asdict()
    out = {}
    for item in items:
        key, sep, text = item.partition("=")
        if not sep or key not in defaults or key in ("n_max", "batch_axis"):
            fields = ", ".join(k for k in defaults if k not in ("n_max", "batch_axis"))
            raise ValueError(f"--solver-option {item!r}: expected KEY=VALUE with KEY one of {fields}")
        kind = type(defaults[key])
        try:
            if kind is bool:
                if text.lower() not in ("true", "false"):
                    raise ValueError
                value = text.lower() == "true"
            elif kind is tuple:  # of the default's element type (alphas: floats, inertia_groups: ints)
                elem = type(defaults[key][0]) if defaults[key] else float
                value = tuple(elem(v) for v in text.split(","))
            elif defaults[key] is None or "None" in str(jaxmpc.Options.__annotations__[key]):
                value = None if text.lower() == "none" else float(text)
            else:
                value = kind(text)
        except ValueError:
            raise ValueError(f"--solver-option {item!r}: {key} expects a {kind.__name__} value") from None
        if key in jaxmpc.CHOICES and value not in jaxmpc.CHOICES[key]:
            choices = ", ".join(jaxmpc.CHOICES[key])
            raise ValueError(f"--solver-option {item!r}: {key} expects one of {choices}")
        out[key] = value
    return out


def training_setup(items: list[str], **solver) -> tuple:
    """(robot, training scenario, :class:`batched.Static` of its fixed-mode episodes) with
    the ``KEY=VALUE`` solver options ``items`` (:func:`solver_options`, whose ValueError
    names a bad item) and the fields ``solver`` applied: the bench's setup, shared with
    the diagnostics of ``experiments/``."""
    overrides = solver_options(items)
    robot = load_robot()
    train = load_scenario(CONFIG_DIR / "scenarios" / "paper_train.toml")
    # the bench's episodes: one box, no CBF
    st = batched.static_for(
        robot, train.time_limit, "fixed", obstacle_kind=one_kind([train.obstacles]), plain_only=True
    )
    return robot, train, st._replace(solver=st.solver._replace(**solver, **overrides))


def command_training_setup(ap: argparse.ArgumentParser, items: list[str], **solver) -> tuple:
    """:func:`training_setup` for a command's ``--solver-option`` items: a bad item is the
    parser's error (the usage line and the item, exit status 2), as in the diagnostics of
    ``experiments/``."""
    try:
        return training_setup(items, **solver)
    except ValueError as e:
        ap.error(str(e))


def draw_population(size: int, seed: int = 0) -> np.ndarray:
    """A tuner-like population (size, 2): (threshold m, expanded horizon) drawn uniformly
    over the paper's decision space (thresholds 0.2–3.0 m, horizons 2–20)."""
    rng = np.random.default_rng(seed)
    return np.column_stack([rng.uniform(0.2, 3.0, size), rng.integers(2, 21, size)])


def population_params(robot, scenario, pop) -> batched.EpisodeParams:
    """Batched EpisodeParams of Algorithm 1 episodes of ``scenario``, one per (threshold,
    expanded horizon) row of ``pop``."""
    one = batched.episode_params(scenario, robot, None, False, 1)
    items = []
    for th, big in pop:
        rule = robot.with_rule(th, int(big)).horizon_rule
        items.append(batched.with_rule(one, rule.k, rule.large_per_size))
    return jax.tree.map(jnp.asarray, batched.stack(items))


def nearby_rates(runs: list[tuple[int, float]], batches: list[int]) -> dict:
    """Each batch's IPOPT rate from the two slots beside it: ``runs`` are the slots'
    (episodes, seconds), one before the first batch and one after each."""
    if len(runs) != len(batches) + 1:
        raise ValueError(
            f"nearby_rates: {len(runs)} IPOPT slots for {len(batches)} batches: expected one more"
        )
    return {b: rate_of(runs[i : i + 2]) for i, b in enumerate(batches)}


def rate_of(runs: list[tuple[int, float]]) -> float | None:
    """Episodes per second over ``runs`` of (episodes, seconds); None where none ran."""
    n, t = sum(e for e, _ in runs), sum(s for _, s in runs)
    return n / t if n and t > 0 else None


def lanes_arg(text: str) -> tuple[int, ...]:
    """``--lanes``: one width or comma-separated decreasing widths ("16" or "16,2")."""
    try:
        return pool.as_widths(tuple(int(t) for t in text.split(",")))
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"--lanes {text!r}: expected positive, decreasing integer widths separated by commas"
        ) from None


def classes_arg(text: str) -> tuple[int, ...]:
    """``--classes``: increasing horizons separated by commas ("2,20"), or "none" (the
    empty tuple: no classes at any batch)."""
    if text == "none":
        return ()
    try:
        out = tuple(int(t) for t in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"--classes {text!r}: expected horizons, comma-separated") from None
    if any(b <= a for a, b in zip(out, out[1:], strict=False)) or min(out) < 1:
        raise argparse.ArgumentTypeError(f"--classes {text!r}: expected increasing horizons ≥ 1")
    return out


def shares_arg(text: str) -> tuple[float, ...]:
    """``--class-shares``: positive numbers separated by commas ("2,1")."""
    try:
        out = tuple(float(t) for t in text.split(","))
    except ValueError:
        out = ()
    if not out or min(out) <= 0:
        raise argparse.ArgumentTypeError(f"--class-shares {text!r}: expected positive, comma-separated")
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m vhmpc_jax.bench", description=__doc__.splitlines()[0])
    ap.add_argument("--out", required=True)
    ap.add_argument("--batches", default="50,500,2000", help="comma-separated batch sizes")
    ap.add_argument("--repeats", type=int, default=2)
    ap.add_argument(
        "--ipopt-episodes",
        type=int,
        default=10,
        help="IPOPT episodes for its serial rate, timed before the first batch and after each "
        "(0: none, no CasADi needed; no ratio then)",
    )
    ap.add_argument("--seed", type=int, default=0, help="seed of the benchmark population")
    ap.add_argument(
        "--lanes",
        type=lanes_arg,
        default=None,
        help="the pool's widths over all devices, e.g. 16 or 16,2 (narrowing: vhmpc_jax.loop.pool."
        "run_pool; default: vhmpc_jax.loop.pool.default_lanes)",
    )
    ap.add_argument("--no-lockstep", action="store_true", help="measure the pool only")
    ap.add_argument(
        "--no-share",
        action="store_true",
        help="the pool without shared steps (each episode in a lane of its own; "
        "vhmpc_jax.loop.pool.run_pool's roots)",
    )
    ap.add_argument(
        "--share-runs",
        type=int,
        default=None,
        metavar="N",
        help="the sharing pool's runs per device in its deal of the episodes (default: "
        "vhmpc_jax.loop.pool.share_runs)",
    )
    ap.add_argument(
        "--classes",
        type=classes_arg,
        default=None,
        metavar="N1,N2,...",
        help="the pool's horizon classes at every batch, increasing to the robot's largest horizon, "
        "e.g. 2,20, or none (vhmpc_jax.loop.pool.run_pool; default: the evaluator's, "
        "vhmpc_jax.loop.pool.evaluator_layout: 2,20 split 2:1 at one width where a device has "
        "at least pool.CLASS_EPISODES episodes, else none; given, they are narrowed as usual)",
    )
    ap.add_argument(
        "--class-shares",
        type=shares_arg,
        default=None,
        metavar="S1,S2,...",
        help="the lanes' split between the horizon classes, e.g. 2,1 (default: equal)",
    )
    ap.add_argument(
        "--priority",
        choices=pool.PRIORITIES,
        default=pool.PRIORITY,
        help="which waiting episodes take the pool's idle lanes first: rule (the smallest "
        "Algorithm 1 k first) or deal (the deal's own order) (vhmpc_jax.loop.pool."
        "make_pool_runner; default: %(default)s)",
    )
    add_solver_option(ap)
    args = ap.parse_args(argv)
    if args.ipopt_episodes < 0:
        ap.error(f"--ipopt-episodes {args.ipopt_episodes}: expected 0 or more")
    if args.share_runs is not None and args.share_runs < 1:
        ap.error(f"--share-runs {args.share_runs}: expected a positive number of runs")
    shares, classes = args.class_shares, args.classes
    if shares is not None and (not classes or len(shares) != len(classes)):
        ap.error(f"--class-shares {args.class_shares}: expected one share per class of --classes")
    try:
        overrides = solver_options(args.solver_option)
    except ValueError as e:
        ap.error(str(e))
    try:
        hosts.initialize()  # several processes: the JAX_* variables of vhmpc_jax.hosts
    except ValueError as e:
        ap.error(str(e))
    with compile_cache.disabled():  # compile_s is the cold compilation's, whatever is on disk
        return _bench(args, overrides)


def _bench(args, overrides: dict) -> int:
    """The measurements of :func:`main`, from its parsed arguments."""
    batches = [int(b) for b in args.batches.split(",")]
    robot, train, st = training_setup([], **overrides)

    # A population like the tuner's: (threshold, expanded horizon) drawn over the paper's
    # decision space, the same individuals for both solvers.
    biggest = max(batches)
    pop = draw_population(biggest, args.seed)

    # IPOPT's episodes (the population's first --ipopt-episodes individuals, one after
    # another), the same ones in a slot before the first batch and in one after each, so
    # that its rate and the JAX rates come from the same minutes
    ipopt_runs: list[tuple[int, float]] = []

    def run_ipopt() -> None:
        if not args.ipopt_episodes:
            ipopt_runs.append((0, 0.0))
            return
        from vhmpc_jax.loop.reference import ControllerSpec, run_episode  # CasADi

        t0 = time.perf_counter()
        for th, big in pop[: args.ipopt_episodes]:
            run_episode(train, robot.with_rule(th, int(big)), ControllerSpec(None))
        ipopt_runs.append((args.ipopt_episodes, time.perf_counter() - t0))
        print(
            f"IPOPT: {rate_of(ipopt_runs[-1:]):.2f} episodes/s (serial, one process; "
            f"slot {len(ipopt_runs)} of {len(batches) + 1})",
            flush=True,
        )

    run_ipopt()
    out = Path(args.out)
    # under jax.distributed every process runs the same measurements; process 0 writes
    partial = out / "batches.jsonl" if hosts.is_main() else None
    if partial is not None:
        out.mkdir(parents=True, exist_ok=True)
        partial.write_text("")

    one = batched.episode_params(train, robot, None, False, 1)
    fn, n_dev = batched.sharded(robot, st)
    rates, compile_s, mean_steps, iters = {}, {}, {}, {}
    lock_rates, lock_compile, lanes_used, classes_used, shares_used = {}, {}, {}, {}, {}
    for b in batches:
        params = population_params(robot, train, pop[: b + (-b) % n_dev])
        # the evaluator: the pool of lanes without lockstep
        if args.classes is None:  # the evaluator's layout (the tuner's JAX evaluator runs it)
            lay = pool.evaluator_layout(b, robot.horizon_min, st.n_max)
        else:
            cs = args.classes or None
            lanes = pool.default_lanes(b, len(cs) if cs else 1)
            lay = pool.Layout(lanes, cs, args.class_shares if cs else None)
        lanes_used[b] = args.lanes or lay.lanes
        classes_used[b], shares_used[b] = lay.classes, lay.class_shares
        runner = pool.make_pool_runner(
            robot,
            st,
            lanes_used[b],
            share=not args.no_share,
            share_runs=args.share_runs,
            classes=lay.classes,
            class_shares=lay.class_shares,
            priority=args.priority,
        )
        t0 = time.perf_counter()
        jax.block_until_ready(runner(params, b))  # compiles, then runs once
        first = time.perf_counter() - t0
        best = float("inf")
        for _ in range(args.repeats):
            t0 = time.perf_counter()
            trace, ran = runner(params, b, stats=True)  # (stats: device-to-host, so ready)
            best = min(best, time.perf_counter() - t0)
        compile_s[b] = max(0.0, first - best)
        rates[b] = b / best
        mean_steps[b] = float(np.mean(np.asarray(trace.steps)))
        its, active = np.asarray(trace.iterations), np.asarray(trace.active)
        per_episode = its.sum(axis=1)
        reached = np.asarray(trace.reached_goal)
        iters[b] = {
            "mean_per_solve": float(its[active].mean()),
            "p95_per_solve": float(np.percentile(its[active], 95)),
            "member_per_episode_mean": float(per_episode.mean()),
            "timed_out_or_collided": int((~reached).sum()),
            # where the iterations go: the share run by the episodes without the goal, and
            # by solves that ended at the iteration budget
            "iteration_share_without_goal": float(its[~reached].sum() / max(int(its.sum()), 1)),
            "iteration_share_at_budget": float(its[its >= st.solver.iters].sum() / max(int(its.sum()), 1)),
            # what the pool ran (its busy lanes over its passes) per episode, and as a
            # fraction of its episodes' own iterations (below 1: steps shared)
            "pool_lane_passes_per_episode": ran["lane_passes"] / b,
            "pool_work_fraction": ran["lane_passes"] / max(int(its.sum()), 1),
            # passes each device's pool ran (the slowest device sets the wall time), and
            # its lanes' busy share over them at the widest width
            "pool_passes_per_device": ran["passes_per_device"],
            # the iterations of the longest episode, one after another: no pool, however
            # wide, runs it in fewer passes (its steps' solves follow each other)
            "longest_episode_iterations": int(per_episode.max()),
            "pool_busy_share_at_widest": ran["lane_passes"]
            / max(sum(ran["passes_per_device"]) * (lanes_used[b][0] // n_dev), 1),
            # per horizon class (one without classes), summed over the devices: its busy
            # lanes over the passes, and the passes that began with all its lanes busy and
            # a step of it waiting (the class whose lanes bound the run)
            "pool_class_lane_passes": np.sum(ran["class_lane_passes_per_device"], axis=0).tolist(),
            "pool_class_blocked_passes": np.sum(ran["class_blocked_per_device"], axis=0).tolist(),
            "share_runs_per_device": None
            if args.no_share
            else (args.share_runs or pool.share_runs(b, n_dev)),
        }
        print(
            f"JAX pool, batch {b}, lanes {','.join(map(str, lanes_used[b]))}"
            f"{', classes ' + ','.join(map(str, lay.classes)) if lay.classes else ''}: "
            f"{rates[b]:.2f} episodes/s "
            f"(compile {compile_s[b]:.1f} s; iterations per solve {iters[b]['mean_per_solve']:.1f}; "
            f"lanes ran {iters[b]['pool_work_fraction']:.2f} of the episodes' iterations)",
            flush=True,
        )
        record = {
            "batch": b,
            "episodes_per_s": rates[b],
            "compile_s": compile_s[b],
            "lanes": lanes_used[b],
            "horizon_classes": lay.classes,
        }
        if partial is not None:
            append_json_line(record | {"interior_point_iterations": iters[b]}, partial)
        if args.no_lockstep:
            run_ipopt()
            continue
        # the lockstep batch (every member's control step together), for comparison
        if hosts.process_count() > 1:  # each process places its own devices' blocks
            params = hosts.to_global(params, batched.batch_sharding(batched.BATCH_AXIS))
        t0 = time.perf_counter()
        compiled = fn.lower(params).compile()
        lock_compile[b] = time.perf_counter() - t0
        best = float("inf")
        for _ in range(args.repeats):
            t0 = time.perf_counter()
            lock = jax.block_until_ready(compiled(params))
            best = min(best, time.perf_counter() - t0)
        lock = hosts.to_host(lock)
        lock_rates[b] = b / best
        # per control step the most iterations any member took (the batch's solve runs that
        # many: vmap of a while loop); per episode what its batch ran (the sum over steps of
        # the slowest member's), also for the members that reach the goal only
        its, reached = np.asarray(lock.iterations)[:b], np.asarray(lock.reached_goal)[:b]
        iters[b] |= {
            "lockstep_batch_max_per_step_mean": float(its.max(axis=0)[its.any(axis=0)].mean()),
            "lockstep_batch_per_episode": int(its.max(axis=0).sum()),
            "lockstep_batch_per_episode_reached_only": int(its[reached].max(axis=0).sum())
            if reached.any()
            else 0,
        }
        if partial is not None:
            append_json_line({"batch": b, "lockstep_episodes_per_s": lock_rates[b]}, partial)
        print(
            f"JAX lockstep batch {b}: {lock_rates[b]:.2f} episodes/s (compile {lock_compile[b]:.1f} s; "
            f"batch iterations per step {iters[b]['lockstep_batch_max_per_step_mean']:.1f})",
            flush=True,
        )
        run_ipopt()
    ipopt_rate = rate_of(ipopt_runs)
    # each batch against IPOPT's rate in the slots just before and after it
    nearby = nearby_rates(ipopt_runs, batches)
    best_b = max(rates, key=rates.get)
    best_rate = rates[best_b]
    # Arithmetic of one episode (the jaxpr's flops with the loops' trip counts, see
    # vhmpc_jax.flops) at the best batch's mean number of control steps.
    single = jax.tree.map(lambda a: jnp.asarray(a)[None], one)
    # The solver's while loop at the mean iterations per solve: the arithmetic an episode
    # needs; at the batch's per-step maximum, what the batched run executed.
    ep_fn = batched.batched_episodes(robot, st)
    it_b = iters[best_b]
    steps_b = mean_steps[best_b]
    flops_episode = flops.count(ep_fn, single, while_trips=(steps_b, it_b["mean_per_solve"]))
    lock_trips = it_b.get("lockstep_batch_max_per_step_mean")
    flops_lockstep = flops.count(ep_fn, single, while_trips=(steps_b, lock_trips)) if lock_trips else None
    peak = flops.cpu_peak_flops()
    # what the machine executed: an episode's arithmetic times the part of its iterations
    # the pool ran (shared steps run once for every episode that takes them)
    achieved = flops_episode * it_b["pool_work_fraction"] * best_rate
    result = {
        "episodes_per_s": rates,
        "ipopt_episodes_per_s": ipopt_rate,
        "ratio_vs_ipopt": best_rate / ipopt_rate if ipopt_rate else None,
        "ipopt_runs": [{"episodes": e, "seconds": t} for e, t in ipopt_runs],
        "ipopt_episodes_per_s_nearby": nearby,
        "ratio_vs_ipopt_nearby": {b: rates[b] / r if r else None for b, r in nearby.items()},
        "best_batch": best_b,
        "compile_s": compile_s,
        "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
        "projected_search_s": PAPER_EVALUATIONS / best_rate,
        "flops_per_episode": flops_episode,
        "lockstep_flops_per_episode_executed": flops_lockstep,
        "pool_lanes": lanes_used,
        "pool_shares_steps": not args.no_share,
        "pool_horizon_classes": classes_used,
        "pool_class_shares": shares_used,
        "pool_priority": args.priority,
        "lockstep_episodes_per_s": lock_rates,
        "lockstep_compile_s": lock_compile,
        "mean_steps_per_episode": mean_steps,
        "interior_point_iterations": iters,
        "solver_options": st.solver._asdict(),
        "achieved_flops_per_s": achieved,
        "cpu_peak": peak,
        "fraction_of_peak": achieved / peak["peak_fp64_flops"] if jax.default_backend() == "cpu" else None,
        "machine": describe(),
        "backend": jax.default_backend(),
        "devices": [str(d) for d in jax.devices()],
        "device_kinds": [d.device_kind for d in jax.devices()],
        "processes": jax.process_count(),
        "scenario": train.source,
        "steps_per_episode_static": st.steps,
        "population_seed": args.seed,
    }
    if not hosts.is_main():
        return 0
    path = write_json(result, out / "bench.json")
    near = result["ratio_vs_ipopt_nearby"][best_b]
    ratio = (
        "no IPOPT run"
        if ipopt_rate is None
        else f"ratio {result['ratio_vs_ipopt']:.3g}x"
        + ("" if near is None else f" ({near:.3g}x against IPOPT's slots beside batch {best_b})")
    )
    print(
        f"{ratio}, projected 10,050-evaluation search "
        f"{result['projected_search_s']:.0f} s, {flops_episode / 1e6:.0f} MFLOP/episode, "
        f"{achieved / 1e9:.2f} GFLOP/s -> {path}"
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
