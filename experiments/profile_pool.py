"""Where one pass of the pool of lanes spends its time (docs/jax.md).

    python -m experiments.profile_pool [--lanes 8,16] [--passes 600] [--breakdown] [--parts] [--float32]
                                       [--inertia] [--trials] [--compare-trig]
                                       [--correction-widths 1,2,4,8] [--ends-widths 8,16,64]
                                       [--model-widths 4,8,16,64] [--ends-kernels]
                                       [--dispatched] [--classed] [--solver-option KEY=VALUE ...]

On the bench's population (the training scenario, fixed plant mode, Algorithm 1 over
(threshold, expanded horizon) drawn with seed 0), one device: ``--lanes`` lanes start
their episodes and the jit-compiled, vmapped pass of :mod:`vhmpc_jax.loop.pool` (one
interior-point iteration in every lane, the end of a control step where a solve ends)
runs ``--passes`` times inside one program (a while loop, :func:`in_program`: what the
pool pays, without Python's dispatch of each call, which ``--dispatched`` prints beside
it; docs/speed.md, "Timing inside the program"); the best of three such runs is
reported per pass, and with ``--classed`` the same for the pass in the evaluator's two
horizon classes. With
``--breakdown``, a ``jax.profiler`` trace of 10 further passes is summed by the loop (XLA
while loop: the stage-wise scans, the inertia correction's recursions) or top-level code
each kernel belongs to, with how many of the loops XLA compiled as one call, and the share
of the kernels that evaluate sin or cos is printed (docs/jax.md: XLA recomputed them
inside fused stage Hessians). With ``--parts``, the interior-point iteration alone is
timed too (the rest of a pass is the ends of control steps, at most: the iteration
alone never ends a step, so its lanes stay in their first solves, converged after the
first passes, and it leaves out the corrections and trial points of later iterations). With ``--inertia``, the
passes are replayed and each counts its busy lanes whose Newton system is indefinite (the
ones that need the inertia correction, which :func:`vhmpc_jax.loop.pool._advance_lanes`
gathers into ``pool.correction_width`` lanes). With ``--trials``, likewise the busy lanes
whose line search's first trial point does not decrease the merit (the ones in which the
pool evaluates the other trial points, :func:`vhmpc_jax.loop.pool.other_trials`).
With ``--correction-widths 1,2,4,8``, the inertia correction alone
(:func:`jaxmpc.corrected_gains`, vmapped) is timed on the first Newton systems of that
many of the lanes, the widths in turn, three rounds (what one round of
:func:`vhmpc_jax.loop.pool.corrected` costs at each width; docs/jax.md, "The inertia
correction in fewer lanes"). With ``--ends-widths 8,16,64``, likewise the ends of control
steps alone (:func:`vhmpc_jax.loop.pool._end_step`, vmapped, every lane ending) on that
many lanes at their episodes' start, and with ``--model-widths 4,8,16,64`` an
iteration's first part alone (:func:`jaxmpc._linearized`: the model at the iterate, the
end test and μ; docs/speed.md, "Ending converged solves first"). With ``--ends-kernels``,
the ends of control steps alone are compiled for ``--lanes`` lanes and their kernels
counted by kind (XLA's top-level instructions: fusions, copies and the rest), with the
fusions that compute no more than a select or a copy (what a lane's ``pick`` would cost
where XLA did not fuse it into the value's producer). With ``--compare-trig``, the pass is
compiled a second time with ``jnp.sin``/``jnp.cos`` (XLA's calls of the C library) in
place of :mod:`vhmpc_jax.trig`'s, and the two are timed in turn, three times each, in the
one process (docs/speed.md, "Sine and cosine").
Each pass timing also prints the iterate's float type and how many control steps the
lanes ended over the last timed run. With ``--float32``, ``jax_enable_x64`` is turned off
first, so the pass is traced in float32 (twice the elements per vector): a probe, since
the interior point needs float64 to converge (docs/speed.md, "Large batches").
``--solver-option`` sets :class:`jaxmpc.Options` fields as the bench's does. Run it under
``taskset -c 0`` to see one device on one core, as the bench's two devices share two. A
diagnostic, not a test: it prints what it measures.
"""

from __future__ import annotations

import argparse
import collections
import contextlib
import dataclasses
import gzip
import json
import re
import tempfile
import time
from pathlib import Path

import jax
import jax.numpy as jnp

from vhmpc_jax import bench
from vhmpc_jax.loop import batched, pool
from vhmpc_jax.solvers import jaxmpc


def lanes_of(robot, train, lanes: int, seed: int = 0):
    """Episode parameters of ``lanes`` individuals drawn as the bench draws them."""
    params = bench.population_params(robot, train, bench.draw_population(lanes, seed))
    return jax.device_put(params, jax.devices()[0])


def owners(hlo: str) -> tuple[dict, dict]:
    """(instruction → the computation holding it, while body → its while instruction and
    carry shapes)."""
    owner, body_of, cur = {}, {}, None
    for line in hlo.splitlines():
        m = re.match(r"^%?([\w.\-]+) .*\{$", line)
        if m and not line.startswith(" "):
            cur = m.group(1)
            continue
        m = re.match(r"\s+(?:ROOT )?%?([\w.\-]+) = ", line)
        if m and cur:
            owner[m.group(1)] = cur
        m = re.match(r"\s+(?:ROOT )?%?([\w.\-]+) = .* while\(.*body=%?([\w.\-]+)", line)
        if m:  # named by its carry's first shapes (a Riccati recursion carries (…, 3, 3))
            shapes = " ".join(re.findall(r"f64\[[\d,]*\]", line)[:3])
            body_of[m.group(2)] = f"{m.group(1)}: {shapes}"
    return owner, body_of


def breakdown(fn, args, hlo: str, calls: int = 10) -> tuple[list[tuple[str, float, float]], float]:
    """(computation, µs per call, kernels per call) from a profiler trace, largest first,
    and the µs per call of the kernels that evaluate sin or cos (:func:`trig_kernels`)."""
    with tempfile.TemporaryDirectory() as d:
        jax.profiler.start_trace(d)
        for _ in range(calls):
            args = (args[0], jax.block_until_ready(fn(*args)[0]))
        jax.profiler.stop_trace()
        (path,) = Path(d).glob("**/*.trace.json.gz")
        events = json.loads(gzip.decompress(path.read_bytes()))["traceEvents"]
    skip = ("$", "ThunkExecutor", "PjitFunction", "CommonPjRt", "while", "end:")
    owner, body_of = owners(hlo)
    time_of, count_of = collections.Counter(), collections.Counter()
    for e in events:
        if e.get("ph") == "X" and not e["name"].startswith(skip):
            o = owner.get(e["name"], "?")
            o = f"loop {body_of[o]}" if o in body_of else o
            time_of[o] += e["dur"]
            count_of[o] += 1
    rows = [(o, t / calls, count_of[o] / calls) for o, t in time_of.most_common()]
    trig_names = trig_kernels(hlo)
    trig = sum(e["dur"] for e in events if e.get("ph") == "X" and e["name"] in trig_names)
    return rows, trig / calls


def small_calls(hlo: str) -> int:
    """How many while loops XLA compiled as one call (its ``xla_cpu_small_call``s: the
    loops under the threshold vhmpc_jax/__init__.py sets, docs/jax.md)."""
    return hlo.count('xla_cpu_small_call="true"')


def trig_kernels(hlo: str) -> set[str]:
    """The fusions whose fused computation evaluates a sine or cosine."""
    bodies = {c.split(" ", 1)[0].lstrip("%"): c for c in re.split(r"\n(?=\S)", hlo)}
    out = set()
    for m in re.finditer(r"%?([\w.\-]+) = \S+ fusion\(.*calls=%?([\w.\-]+)", hlo):
        if re.search(r" (sine|cosine)\(", bodies.get(m.group(2), "")):
            out.add(m.group(1))
    return out


def in_program(fn, feed):
    """A jitted ``(args, trips) -> args``: ``fn(*args)`` called ``trips`` times in a while
    loop inside one program, each call's arguments ``feed(args, out)`` from the last call's
    (so that XLA cannot hoist the call out of the loop). Timing calls this way leaves out
    what dispatching each call from Python costs (about 0.1 ms for a pass's some hundred
    arrays, more than most of its parts: docs/speed.md, "Timing inside the program"),
    which the pool, one program, never pays."""

    def run(args, trips):
        def body(c):
            i, a = c
            return i + 1, feed(a, fn(*a))

        return jax.lax.while_loop(lambda c: c[0] < trips, body, (jnp.int32(0), args))[1]

    return jax.jit(run)


def seconds_per_call(looped, args, calls: int) -> float:
    """Seconds per call of ``looped`` (:func:`in_program`): the time of ``calls`` + 1 calls
    less that of one, over ``calls`` (the program's own start and its transfers cancel)."""
    times = []
    for trips in (1, calls + 1):
        t0 = time.perf_counter()
        jax.block_until_ready(looped(args, jnp.int32(trips)))
        times.append(time.perf_counter() - t0)
    return (times[1] - times[0]) / calls


def nudged(x, out):
    """``x`` plus 1e-300 times the first element of each floating array of ``out``: a
    dependence of the next call's arguments on this call's result that changes nothing."""
    firsts = [jnp.ravel(a)[0] for a in jax.tree.leaves(out) if jnp.issubdtype(a.dtype, jnp.floating)]
    return x + 1e-300 * sum(firsts)


def per_pass(fn, p, lanes0, passes: int):
    """(Seconds per call of ``fn(p, lanes) -> (lanes, ...)``, ``passes`` calls in a row from
    ``lanes0`` inside one program (:func:`in_program`), the best of three runs (after one
    that compiles); the lanes after ``passes`` calls)."""
    looped = in_program(fn, lambda a, out: (a[0], out[0]))
    args = (p, lanes0)
    jax.block_until_ready(looped(args, jnp.int32(1)))
    best = min(seconds_per_call(looped, args, passes) for _ in range(3))
    return best, looped(args, jnp.int32(passes))[1]


def per_pass_dispatched(fn, p, lanes0, passes: int) -> float:
    """Seconds per call of ``fn(p, lanes) -> (lanes, ...)`` called from Python ``passes``
    times in a row, the best of three runs: how this module timed a pass before
    2026-12-24's fifth session (``--dispatched`` prints it beside :func:`per_pass`)."""
    jax.block_until_ready(fn(p, lanes0))
    best = float("inf")
    for _ in range(3):
        lanes = lanes0
        t0 = time.perf_counter()
        for _ in range(passes):
            lanes = fn(p, lanes)[0]
        jax.block_until_ready(lanes)
        best = min(best, (time.perf_counter() - t0) / passes)
    return best


@contextlib.contextmanager
def libm_trig():
    """Within: the JAX parts trace sin and cos as ``jnp.sin``/``jnp.cos`` (XLA's per-element
    calls of the C library), as before :mod:`vhmpc_jax.trig`, for timing the two side by side."""
    saved = jaxmpc.OPS, batched.OPS
    jaxmpc.OPS = batched.OPS = dataclasses.replace(saved[0], sin=jnp.sin, cos=jnp.cos)
    try:
        with jaxmpc.fresh_traces():  # the jitted rollout traced anew, with these functions
            yield
    finally:
        jaxmpc.OPS, batched.OPS = saved


def compare_trig(passes, libm_passes, p, lanes0, n: int, rounds: int = 3):
    """Seconds per pass of the two jitted passes (the second compiled under :func:`libm_trig`),
    each timed ``rounds`` times in turn on the same lanes: ([polynomial], [libm])."""
    with libm_trig():
        jax.block_until_ready(libm_passes(p, lanes0))
    times = ([], [])
    for _ in range(rounds):
        for fn, out in zip((passes, libm_passes), times, strict=True):
            out.append(per_pass(fn, p, lanes0, n)[0])
    return times


def in_turn(fn, args_of, widths: list[int], feed, calls: int = 300, rounds: int = 3) -> dict:
    """{width: [µs per call, one per round]} of ``fn(*args_of(width))`` called inside one
    program (:func:`in_program` with ``feed``), the widths in turn, ``rounds`` times, after
    one run each that compiles."""
    looped = in_program(fn, feed)
    args = {w: args_of(w) for w in widths}
    for w in widths:
        jax.block_until_ready(looped(args[w], jnp.int32(1)))
    out = {w: [] for w in widths}
    for _ in range(rounds):
        for w in widths:
            out[w].append(seconds_per_call(looped, args[w], calls) * 1e6)
    return out


def correction_rounds(robot, st, p, lanes0, widths: list[int]) -> dict:
    """:func:`in_turn` of the inertia correction alone, vmapped over the first ``width``
    lanes' Newton systems at their first iterate."""
    lin, sys = jax.jit(jax.vmap(lambda p, ln: pool._lane_system(robot, st, p, ln)))(p, lanes0)
    sm = lin.model
    system = (sm.A, sm.B, sys.Q, sys.q, sm.HN, sm.gN)
    every = jax.jit(jax.vmap(lambda *a: jaxmpc.corrected_gains(st.solver, *a)))
    return in_turn(
        every,
        lambda w: jax.tree.map(lambda a: a[:w], system),
        widths,
        lambda a, out: (*a[:2], nudged(a[2], out), *a[3:]),
    )


def model_rounds(robot, st, p, lanes0, widths: list[int]) -> dict:
    """:func:`in_turn` of an iteration's first part alone (:func:`jaxmpc._linearized`: the
    model at the iterate, the end test and μ), vmapped over the first ``width`` lanes at
    their first iterate."""

    def first_part(p, ln):
        return jaxmpc._linearized(pool._problem(batched.Loop(robot, st, p), ln.c, ln.q), ln.it)

    first = jax.jit(jax.vmap(first_part))
    return in_turn(
        first,
        lambda w: jax.tree.map(lambda a: a[:w], (p, lanes0)),
        widths,
        lambda a, out: (a[0], a[1]._replace(it=a[1].it._replace(u=nudged(a[1].it.u, out)))),
    )


def ends_alone(robot, st):
    """The ends of control steps alone (:func:`vhmpc_jax.loop.pool._end_step`), vmapped
    over lanes and jitted: ``(p, lanes, solved) -> ...``."""
    return jax.jit(jax.vmap(lambda p, ln, s: pool._end_step(robot, st, p, ln, s)))


def ends_rounds(robot, st, p, lanes0, widths: list[int]) -> dict:
    """:func:`in_turn` of the ends of control steps alone, vmapped over the first
    ``width`` lanes with every one ending."""
    return in_turn(
        ends_alone(robot, st),
        lambda w: (*jax.tree.map(lambda a: a[:w], (p, lanes0)), jnp.ones(w, bool)),
        widths,
        lambda a, out: (a[0], out[0], a[2]),  # every lane's next step ends in turn
    )


TRIVIAL = frozenset(
    {"parameter", "constant", "broadcast", "reshape", "bitcast", "select", "copy", "transpose"}
)


def kernel_counts(hlo: str) -> tuple[collections.Counter, list[str]]:
    """(The entry computation's instructions by opcode, parameters and the result tuple
    left out; the fusions among them whose fused computation holds nothing but
    :data:`TRIVIAL` instructions: a select, a copy or a transpose of their operands)."""
    blocks = {b.split(" ", 1)[0].lstrip("%"): b for b in re.split(r"\n(?=\S)", hlo)}
    entry = next(b for b in blocks.values() if b.startswith("ENTRY"))
    ops, trivial = collections.Counter(), []
    for line in entry.splitlines()[1:]:
        m = re.match(r"\s+%?([\w.\-]+) = .*? ([a-z\-]+)\(", line)
        if not m or m.group(2) in ("parameter", "tuple", "get-tuple-element", "constant"):
            continue
        ops[m.group(2)] += 1
        called = re.search(r"calls=%?([\w.\-]+)", line)
        if m.group(2) == "fusion" and called:
            kinds = set(re.findall(r"= \S+ ([a-z\-]+)\(", blocks.get(called.group(1), "")))
            if kinds <= TRIVIAL:
                trivial.append(m.group(1))
    return ops, trivial


def ends_kernels(robot, st, p, lanes0) -> str:
    """:func:`kernel_counts` of the ends of control steps alone, every lane ending, as a line."""
    L = lanes0.busy.shape[0]
    ops, trivial = kernel_counts(
        ends_alone(robot, st).lower(p, lanes0, jnp.ones(L, bool)).compile().as_text()
    )
    kinds = ", ".join(f"{k} {n}" for k, n in ops.most_common())
    return (
        f"  ends of steps alone in {L} lanes: {sum(ops.values())} kernels ({kinds}); "
        f"of the fusions, {len(trivial)} only select, copy or transpose ({', '.join(trivial)}); "
        f"a lane holds {len(jax.tree.leaves(lanes0))} arrays"
    )


def parse_widths(ap, flag: str, text: str, lanes: int) -> list[int]:
    """``flag``'s comma-separated widths, each from 1 to ``lanes`` (else the parser's error)."""
    ws = [int(t) for t in text.split(",")]
    if max(ws) > lanes or min(ws) < 1:
        ap.error(f"{flag} {text}: expected widths from 1 to --lanes ({lanes})")
    return ws


def print_by_width(what: str, rounds: dict) -> None:
    """Each width's rounds (:func:`in_turn`) as ``what``."""
    for w, us in rounds.items():
        print(
            f"  {what} in {w} lanes: {', '.join(f'{t:.1f}' for t in us)} µs "
            f"per call (best {min(us):.1f}, {min(us) / w:.2f} per lane)",
            flush=True,
        )


def iterations_only(robot, st):
    """A pass without the ends of steps: the interior-point iteration in every lane, as the
    pass runs it (:func:`pool._advance_lanes`; a lane whose solve has ended iterates on,
    frozen, and needs no inertia correction)."""

    if st.solver.linear_solver == "riccati":
        return jax.jit(lambda p, lane: pool._advance_lanes(robot, st, p, lane))
    return jax.jit(jax.vmap(lambda p, lane: pool._advance(robot, st, p, lane), axis_name=batched.BATCH_AXIS))


def inertia_counts(robot, st, p, lanes0, passes: int):
    """Per pass from ``lanes0``: the number of busy lanes whose Newton system is indefinite."""

    def indefinite(p, ln):
        return ln.busy & ~pool._lane_system(robot, st, p, ln)[1].definite

    return replayed_counts(robot, st, jax.vmap(indefinite), p, lanes0, passes)


def replayed_counts(robot, st, flags, p, lanes0, passes: int):
    """Per pass from ``lanes0``: how many lanes ``flags(p, lanes)`` (L,) marks, the pool's
    passes run in between."""
    marked = jax.jit(flags)
    step = jax.jit(lambda p, lane: pool._pass(robot, st, p, lane)[0])
    lanes, out = lanes0, []
    for _ in range(passes):
        out.append(int(jnp.sum(marked(p, lanes))))
        lanes = step(p, lanes)
    return out


def first_trial_counts(robot, st, p, lanes0, passes: int):
    """Per pass from ``lanes0``: the number of busy lanes, not yet converged, whose line
    search's first trial point does not decrease the merit (the ones in which the pool
    evaluates the others, :func:`vhmpc_jax.loop.pool.other_trials`)."""

    def rejected(p, ln):
        pb = pool._problem(pool.Loop(robot, st, p), ln.c, ln.q)
        lin = jaxmpc._linearized(pb, ln.it)
        it = jaxmpc.at_duals(ln.it, lin)
        step = pb.step(lin.model, lin.gu, it.u, it.s, it.z, lin.mu)
        tr = jaxmpc._trial(pb, it, lin, step)
        m = jaxmpc._candidate(pb, it, lin.mu, tr, st.solver.alphas[0])[2]
        return ln.busy & ~lin.done & ~jaxmpc.first_accepted(m[None], tr.m0)

    return replayed_counts(robot, st, jax.vmap(rejected, axis_name=batched.BATCH_AXIS), p, lanes0, passes)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(
        prog="python -m experiments.profile_pool", description=__doc__.splitlines()[0]
    )
    ap.add_argument("--lanes", default="8,16", help="comma-separated lane counts")
    ap.add_argument("--passes", type=int, default=600, help="passes per timed run (from the episodes' start)")
    ap.add_argument("--breakdown", action="store_true", help="also sum a profiler trace by loop")
    ap.add_argument(
        "--parts",
        action="store_true",
        help="also time the interior-point iteration without the ends of steps",
    )
    ap.add_argument(
        "--inertia", action="store_true", help="also count each pass's lanes with an indefinite system"
    )
    ap.add_argument(
        "--trials",
        action="store_true",
        help="also count each pass's lanes whose first line-search trial point is rejected",
    )
    ap.add_argument(
        "--correction-widths",
        default="",
        metavar="W1,W2,...",
        help="also time the inertia correction alone at these widths (at most --lanes)",
    )
    ap.add_argument(
        "--ends-widths",
        default="",
        metavar="W1,W2,...",
        help="also time the ends of control steps alone at these widths (at most --lanes)",
    )
    ap.add_argument(
        "--model-widths",
        default="",
        metavar="W1,W2,...",
        help="also time an iteration's first part alone (the model at the iterate, the end test, "
        "mu) at these widths (at most --lanes)",
    )
    ap.add_argument(
        "--ends-kernels",
        action="store_true",
        help="also count the kernels of the ends of control steps alone, compiled for --lanes",
    )
    ap.add_argument(
        "--compare-trig",
        action="store_true",
        help="also time the pass with jnp.sin/jnp.cos (the C library's) in turn with this one",
    )
    ap.add_argument(
        "--dispatched",
        action="store_true",
        help="also time the pass called from Python pass by pass (how passes were timed before "
        "2026-12-24's fifth session)",
    )
    ap.add_argument(
        "--classed",
        action="store_true",
        help="also time the pass in the evaluator's two horizon classes split by pool.CLASS_SHARES",
    )
    bench.add_solver_option(ap)
    ap.add_argument(
        "--float32",
        action="store_true",
        help="trace everything in float32 (jax_enable_x64 off; a probe of the vector width, not a "
        "solver to run: its solves need float64 to reach the tolerance)",
    )
    args = ap.parse_args(argv)
    if args.float32:
        jax.config.update("jax_enable_x64", False)
    robot, train, st = bench.command_training_setup(ap, args.solver_option, batch_axis=batched.BATCH_AXIS)
    for L in (int(t) for t in args.lanes.split(",")):
        p = lanes_of(robot, train, L)
        lanes0 = jax.jit(jax.vmap(lambda p, e: pool._start(robot, st, p, e)))(p, jnp.arange(L))
        passes = jax.jit(lambda p, lane: pool._pass(robot, st, p, lane))
        best, lanes = per_pass(passes, p, lanes0, args.passes)
        floats = (x for x in jax.tree.leaves(lanes) if jnp.issubdtype(x.dtype, jnp.floating))
        kinds = sorted({str(x.dtype) for x in floats})
        print(
            f"{L} lanes: {best * 1e3:.3f} ms per pass, {best / L * 1e6:.1f} µs per lane "
            f"({', '.join(kinds)}; control steps ended in the last run: "
            f"{int(jnp.sum(lanes.c.steps - lanes0.c.steps))})",
            flush=True,
        )
        if args.dispatched:
            each = per_pass_dispatched(passes, p, lanes0, args.passes)
            print(f"  called from Python pass by pass: {each * 1e3:.3f} ms per pass", flush=True)
        if args.classed:
            lengths = (robot.horizon_min, st.n_max)
            regions = pool._regions(pool.class_widths(L, 2, pool.CLASS_SHARES))
            classed = jax.jit(lambda p, lane, r=regions, n=lengths: pool._pass(robot, st, p, lane, r, n))
            each = per_pass(classed, p, lanes0, args.passes)[0]
            widths = ", ".join(f"{b - a} of horizon {n}" for (a, b), n in zip(regions, lengths, strict=True))
            print(f"  in horizon classes ({widths} lanes): {each * 1e3:.3f} ms per pass", flush=True)
        if args.compare_trig:
            libm = jax.jit(lambda p, lane: pool._pass(robot, st, p, lane))
            poly, base = compare_trig(passes, libm, p, lanes0, args.passes)
            print(
                f"  in turn, ms per pass: vhmpc_jax.trig {', '.join(f'{t * 1e3:.3f}' for t in poly)}; "
                f"jnp.sin/jnp.cos {', '.join(f'{t * 1e3:.3f}' for t in base)}; best against best "
                f"{min(poly) / min(base):.3f}",
                flush=True,
            )
        if args.parts:
            alone, still = per_pass(iterations_only(robot, st), p, lanes0, args.passes)
            print(
                f"  the interior-point iteration alone: {alone * 1e3:.3f} ms per pass; the ends of "
                f"steps (solution, Algorithm 1, warm start, first iterate): {(best - alone) * 1e3:.3f} ms "
                f"({(best - alone) / best:.0%}), at most: the iteration alone never ends a step, and "
                f"{int(jnp.sum(still.it.done))} of its {L} lanes had converged by its last pass (a "
                "converged lane needs no inertia correction and no further trial points)",
                flush=True,
            )
        for flag, text, rounds, what in (
            ("--correction-widths", args.correction_widths, correction_rounds, "inertia correction alone"),
            ("--ends-widths", args.ends_widths, ends_rounds, "ends of steps alone"),
            ("--model-widths", args.model_widths, model_rounds, "iteration's first part alone"),
        ):
            if text:
                print_by_width(what, rounds(robot, st, p, lanes0, parse_widths(ap, flag, text, L)))
        if args.ends_kernels:
            print(ends_kernels(robot, st, p, lanes0), flush=True)
        if args.inertia:
            counts = inertia_counts(robot, st, p, lanes0, args.passes)
            width = pool.correction_width(L)
            some = [c for c in counts if c]
            print(
                f"  indefinite systems: {sum(counts) / (L * len(counts)):.1%} of the lane-iterations; "
                f"passes with any {len(some) / len(counts):.0%}, of them with at most {width} "
                f"(the correction's width) {sum(c <= width for c in some) / max(len(some), 1):.0%}; "
                f"passes by count {collections.Counter(counts).most_common()}",
                flush=True,
            )
        if args.trials:
            counts = first_trial_counts(robot, st, p, lanes0, args.passes)
            busy = sum(counts)
            print(
                f"  first trial point rejected: {busy} of {L * len(counts)} lane-iterations "
                f"({busy / (L * len(counts)):.2%}); passes with any {sum(c > 0 for c in counts)} of "
                f"{len(counts)}, at most {max(counts)} lanes in one",
                flush=True,
            )
        if args.breakdown:
            hlo = passes.lower(p, lanes).compile().as_text()
            loops = hlo.count(" while(")
            print(f"  {small_calls(hlo)} of the pass's {loops} loops compiled as one call", flush=True)
            rows, trig = breakdown(passes, (p, lanes), hlo)
            for name, us, kernels in rows[:12]:
                print(f"  {name[:70]:70s} {us:8.1f} µs per pass (traced), {kernels:5.0f} kernels")
            total = sum(us for _, us, _ in rows)
            print(f"  kernels evaluating sin/cos: {trig:.1f} of {total:.1f} µs per pass (traced)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
