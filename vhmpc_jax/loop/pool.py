"""Closed loops without lockstep: lanes that each advance their own episode one interior-point
iteration at a time, and take the next waiting episode when theirs ends.

Under ``vmap`` the batched loop (:func:`vhmpc_jax.loop.batched.episode`) runs every
member's control step together: each step's solve runs as many iterations as the batch's
slowest member needs (vmap of a while loop), and the batch runs until its last episode
ends. Here the unit of work is one iteration. Each lane holds one episode's closed loop
(:class:`~vhmpc_jax.loop.batched.Carry`), the problem of its current control step and
the solver's iterate; every pass of the pool's loop takes one interior-point iteration in
every lane. A lane whose solve has ended (``jaxmpc`` Options' monotone rule: converged,
stalled at the final μ, or the iteration budget) finishes that control step and starts
the next one's solve in the same pass (:class:`~vhmpc_jax.loop.batched.Loop`'s halves,
shared with the batched loop), and a lane whose episode has ended loads the next waiting
one. The work of E episodes over L lanes is then about their total iterations / L, not
L × (the sum over steps of the slowest member's iterations).

Each episode computes exactly what :func:`~vhmpc_jax.loop.batched.episode` computes for
it (the same steps, warm starts and iterations; ``tests/test_jax.py`` compares the two);
the records of steps that did not solve are zero. Forward only: the batched loop's scan
is the one reverse-mode autodiff goes through. On several devices the episodes and the
lanes are split evenly between them (``jax.shard_map``), each device a pool of its own.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from vhmpc_jax.config import RobotConfig
from vhmpc_jax.loop.batched import (
    BATCH_AXIS,
    Carry,
    EpisodeParams,
    Loop,
    Static,
    StepProblem,
    Trace,
    pad_batch,
    trace_of,
)
from vhmpc_jax.solvers import jaxmpc

DEVICE_AXIS = "devices"
# The default narrowing (widths): once, by 8 (at least one lane per device; every width
# compiles a pass of its own). On this CPU 16 lanes per device, then 2, measured best
# (docs/jax.md).
NARROW_FACTOR = 8
NARROW_FLOOR = 1
NARROW_LEVELS = 2
CPU_LANES = 16  # lanes per device on a CPU


class Lane(NamedTuple):
    """One lane: its episode's loop, the current step's problem and the solver's iterate."""

    c: Carry
    q: StepProblem
    it: jaxmpc._State
    count: jax.Array  # iterations of the current solve
    busy: jax.Array  # holds an unfinished episode
    ep: jax.Array  # the episode's index in the pool's input


def _problem(loop: Loop, c: Carry, q: StepProblem) -> jaxmpc._Problem:
    return jaxmpc._Problem(loop.w, loop.obs, c.x, loop.p.goal, q.n_solver, loop.st.solver, loop.st.n_max)


def _start(robot: RobotConfig, st: Static, p: EpisodeParams, ep) -> Lane:
    """A lane at the start of episode ``ep`` (params ``p``): its first step prepared."""
    loop = Loop(robot, st, p)
    c = loop.init()
    q = loop.prepare(c)
    it = jaxmpc._start(_problem(loop, c, q), q.Ug, q.lam_g, c.has_prev, loop.box_duals(q))
    return Lane(c, q, it, jnp.asarray(0), jnp.asarray(True), jnp.asarray(ep, jnp.int32))


def _pass(robot: RobotConfig, st: Static, p: EpisodeParams, lane: Lane):
    """One interior-point iteration in a lane, and the end of its step (or episode) if the
    solve has ended: (lane, the step's record and its row or −1 where no step ended, whether
    the episode ended, its final carry (meaningful only there))."""
    loop = Loop(robot, st, p)
    pb = _problem(loop, lane.c, lane.q)
    it = jaxmpc._iteration(pb, lane.it)[0]
    count = lane.count + 1
    solved = it.done | (count >= st.solver.iters)
    sol = jaxmpc._solution(pb, it.u, it.z, count)
    moves = ~lane.q.solve_now | solved  # this control step ends in this pass
    c_a, rec = loop.finish(lane.c, lane.q, sol)
    q_b = loop.prepare(c_a)
    c_end, _ = loop.finish(c_a, q_b, sol)  # the end flags, where q_b does not solve
    # S control steps taken: the episode stops there without a goal check, as the batched
    # loop's S bodies do (it counts as a timeout)
    capped = lane.q.solve_now & (c_a.steps >= st.steps)
    over = lane.busy & moves & (capped | ~q_b.solve_now)
    final = jax.tree.map(lambda a, b: jnp.where(capped, a, b), c_a, c_end)
    it_b = jaxmpc._start(_problem(loop, c_a, q_b), q_b.Ug, q_b.lam_g, c_a.has_prev, loop.box_duals(q_b))

    def pick(new, old):
        return jax.tree.map(lambda a, b: jnp.where(moves, a, b), new, old)

    nxt = Lane(
        pick(c_a, lane.c),
        pick(q_b, lane.q),
        pick(it_b, it),
        jnp.where(moves, 0, count),
        lane.busy & ~over,
        lane.ep,
    )
    row = jnp.where(lane.busy & lane.q.solve_now & solved, lane.c.steps, -1)
    return nxt, rec, row, over, final


def widths(
    lanes: int, factor: int = NARROW_FACTOR, floor: int = NARROW_FLOOR, levels: int = NARROW_LEVELS
) -> tuple[int, ...]:
    """The pool's widths from ``lanes``: each next one ``factor`` times narrower, down to
    ``floor``, at most ``levels`` of them (each compiles a pass of its own). By default
    ``widths(16) == (16, 2)``, ``widths(4096) == (4096, 512)``; ``factor`` 1 or ``lanes`` <
    ``factor`` · ``floor``: no narrowing."""
    if min(lanes, factor, floor, levels) < 1:
        raise ValueError(
            f"pool widths: lanes {lanes}, factor {factor}, floor {floor}, levels {levels}: expected ≥ 1 each"
        )
    out = [lanes]
    while len(out) < levels and factor > 1 and out[-1] // factor >= floor:
        out.append(out[-1] // factor)
    return tuple(out)


def as_widths(lanes: int | tuple[int, ...]) -> tuple[int, ...]:
    """``lanes`` as a tuple of widths: one width ≥ 1, or positive decreasing widths
    (a ValueError names the value otherwise)."""
    ws = (lanes,) if isinstance(lanes, int) else tuple(lanes)
    if not ws or min(ws) < 1 or any(b >= a for a, b in zip(ws, ws[1:], strict=False)):
        raise ValueError(f"pool lanes {lanes!r}: expected a width ≥ 1 or positive, decreasing widths")
    return ws


def run_pool(
    robot: RobotConfig, st: Static, params: EpisodeParams, lanes: int | tuple[int, ...], valid=None
) -> Trace:
    """E episodes (params with a leading axis E) through ``lanes`` lanes: their Traces (E, ...).

    ``lanes``: a width, or decreasing widths (:func:`widths`): once no episode waits and
    at most the next width's lanes are busy, the busy lanes move, as they are, into a pool
    that narrow (a pass costs about a fixed part plus a part per lane, so the long
    episodes that end a run cost less in a narrow pool; docs/jax.md). ``valid`` (E,)
    bool: the episodes to run (the others are padding: never loaded, their records zero);
    all by default."""
    st = st._replace(solver=st.solver._replace(batch_axis=BATCH_AXIS))
    if st.solver.differentiable:
        raise ValueError("run_pool: Options.differentiable is for the batched loop's scan (reverse mode)")
    E = params.start.shape[0]
    ws = as_widths(lanes)
    L = min(ws[0], E)
    ws = (L, *(w for w in ws[1:] if w < L))
    valid = jnp.ones(E, bool) if valid is None else valid
    queue = jnp.nonzero(valid, size=E, fill_value=E)[0]  # the episodes to run, in order
    waiting = jnp.sum(valid)
    take = lambda idx: jax.tree.map(lambda a: a[idx], params)  # noqa: E731
    start = jax.vmap(lambda p, e: _start(robot, st, p, e))
    passes = jax.vmap(lambda p, lane: _pass(robot, st, p, lane), axis_name=BATCH_AXIS)
    first = take(jnp.arange(1))
    _, rec0, _, _, carry0 = jax.eval_shape(lambda p: passes(p, start(p, jnp.arange(1))), first)
    rec0, carry0 = (
        jax.tree.map(lambda a: jax.ShapeDtypeStruct(a.shape[1:], a.dtype), t) for t in (rec0, carry0)
    )
    bufs = jax.tree.map(lambda r: jnp.zeros((E, st.steps, *r.shape), r.dtype), rec0)
    finals = jax.tree.map(lambda r: jnp.zeros((E, *r.shape), r.dtype), carry0)
    first_eps = jnp.minimum(queue[:L], E - 1)
    lane_p = take(first_eps)
    lanes0 = start(lane_p, first_eps)
    lanes0 = lanes0._replace(busy=jnp.arange(L) < waiting)
    state = (lanes0, lane_p, jnp.minimum(waiting, L), bufs, finals)

    def body(state):
        lane, lane_p, nxt, bufs, finals = state
        lane, rec, row, over, final = passes(lane_p, lane)
        ep_rec = jnp.where(row >= 0, lane.ep, E)  # E: out of bounds, dropped
        bufs = jax.tree.map(lambda b, r: b.at[ep_rec, jnp.maximum(row, 0)].set(r, mode="drop"), bufs, rec)
        finals = jax.tree.map(
            lambda f, v: f.at[jnp.where(over, lane.ep, E)].set(v, mode="drop"), finals, final
        )
        # idle lanes take the next waiting episodes, in lane order
        need = ~lane.busy
        pos = nxt + jnp.cumsum(need) - 1
        load = need & (pos < waiting)
        cand = jnp.minimum(queue[jnp.clip(pos, 0, E - 1)], E - 1)

        def loaded(lane, lane_p):
            new_p = take(cand)
            fresh = start(new_p, cand)
            lane = jax.tree.map(lambda a, b: jnp.where(_b(load, a), a, b), fresh, lane)
            lane_p = jax.tree.map(lambda a, b: jnp.where(_b(load, a), a, b), new_p, lane_p)
            return lane, lane_p

        # a real branch (the pool is not under vmap): most passes load nothing, and
        # starting an episode (its first step: Algorithm 1, the warm start, the first
        # iterate) in every lane cost 0.11 ms beside a 1.45 ms pass of 16 lanes (one core,
        # a throwaway timing)
        lane, lane_p = jax.lax.cond(jnp.any(load), loaded, lambda a, b: (a, b), lane, lane_p)
        return lane, lane_p, nxt + jnp.sum(load), bufs, finals

    for i, width in enumerate(ws):
        if i > 0:
            # the busy lanes (at most `width` of them), in lane order, into a narrower pool
            keep = jnp.argsort(~state[0].busy, stable=True)[:width]
            state = (*jax.tree.map(lambda a, keep=keep: a[keep], state[:2]), *state[2:])
        after = ws[i + 1] if i + 1 < len(ws) else -1

        def going(s, after=after):
            lane, nxt = s[0], s[2]
            narrow = (nxt >= waiting) & (jnp.sum(lane.busy) <= after)
            return jnp.any(lane.busy) & ~narrow

        state = jax.lax.while_loop(going, body, state)
    _, _, _, bufs, finals = state
    return trace_of(bufs, finals)


def _b(mask, a):
    """``mask`` (L,) broadcast against ``a`` (L, ...)."""
    return mask.reshape(mask.shape + (1,) * (a.ndim - 1))


def pooled(robot: RobotConfig, st: Static, lanes: int | tuple[int, ...]):
    """(jitted ``run_pool(params, valid)`` over every device, device count): a device runs
    its share of the episodes (a contiguous block; their count must be a multiple of the
    device count) through ``lanes`` / devices lanes (each width of ``lanes``, for a
    narrowing pool: see :func:`run_pool`)."""
    devices = jax.devices()
    n = len(devices)
    ws = as_widths(lanes)
    if any(w % n for w in ws):
        raise ValueError(f"pool lanes {lanes}: expected widths that are multiples of the device count {n}")
    per = tuple(w // n for w in ws)
    fn = lambda p, v: run_pool(robot, st, p, per, v)  # noqa: E731
    if n == 1:
        return jax.jit(fn), 1
    mesh = jax.sharding.Mesh(np.array(devices), (DEVICE_AXIS,))
    spec = jax.sharding.PartitionSpec(DEVICE_AXIS)
    sm = jax.shard_map(fn, mesh=mesh, in_specs=(spec, spec), out_specs=spec, check_vma=False)
    return jax.jit(sm), n


def make_pool_runner(robot: RobotConfig, st: Static, lanes: int | tuple[int, ...]):
    """A jit-compiled function: batched EpisodeParams (E, ...) → Trace (E, ...), E episodes
    through ``lanes`` lanes over every device (:func:`pooled`); E is padded with copies of
    the last episode up to a multiple of the device count, and the padding dropped."""
    jitted, n_dev = pooled(robot, st, lanes)

    def run(params: EpisodeParams, count: int | None = None) -> Trace:
        """The Traces of the first ``count`` episodes (all by default; the others are
        padding that keeps the shape, and the compilation, and costs no lane time)."""
        e = params.start.shape[0]
        count = e if count is None else count
        params, pad = pad_batch(params, n_dev)
        # episode i to device i mod n, so that each device gets its share of the real ones
        E = e + pad
        order = np.arange(E).reshape(E // n_dev, n_dev).T.reshape(-1)
        inverse = np.argsort(order)
        params = jax.tree.map(lambda a: a[order], params)
        out = jitted(params, jnp.asarray(order < count))
        return jax.tree.map(lambda a: a[inverse][:count], out)

    run.jitted = jitted
    return run


def default_lanes(episodes: int) -> tuple[int, ...]:
    """The pool's widths over every device for ``episodes`` episodes: on a CPU 16 lanes per
    device, then 2 once no episode waits (:func:`widths`; measured best there, docs/jax.md),
    elsewhere a quarter of the episodes, narrowed the same way (not measured); each a
    multiple of the device count."""
    n = len(jax.devices())
    each = -(-episodes // n)
    per = CPU_LANES if jax.default_backend() == "cpu" else max(1, -(-episodes // (4 * n)))
    return tuple(n * w for w in widths(max(1, min(per, each))))
