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
The iteration's costliest rare part, the inertia correction of an indefinite Newton
system, runs only in the lanes that need it, gathered (:func:`_advance_lanes`).

With ``share`` (the tuner's evaluator, the bench), episodes that differ only in
Algorithm 1's parameters run the steps their horizon choices have in common once: they
run as groups that fork where their horizons part (:func:`run_pool`, docs/jax.md).
With ``classes``, the lanes are split into horizon classes whose lanes solve short
horizons on fewer stages than n_max (:func:`run_pool`, docs/jax.md); the evaluator uses
them where a device has many episodes (:func:`evaluator_layout`).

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

from vhmpc_jax import hosts
from vhmpc_jax.config import RobotConfig
from vhmpc_jax.loop.batched import (
    BATCH_AXIS,
    Carry,
    EpisodeParams,
    Loop,
    Static,
    StepProblem,
    Trace,
    batch_sharding,
    check_static,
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
# Lanes per device on a CPU: the power of two nearest a device's episodes / CPU_EPISODES_PER_LANE,
# between CPU_LANES and CPU_LANES_MAX (measured best at 500 and 2000 episodes: 32 and 64, docs/jax.md)
CPU_LANES = 16
CPU_LANES_MAX = 64
CPU_EPISODES_PER_LANE = 8
# The inertia correction runs in one lane in CORRECTION_SHARE of a pass's (_advance_lanes),
# in rounds of that many where more need it: 2 of 64 on a CPU. Its cost grows with its
# lanes (a round in 8 lanes costs about four times one in 1), and along the closed loops about
# 3 % of the lane-iterations need it (1.4 of 64 lanes per pass after the first); one in 8 (8 of
# 64) before 2026-12-21 (docs/speed.md, "The inertia correction in fewer lanes")
CORRECTION_SHARE = 32
# The ends of control steps run in ENDS_SHARE of a pass's lanes, at least ENDS_FLOOR, in
# rounds of that many where more end (_pass), in pools of at least ENDS_GATHER_MIN lanes a
# device; in every lane of a narrower one, where gathering them cost more than it saved
# (python -m experiments.pool_ab --variant ends: 0.904 of the wall time at batch 2000, 64
# lanes a device; 0.920 at batch 500, 34; 1.067 at batch 50, 16 then 2; docs/speed.md,
# "Timing inside the program")
ENDS_SHARE = 4
ENDS_FLOOR = 8
ENDS_GATHER_MIN = 32
# Lanes of a pool with horizon classes against one without (default_lanes): 1.0 since
# 2026-12-24 (on the family-26 EPYC, at 2,000 episodes 64 lanes per device ran 1.15-1.18x
# as fast as 96 on three populations, at 10,000 about 0.97x; 1.5 before, the best of the
# splits measured at 500 and 2000 episodes on 2026-12-18, with a pass that cost more per
# lane: docs/speed.md, "Large batches"). 17/16 since 2026-12-24's fifth session, with
# CLASS_SHARES 1.8:1 (68 lanes per device at 2000 episodes, 44 of horizon 2 and 24 of 20,
# against 43 and 21; 34 at 500, 22 and 12 against 21 and 11): once the ends of steps ran
# in gathered lanes the N = 20 class's lanes bound the run, and three more of them cost
# less than the passes they save (python -m experiments.pool_layouts, docs/speed.md,
# "Timing inside the program")
CLASS_LANES = 17 / 16
# Horizon classes by default (evaluator_layout) where a device has at least CLASS_EPISODES
# episodes, on a CPU: two classes, the robot's shortest horizon and n_max, with
# CLASS_SHARES of the lanes, at one width (no narrowing: each width compiles a pass of two
# iterations; narrowed, they compiled in 12-30 s more than the unclassed pool, over 60 s in
# a slow spell). At one width (CLASS_LANES 1.0), side by side against the unclassed pool on
# the bench's populations of seeds 0 and 1 (2026-12-24, docs/speed.md, "Large batches"):
# slower at 25 episodes per device (0.85x, 0.91x), faster at 100 (1.03x, 1.08x), 250, 500
# and 950 (1.05-1.26x). 1,000 from 2026-12-21 to 24, when the classes took 1.5 times the
# lanes and ran slower at 500 and 950 per device (docs/jax.md, "Horizon classes")
CLASS_EPISODES = 100
CLASS_SHARES = (1.8, 1.0)

# Which waiting episodes take idle lanes first (make_pool_runner's priority). A pool's run
# lasts at least as long as its longest episode's iterations, one after another; started
# late, a long one runs on in a narrow pool after the rest have ended. On the training
# scenario the longest episodes are those whose rule lengthens the horizon latest (the
# smallest thresholds: under about 0.35 m they end at the time limit, every other step a
# long solve): "rule" gives them the lanes first: a third fewer passes and 1.136x the
# episodes/s at batch 2000, 1.068x at 500, none at 50 (python -m experiments.pool_order,
# side by side; docs/jax.md).
PRIORITY = "rule"
PRIORITIES = ("rule", "deal")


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


def _start(robot: RobotConfig, st: Static, p: EpisodeParams, ep, c: Carry | None = None) -> Lane:
    """A lane at episode ``ep`` (params ``p``) from carry ``c`` (the episode's start by
    default): its next step prepared."""
    loop = Loop(robot, st, p)
    c = loop.init() if c is None else c
    q = loop.prepare(c)
    it = jaxmpc._start(_problem(loop, c, q), q.Ug, q.lam_g, c.has_prev, loop.box_duals(q), loop.grown(c, q))
    return Lane(c, q, it, jnp.asarray(0), jnp.asarray(True), jnp.asarray(ep, jnp.int32))


def _advance(robot: RobotConfig, st: Static, p: EpisodeParams, lane: Lane):
    """One interior-point iteration in a lane: (the lane with its new iterate and count,
    whether its solve has ended). Under ``vmap`` the inertia correction runs in every
    lane where one needs it (:func:`_advance_lanes` runs it only in those)."""
    loop = Loop(robot, st, p)
    it = jaxmpc._iteration(_problem(loop, lane.c, lane.q), lane.it)[0]
    count = lane.count + 1
    return lane._replace(it=it, count=count), it.done | (count >= st.solver.iters)


def correction_width(lanes: int) -> int:
    """How many of ``lanes`` lanes the inertia correction runs in at once (:func:`_advance_lanes`)."""
    return max(1, lanes // CORRECTION_SHARE)


def _lane_system(robot: RobotConfig, st: Static, p: EpisodeParams, lane: Lane):
    """A lane's iteration up to its Newton system: (:class:`jaxmpc.Linearized`,
    :class:`jaxmpc.RiccatiSystem`); ``~system.definite``: the system needs the inertia correction."""
    pb = _problem(Loop(robot, st, p), lane.c, lane.q)
    lin = jaxmpc._linearized(pb, lane.it)
    return lin, pb.riccati_system(lin.model, lin.gu, lane.it.s, lin.z, lin.mu)


def _advance_lanes(robot: RobotConfig, st: Static, p: EpisodeParams, lane: Lane):
    """One interior-point iteration in every lane (``p``, ``lane``: a leading axis L),
    as :func:`_advance` under ``vmap``, but the inertia correction of an indefinite
    system (:func:`jaxmpc.corrected_gains`: some 18 Riccati recursions) runs only in the
    busy lanes that need it, gathered into :func:`correction_width` lanes (in rounds of
    that many where more need it, :func:`corrected`). Along the bench's closed loops
    about 4 % of the lanes' iterations need it, so 16 lanes without the gathering ran
    it in some 40 % of the passes, at about the cost of the rest of the iteration each
    time (docs/jax.md). Likewise the line search's trial points after the first run only
    in the lanes whose first does not decrease the merit (:func:`other_trials`)."""
    opt = st.solver
    lin, sys = jax.vmap(lambda p, ln: _lane_system(robot, st, p, ln))(p, lane)
    lane = lane._replace(it=jaxmpc.at_duals(lane.it, lin))
    sm = lin.model
    system = (sm.A, sm.B, sys.Q, sys.q, sm.HN, sm.gN)
    need = lane.busy & ~sys.definite
    plain = (sys.K, sys.k)  # where no lane needs it: the test's gains, unused
    every = jax.vmap(lambda *a: jaxmpc.corrected_gains(opt, *a))
    Kc, kc = corrected(every, system, plain, need)

    def first(p, ln, lin, sys, Kc, kc):
        pb = _problem(Loop(robot, st, p), ln.c, ln.q)
        step = pb.riccati_finish(lin.model, lin.gu, ln.it.s, sys, Kc, kc)
        tr = jaxmpc._trial(pb, ln.it, lin, step)
        return tr, jaxmpc._candidate(pb, ln.it, lin.mu, tr, opt.alphas[0])

    tr, trial = jax.vmap(first)(p, lane, lin, sys, Kc, kc)
    if len(opt.alphas) > 1:
        # the other trial points only where the first does not decrease the merit (about
        # 4 in 10,000 of the lanes' iterations along the bench's closed loops:
        # experiments.profile_pool --trials): where it does, jaxmpc._chosen takes it and
        # reads no other (docs/speed.md, "The whole step first")
        need = lane.busy & ~lin.done & ~jaxmpc.first_accepted(trial[2][None], tr.m0)
        rest = jnp.asarray(opt.alphas[1:], lane.it.u.dtype)

        def others(p, ln, mu, tr):
            pb = _problem(Loop(robot, st, p), ln.c, ln.q)
            return jax.vmap(lambda a: jaxmpc._candidate(pb, ln.it, mu, tr, a))(rest)

        K = rest.shape[0]
        fill = (
            jnp.repeat(trial[0][:, None], K, axis=1),
            jnp.repeat(trial[1][:, None], K, axis=1),
            jnp.full((need.shape[0], K), jnp.inf, trial[2].dtype),
        )
        more = other_trials(jax.vmap(others), (p, lane, lin.mu, tr), fill, need)
        trial = tuple(jnp.concatenate([a[:, None], b], axis=1) for a, b in zip(trial, more, strict=True))
    else:
        trial = tuple(a[:, None] for a in trial)

    def finish(p, ln, lin, tr, us, ss, ms):
        pb = _problem(Loop(robot, st, p), ln.c, ln.q)
        it = jaxmpc._chosen(pb, ln.it, lin, tr, us, ss, ms)[0]
        count = ln.count + 1
        return ln._replace(it=it, count=count), it.done | (count >= opt.iters)

    return jax.vmap(finish)(p, lane, lin, tr, *trial)


def in_rounds(fn, args, fill, need, width=None):
    """``fn(*args)`` (``fn`` vmapped over the leading lane axis of ``args`` and of its
    outputs) where ``need``, ``fill`` elsewhere. The lanes in need are gathered into
    ``width`` lanes at a time (default :func:`correction_width`), in as many rounds as it
    takes (none where no lane needs it); where that width is every lane, ``fn`` runs in all
    of them, in the passes where one needs it."""
    L = need.shape[0]
    W = correction_width(L) if width is None else width
    if W >= L:

        def everywhere():
            got = fn(*args)
            return jax.tree.map(lambda g, f: jnp.where(_b(need, g), g, f), got, fill)

        return jax.lax.cond(jnp.any(need), everywhere, lambda: fill)

    def round_(carry):
        out, left = carry
        at = jnp.nonzero(left, size=W, fill_value=L)[0]
        got = fn(*jax.tree.map(lambda a: a[jnp.minimum(at, L - 1)], args))
        out = jax.tree.map(lambda o, g: o.at[at].set(g, mode="drop"), out, got)
        return out, left.at[at].set(False, mode="drop")

    return jax.lax.while_loop(lambda c: jnp.any(c[1]), round_, (fill, need))[0]


def other_trials(fn, args, fill, need):
    """The line search's trial points after the first, ``fn(*args)``, in the lanes whose
    first does not decrease the merit (``need``; :func:`in_rounds`)."""
    return in_rounds(fn, args, fill, need)


def corrected(every, system, plain, need):
    """The gains (K, k) of every lane: ``every(*system)`` (the inertia correction, vmapped
    over lanes) where ``need``, ``plain`` elsewhere (:func:`in_rounds`): most passes need
    one round or none (along the bench's closed loops about 4 % of the lanes' iterations
    need the correction). One width of the correction is compiled; before 2026-12-20 a
    pass with more lanes in need than the width ran it in all lanes instead, a second copy
    of the correction's some 18 recursions in the program (docs/jax.md, "One copy of the
    inertia correction")."""
    return in_rounds(every, system, plain, need)


def _end_step(robot: RobotConfig, st: Static, p: EpisodeParams, lane: Lane, solved):
    """The end of a lane's control step where its solve has ended (``solved``) or the step
    does not solve, and of its episode if that was the last step: (lane, the step's record
    and its row or −1 where no step ended, whether the episode ended, its final carry
    (meaningful only there))."""
    loop = Loop(robot, st, p)
    pb = _problem(loop, lane.c, lane.q)
    sol = jaxmpc._solution(pb, lane.it.u, lane.it.z, lane.count)
    moves = ~lane.q.solve_now | solved  # this control step ends in this pass
    c_a, rec = loop.finish(lane.c, lane.q, sol)
    q_b = loop.prepare(c_a)
    c_end = loop.unsolved(c_a, q_b)  # the end flags, where q_b does not solve
    # S control steps taken: the episode stops there without a goal check, as the batched
    # loop's S bodies do (it counts as a timeout)
    capped = lane.q.solve_now & (c_a.steps >= st.steps)
    over = lane.busy & moves & (capped | ~q_b.solve_now)
    final = jax.tree.map(lambda a, b: jnp.where(capped, a, b), c_a, c_end)
    it_b = jaxmpc._start(
        _problem(loop, c_a, q_b), q_b.Ug, q_b.lam_g, c_a.has_prev, loop.box_duals(q_b), loop.grown(c_a, q_b)
    )

    def pick(new, old):
        return jax.tree.map(lambda a, b: jnp.where(moves, a, b), new, old)

    nxt = Lane(
        pick(c_a, lane.c),
        pick(q_b, lane.q),
        pick(it_b, lane.it),
        jnp.where(moves, 0, lane.count),
        lane.busy & ~over,
        lane.ep,
    )
    row = jnp.where(lane.busy & lane.q.solve_now & solved, lane.c.steps, -1)
    return nxt, rec, row, over, final


def _advance_classes(robot: RobotConfig, st: Static, p: EpisodeParams, lane: Lane, regions, lengths):
    """One interior-point iteration in every lane of a pool whose lanes are split into
    horizon classes (:func:`run_pool`'s ``classes``): the lanes ``regions[k]`` = (a, b)
    hold steps of horizon ≤ ``lengths[k]``, and their iteration runs on problems of that
    many stages (the iterate's first stages, :func:`jaxmpc.truncated`), skipped where
    none of them is busy. One class of ``st.n_max`` stages is :func:`_advance_lanes`."""
    N = st.n_max
    if len(lengths) == 1:
        return _advance_lanes(robot, st, p, lane)
    outs = []
    for (a, b), nk in zip(regions, lengths, strict=True):
        pk, lk = jax.tree.map(lambda x, a=a, b=b: x[a:b], (p, lane))
        stk = st._replace(n_max=nk, solver=st.solver._replace(n_max=nk))

        def run(pk, lk, stk=stk, nk=nk):
            if nk == N:
                return _advance_lanes(robot, stk, pk, lk)
            new, solved = _advance_lanes(robot, stk, pk, lk._replace(it=jaxmpc.truncated(lk.it, N, nk)))
            return new._replace(it=jaxmpc.extended(lk.it, new.it, N, nk)), solved

        outs.append(
            jax.lax.cond(jnp.any(lk.busy), run, lambda pk, lk: (lk, jnp.zeros(lk.busy.shape, bool)), pk, lk)
        )
    return jax.tree.map(lambda *xs: jnp.concatenate(xs), *outs)


def _pass(robot: RobotConfig, st: Static, p: EpisodeParams, lane: Lane, regions=None, lengths=None):
    """One pass of the pool's L lanes (``p`` and ``lane`` with a leading axis L): an
    interior-point iteration in every lane, then the end of the control step (or episode)
    in the busy lanes whose solve has ended or whose step does not solve: (lanes, the
    steps' records (L, ...) and their rows or −1 where no step ended, whether each episode
    ended, its final carry (meaningful only there)). The ends of steps (the solution's
    rollout, Algorithm 1, the warm start, the next solve's first iterate) run only in the
    busy lanes whose step ends, gathered into :func:`ends_width` lanes (in rounds where
    more end; none in the passes where none does, most passes of a narrow pool): inside
    the program they cost about the same in every lane they run in (docs/speed.md,
    "Timing inside the program")."""
    if lengths is not None and len(lengths) > 1:
        lane, solved = _advance_classes(robot, st, p, lane, regions, lengths)
    elif st.solver.linear_solver == "riccati":
        lane, solved = _advance_lanes(robot, st, p, lane)
    else:
        lane, solved = jax.vmap(lambda p, ln: _advance(robot, st, p, ln), axis_name=BATCH_AXIS)(p, lane)
    # jitted, so that the branch below reuses the trace the shapes come from
    ends = jax.jit(jax.vmap(lambda p, ln, s: _end_step(robot, st, p, ln, s)))
    shapes = jax.eval_shape(ends, p, lane, solved)

    def none(lane):
        L = lane.busy.shape[0]
        rec, final = (jax.tree.map(lambda s: jnp.zeros(s.shape, s.dtype), t) for t in (shapes[1], shapes[4]))
        return lane, rec, jnp.full(L, -1, jnp.int32), jnp.zeros(L, bool), final

    some = lane.busy & (~lane.q.solve_now | solved)
    L = lane.busy.shape[0]
    W = ends_width(L)
    if W >= L:
        # not in_rounds' every-lane branch: _end_step already keeps the lanes whose step
        # does not end (and their records and final carries are not read), so the
        # select of its outputs against the fill would be work for nothing
        return jax.lax.cond(jnp.any(some), lambda lane: ends(p, lane, solved), none, lane)
    # the ending lanes gathered into W lanes at a time (the ends cost about the same per
    # lane whether it ends or not, and about one lane in five ends its step in a pass)
    return in_rounds(ends, (p, lane, solved), none(lane), some, W)


def load_width(lanes: int) -> int:
    """How many of ``lanes`` lanes start the episodes or groups they load at once
    (:func:`run_pool`'s ``load``): as many as :func:`ends_width`."""
    return ends_width(lanes)


def ends_width(lanes: int) -> int:
    """How many of ``lanes`` lanes the ends of control steps run in at once (:func:`_pass`):
    a share ENDS_SHARE of them, at least ENDS_FLOOR; all of a pool narrower than
    ENDS_GATHER_MIN."""
    if lanes < ENDS_GATHER_MIN:
        return lanes
    return min(lanes, max(ENDS_FLOOR, lanes // ENDS_SHARE))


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
    robot: RobotConfig,
    st: Static,
    params: EpisodeParams,
    lanes: int | tuple[int, ...],
    valid=None,
    roots=None,
    classes: tuple[int, ...] | None = None,
    class_shares: tuple[float, ...] | None = None,
) -> tuple[Trace, PoolStats]:
    """E episodes (params with a leading axis E) through ``lanes`` lanes: their Traces (E, ...)
    and the pool's :class:`PoolStats`.

    ``lanes``: a width, or decreasing widths (:func:`widths`): once no episode waits and
    at most the next width's lanes are busy, the busy lanes move, as they are, into a pool
    that narrow (a pass costs about a fixed part plus a part per lane, so the long
    episodes that end a run cost less in a narrow pool; docs/jax.md). ``valid`` (E,)
    bool: the episodes to run (the others are padding: never loaded, their records zero);
    all by default.

    ``roots`` (E,) int32, optional: shared steps. ``roots[e]`` is the first episode whose
    inputs equal episode ``e``'s but for Algorithm 1's k and largeHorizon (:func:`roots_of`).
    Such episodes run the same control steps as long as their rules choose the same
    horizons (the state, warm start and distances after k steps depend on the rule only
    through the horizons chosen), so they run as one *group* in one lane: the group starts
    as a class of equal episodes, and where its members' horizons for the next step part,
    the members that leave form groups of their own (one per horizon), which wait for a
    lane with the carry they leave at. A group is named by its first member; records are
    kept per group, and each episode's are gathered back from the groups it belonged to
    (:func:`_rebuild`). The result is the unshared pool's, up to the rounding by which
    pools that schedule differently differ (``tests/test_jax.py``, docs/jax.md).

    ``classes`` (increasing horizons, the last ``st.n_max``), optional: horizon classes.
    Each width's lanes are split between the classes (:func:`class_widths`, by
    ``class_shares``, equal by default), and a class's lanes solve only steps whose
    horizon is at most its length, on problems of that many stages instead of n_max (an
    iteration's cost is about proportional to the stages: docs/jax.md). A step whose
    horizon belongs to another class than its lane's waits, with its carry, for a lane
    of that class (as a forked group waits). The masks are the same, but the padded
    stages are fewer, and they enter the interior-point method's scaled error and step
    length, so the iterates differ from the n_max-stage solve's at the level of the
    solver's tolerance.
    """
    st = st._replace(solver=st.solver._replace(batch_axis=BATCH_AXIS))
    if st.solver.differentiable:
        raise ValueError("run_pool: Options.differentiable is for the batched loop's scan (reverse mode)")
    E = params.start.shape[0]
    lengths = check_classes(classes, st)
    K = len(lengths)
    if K > 1 and st.solver.linear_solver != "riccati":
        raise ValueError("run_pool: horizon classes need the Riccati linear solver")
    ids = jnp.arange(E, dtype=jnp.int32)
    if K > 1 and roots is None:
        roots = ids  # every episode its own group: a step that changes class waits as a group
    share = roots is not None
    ws = as_widths(lanes)
    L = max(min(ws[0], E), K)
    ws = (L, *(w for w in ws[1:] if K <= w < L))
    # each width's lanes by class: the static (start, end) of each class's lanes
    regions = [_regions(class_widths(w, K, class_shares)) for w in ws]
    valid = jnp.ones(E, bool) if valid is None else valid
    take = lambda idx: jax.tree.map(lambda a: a[idx], params)  # noqa: E731
    start = jax.vmap(lambda p, e, c: _start(robot, st, p, e, c))
    passes = lambda p, lane, i=0: _pass(robot, st, p, lane, regions[i], lengths)  # noqa: E731
    cls_of = lambda n: jnp.searchsorted(jnp.asarray(lengths, jnp.int32), n).astype(jnp.int32)  # noqa: E731
    inits = jax.vmap(lambda p: Loop(robot, st, p).init())
    first = take(jnp.arange(1))
    # the shapes of a step's record and of a final carry, from the end of a step alone
    # (tracing a whole pass for them cost as much as tracing each width's pass)
    _, rec0, _, _, carry0 = jax.eval_shape(
        lambda p: jax.vmap(lambda p, ln: _end_step(robot, st, p, ln, True))(p, start(p, jnp.arange(1), None)),
        first,
    )
    rec0, carry0 = (
        jax.tree.map(lambda a: jax.ShapeDtypeStruct(a.shape[1:], a.dtype), t) for t in (rec0, carry0)
    )
    bufs = jax.tree.map(lambda r: jnp.zeros((E, st.steps, *r.shape), r.dtype), rec0)
    finals = jax.tree.map(lambda r: jnp.zeros((E, *r.shape), r.dtype), carry0)
    if share:
        # every episode in its class's group; only the groups wait (from the loop's start)
        # (and a class's members apart by their first step's horizon)
        c0 = inits(params)
        n0 = jax.vmap(lambda p, c: Loop(robot, st, p).prepare(c).n)(params, c0)
        group = _leaders(jnp.where(valid, roots, ids).astype(jnp.int32) * (st.n_max + 1) + n0)
        pending = valid & (group == ids)
        tree = _Tree(group, ids, jnp.zeros(E, jnp.int32), c0)
        wait_cls = cls_of(n0)  # the class of each waiting group's next step
    else:
        pending, tree = valid, None
        wait_cls = jnp.zeros(E, jnp.int32)

    def load(lane, lane_p, pending, tree, wait_cls, i=0):
        """Idle lanes take the waiting episodes (groups), first the lowest-numbered, in lane
        order; with classes each class's lanes those whose next step is of that class."""
        need = ~lane.busy
        cand = jnp.concatenate(
            [
                jnp.nonzero(pending & (wait_cls == k), size=b - a, fill_value=E)[0][jnp.cumsum(need[a:b]) - 1]
                for k, (a, b) in enumerate(regions[i])
            ]
        )
        load = need & (cand < E)
        cand = jnp.minimum(cand, E - 1)

        def fresh(cand):
            new_p = take(cand)
            carry = None if tree is None else jax.tree.map(lambda a: a[cand], tree.carry)
            return start(new_p, cand, carry), new_p

        # starting an episode or group (its step: Algorithm 1, the warm start, the first
        # iterate) only in the lanes that load one, gathered as the ends of steps are
        # (in_rounds: no round where none loads)
        lane, lane_p = in_rounds(fresh, (cand,), (lane, lane_p), load, load_width(load.shape[0]))
        return lane, lane_p, pending.at[jnp.where(load, cand, E)].set(False, mode="drop")

    # the first L waiting episodes into idle lanes (their contents are replaced)
    idle = start(take(jnp.zeros(L, jnp.int32)), jnp.zeros(L, jnp.int32), None)
    lanes0, lane_p0, pending = load(
        idle._replace(busy=jnp.zeros(L, bool)), take(jnp.zeros(L, jnp.int32)), pending, tree, wait_cls
    )
    state = (
        lanes0,
        lane_p0,
        pending,
        tree,
        bufs,
        finals,
        PoolStats(*(jnp.zeros(1, jnp.int32),) * 2, *(jnp.zeros((1, K), jnp.int32),) * 2),
        wait_cls,
    )
    lane_cls = [
        jnp.asarray(np.concatenate([np.full(b - a, k) for k, (a, b) in enumerate(r)]), jnp.int32)
        for r in regions
    ]

    def body(state, i=0):
        lane, lane_p, pending, tree, bufs, finals, stats, wait_cls = state
        busy = jnp.stack([jnp.sum(lane.busy[a:b], dtype=jnp.int32) for a, b in regions[i]])
        stats = PoolStats(
            stats.passes + 1,
            stats.lane_passes + jnp.sum(busy, dtype=jnp.int32),
            stats.class_lane_passes + busy[None],
            stats.class_blocked + _blocked(pending, wait_cls, lane.busy, regions[i]).astype(jnp.int32)[None],
        )
        lane, rec, row, over, final = passes(lane_p, lane, i)
        ep_rec = jnp.where(row >= 0, lane.ep, E)  # E: out of bounds, dropped
        bufs = jax.tree.map(lambda b, r: b.at[ep_rec, jnp.maximum(row, 0)].set(r, mode="drop"), bufs, rec)
        finals = jax.tree.map(
            lambda f, v: f.at[jnp.where(over, lane.ep, E)].set(v, mode="drop"), finals, final
        )
        if share:
            pending, tree, wait_cls = _fork(robot, st, params, lane, pending, tree, wait_cls, cls_of)
        if K > 1:
            # a step prepared in this pass whose horizon is of another class than its lane's
            # leaves the lane and waits, with its carry, for one of that class
            k = cls_of(lane.q.n)
            out = lane.busy & (lane.count == 0) & lane.q.solve_now & (k != lane_cls[i])

            def release(lane, pending, wait_cls, tree):
                to = jnp.where(out, lane.ep, E)
                carry = jax.tree.map(lambda b, v: b.at[to].set(v, mode="drop"), tree.carry, lane.c)
                return (
                    lane._replace(busy=lane.busy & ~out),
                    pending.at[to].set(True, mode="drop"),
                    wait_cls.at[to].set(k, mode="drop"),
                    tree._replace(carry=carry),
                )

            # a branch: in most passes no lane changes class (the carries' scatter skipped)
            lane, pending, wait_cls, tree = jax.lax.cond(
                jnp.any(out), release, lambda *a: a, lane, pending, wait_cls, tree
            )
        lane, lane_p, pending = load(lane, lane_p, pending, tree, wait_cls, i)
        return lane, lane_p, pending, tree, bufs, finals, stats, wait_cls

    def work(s):
        return jnp.any(s[0].busy) | jnp.any(s[2])

    def overflow(s, i):
        # (after a pass, waiting groups of a class with all its lanes busy: a narrow pool gives way)
        return jnp.any(_blocked(s[2], s[7], s[0].busy, regions[i]))

    def level(i, state):
        """Passes at width ``ws[i]`` and, where at most ``ws[i + 1]`` lanes are busy and
        none waits, at the narrower widths; a narrower width returns its lanes to this
        one where groups wait and all its lanes are busy (only sharing forks groups)."""
        step = lambda s: body(s, i)  # noqa: E731
        if i + 1 == len(ws):
            return jax.lax.while_loop(lambda s: work(s) & ~((i > 0) & overflow(s, i)), step, state)
        inner_r = regions[i + 1]

        def narrow(s):
            # no group waits and each class's busy lanes fit its lanes of the next width
            fits = [
                jnp.sum(s[0].busy[a:b]) <= b2 - a2
                for (a, b), (a2, b2) in zip(regions[i], inner_r, strict=True)
            ]
            return ~jnp.any(s[2]) & jnp.all(jnp.stack(fits))

        def going(s):
            return work(s) & ~narrow(s) & ~((i > 0) & overflow(s, i))

        def narrower(s):
            # each class's busy lanes, in lane order, into the narrower pool's lanes of that class
            keep = jnp.concatenate(
                [
                    a + jnp.argsort(~s[0].busy[a:b], stable=True)[: b2 - a2]
                    for (a, b), (a2, b2) in zip(regions[i], inner_r, strict=True)
                ]
            )
            inner = level(i + 1, (*jax.tree.map(lambda a: a[keep], s[:2]), *s[2:]))
            back = jax.tree.map(lambda a, b: a.at[keep].set(b), s[:2], inner[:2])
            return (*back, *inner[2:])

        def outer(s):
            s = jax.lax.while_loop(going, step, s)
            return jax.lax.cond(work(s) & narrow(s), narrower, lambda s: s, s)

        return jax.lax.while_loop(lambda s: work(s) & ~((i > 0) & overflow(s, i)), outer, state)

    state = level(0, state)
    _, _, _, tree, bufs, finals, stats, _ = state
    if share:
        bufs, finals = _rebuild(st, tree, bufs, finals)
    return trace_of(bufs, finals), stats


def _blocked(pending, wait_cls, busy, regions) -> jax.Array:
    """(K,) bool: for each class's lanes ``regions[k]`` = (a, b), whether a group of that
    class waits (``pending`` and ``wait_cls`` (E,)) with all of them busy (``busy`` (L,))."""
    return jnp.stack(
        [jnp.any(pending & (wait_cls == k)) & jnp.all(busy[a:b]) for k, (a, b) in enumerate(regions)]
    )


def check_classes(classes: tuple[int, ...] | None, st: Static) -> tuple[int, ...]:
    """:func:`run_pool`'s horizon classes as lengths (``(st.n_max,)`` for none); a ValueError
    names them unless they increase from ≥ 1 to ``st.n_max``."""
    if classes is None:
        return (st.n_max,)
    cs = tuple(int(c) for c in classes)
    if not cs or cs[0] < 1 or cs[-1] != st.n_max or any(b <= a for a, b in zip(cs, cs[1:], strict=False)):
        raise ValueError(
            f"pool horizon classes {classes!r}: expected increasing horizons "
            f"from ≥ 1 up to n_max = {st.n_max}"
        )
    return cs


def class_widths(width: int, k: int, shares: tuple[float, ...] | None = None) -> tuple[int, ...]:
    """``width`` lanes split between ``k`` horizon classes in proportion to ``shares``
    (equal by default): within one lane of each exact share, but at least one lane each
    (taken from the largest); a ValueError unless width ≥ k and the shares are k
    positive numbers."""
    shares = (1.0,) * k if shares is None else tuple(float(x) for x in shares)
    if width < k or len(shares) != k or min(shares) <= 0:
        raise ValueError(
            f"pool class widths: {width} lanes for {k} classes with shares {shares}: "
            f"expected ≥ {k} lanes and {k} positive shares"
        )
    exact = [width * x / sum(shares) for x in shares]
    out = [int(e) for e in exact]
    for i in sorted(range(k), key=lambda i: exact[i] - out[i], reverse=True)[: width - sum(out)]:
        out[i] += 1  # the largest remainders: within one lane of each exact share
    while min(out) == 0:  # a class without a lane takes one from the largest
        out[out.index(max(out))] -= 1
        out[out.index(0)] += 1
    return tuple(out)


def _regions(widths: tuple[int, ...]) -> tuple[tuple[int, int], ...]:
    """The (start, end) lane indices of consecutive classes of ``widths`` lanes."""
    ends = np.cumsum(widths)
    return tuple((int(e - w), int(e)) for e, w in zip(ends, widths, strict=True))


class PoolStats(NamedTuple):
    """What a pool ran, per device: its passes, and its busy lanes summed over them (the
    interior-point iterations it ran, with the passes that end an episode without a
    solve), (1,) each; and the same per horizon class (one class without classes)."""

    passes: jax.Array
    lane_passes: jax.Array
    # (1, K) each: the busy lanes of each horizon class, summed over the passes, and the
    # passes that began with all of a class's lanes busy and a group of it waiting
    class_lane_passes: jax.Array
    class_blocked: jax.Array


class _Tree(NamedTuple):
    """The groups of a sharing pool, each named by its first member (an episode index)."""

    group: jax.Array  # (E,) int32: each episode's group
    parent: jax.Array  # (E,) int32: the group a group left (itself for a class's group)
    fork_row: jax.Array  # (E,) int32: a group's first step of its own (0 for a class's group)
    carry: Carry  # (E, ...): the carry a waiting group starts from


def _fork(
    robot: RobotConfig, st: Static, params: EpisodeParams, lane: Lane, pending, tree: _Tree, wait_cls, cls_of
):
    """Split the groups whose step ended in this pass where their members' next horizons
    differ from the lane's (the horizon its first member's rule chose): the leaving
    members of each horizon form a group named by its first member, which waits with the
    lane's carry. The lane's own first member never leaves. ``wait_cls`` (E,): each waiting
    group's class (``cls_of`` of its next horizon), set for the new groups."""
    E, L = pending.shape[0], lane.busy.shape[0]
    ids = jnp.arange(E, dtype=jnp.int32)
    moved = lane.busy & (lane.count == 0) & lane.q.solve_now  # a new step prepared in this pass
    slot = (
        jnp.full(E, -1, jnp.int32)
        .at[jnp.where(lane.busy, lane.ep, E)]
        .set(jnp.arange(L, dtype=jnp.int32), mode="drop")
    )
    li = slot[tree.group]
    at = jnp.maximum(li, 0)
    n = jax.vmap(lambda p, d, pd: Loop(robot, st, p).rule_horizon(d, pd))(
        params, lane.q.dist[at], lane.c.prev_dist[at]
    )
    split = (li >= 0) & moved[at] & (n != lane.q.n[at]) & (ids != tree.group)

    def apart(pending, tree, wait_cls):
        group = jnp.where(split, _leaders(jnp.where(split, tree.group * (st.n_max + 1) + n, -1)), tree.group)
        new = split & (group == ids)
        to = jnp.where(new, ids, E)
        carry = jax.tree.map(lambda b, v: b.at[to].set(v[at], mode="drop"), tree.carry, lane.c)
        tree = _Tree(
            group,
            tree.parent.at[to].set(tree.group, mode="drop"),
            tree.fork_row.at[to].set(lane.c.steps[at], mode="drop"),
            carry,
        )
        return pending | new, tree, jnp.where(new, cls_of(n), wait_cls)

    return jax.lax.cond(jnp.any(split), apart, lambda *a: a, pending, tree, wait_cls)


def _leaders(key):
    """For each entry of ``key`` (E,) int, the first index with the same key (keys < 0:
    each its own)."""
    E = key.shape[0]
    ids = jnp.arange(E, dtype=jnp.int32)
    order = jnp.lexsort((ids, key))  # by key, then index
    k = key[order]
    head = jnp.concatenate([jnp.ones(1, bool), k[1:] != k[:-1]])
    first = jax.lax.cummax(jnp.where(head, jnp.arange(E), 0))
    out = jnp.zeros(E, jnp.int32).at[order].set(order[first].astype(jnp.int32))
    return jnp.where(key < 0, ids, out)


def _rebuild(st: Static, tree: _Tree, bufs, finals):
    """Each episode's records (E, S, ...) and final carry from its groups': step j from the
    last group it belonged to whose own steps start at or before j."""

    def back(g, j):
        g = jax.lax.while_loop(
            lambda g: jnp.any(tree.fork_row[g] > j),
            lambda g: jnp.where(tree.fork_row[g] > j, tree.parent[g], g),
            g,
        )
        return g, g

    _, src = jax.lax.scan(back, tree.group, jnp.arange(st.steps - 1, -1, -1))
    src = src[::-1].T  # (E, S)
    rows = jnp.arange(st.steps)[None]
    bufs = jax.tree.map(lambda b: b[src, rows], bufs)
    return bufs, jax.tree.map(lambda f: f[tree.group], finals)


def roots_of(params: EpisodeParams) -> np.ndarray:
    """(E,) int32: for each episode, the first episode whose inputs equal its own but for
    Algorithm 1's k and largeHorizon (the episodes that can share steps; :func:`run_pool`)."""
    fields = [
        np.asarray(getattr(params, f)) for f in EpisodeParams._fields if f not in ("k", "large_per_size")
    ]
    E = fields[0].shape[0]
    rows = np.concatenate([f.reshape(E, -1).astype(np.float64) for f in fields], axis=1)
    _, first, inverse = np.unique(rows, axis=0, return_index=True, return_inverse=True)
    return first[inverse.reshape(-1)].astype(np.int32)


def _b(mask, a):
    """``mask`` (L,) broadcast against ``a`` (L, ...)."""
    return mask.reshape(mask.shape + (1,) * (a.ndim - 1))


def pooled(
    robot: RobotConfig,
    st: Static,
    lanes: int | tuple[int, ...],
    share: bool = False,
    classes: tuple[int, ...] | None = None,
    class_shares: tuple[float, ...] | None = None,
):
    """(jitted ``run_pool(params, valid[, roots])`` over every device, device count): a
    device runs its share of the episodes (a contiguous block; their count must be a
    multiple of the device count) through ``lanes`` / devices lanes (each width of
    ``lanes``, for a narrowing pool: see :func:`run_pool`); ``share``: the function also
    takes the ``roots`` of :func:`run_pool` (a device's block's own indices); ``classes``,
    ``class_shares``: :func:`run_pool`'s horizon classes, in each device's lanes."""
    devices = jax.devices()  # of every process under jax.distributed (vhmpc_jax.hosts)
    n = len(devices)
    ws = as_widths(lanes)
    if any(w % n for w in ws):
        raise ValueError(f"pool lanes {lanes}: expected widths that are multiples of the device count {n}")
    per = tuple(w // n for w in ws)
    check_classes(classes, st)
    kw = {"classes": classes, "class_shares": class_shares}
    if share:
        fn = lambda p, v, r: run_pool(robot, st, p, per, v, r, **kw)  # noqa: E731
    else:
        fn = lambda p, v: run_pool(robot, st, p, per, v, **kw)  # noqa: E731
    if n == 1:
        return jax.jit(fn), 1
    mesh = jax.sharding.Mesh(np.array(devices), (DEVICE_AXIS,))
    spec = jax.sharding.PartitionSpec(DEVICE_AXIS)
    specs = (spec,) * (3 if share else 2)
    sm = jax.shard_map(fn, mesh=mesh, in_specs=specs, out_specs=spec, check_vma=False)
    return jax.jit(sm), n


def make_pool_runner(
    robot: RobotConfig,
    st: Static,
    lanes: int | tuple[int, ...],
    share: bool = False,
    share_runs: int | None = None,
    classes: tuple[int, ...] | None = None,
    class_shares: tuple[float, ...] | None = None,
    priority: str = PRIORITY,
):
    """A jit-compiled function: batched EpisodeParams (E, ...) → Trace (E, ...), E episodes
    through ``lanes`` lanes over every device (:func:`pooled`); E is padded with copies of
    the last episode up to a multiple of the device count, and the padding dropped.
    ``share``: the episodes that differ only in Algorithm 1's parameters share the steps
    they have in common (:func:`run_pool`'s groups, within each device's block), dealt
    to the devices in ``share_runs`` rounds (default: :func:`share_runs`). ``classes``,
    ``class_shares``: horizon classes (:func:`run_pool`). ``priority``: which waiting
    episodes take a device's idle lanes first (:func:`prioritized`): "rule" (the default:
    those whose Algorithm 1 lengthens the horizon latest, the smallest k) or "deal" (the
    deal's own order). The run's ``key`` argument (one number per real episode), if given,
    replaces either: lowest first. The order changes no episode's steps, only when each runs (and the rounding
    by which differently scheduled pools differ, :func:`run_pool`)."""
    if priority not in PRIORITIES:
        raise ValueError(f"make_pool_runner: priority {priority!r}: expected one of {', '.join(PRIORITIES)}")
    jitted, n_dev = pooled(robot, st, lanes, share, classes, class_shares)

    def arguments(params: EpisodeParams, count: int | None = None, key=None):
        """(the jitted program's arguments, the permutation that puts its results back in
        the episodes' order, count): the episodes padded, dealt and ordered."""
        check_static(params, st, "the pool's episodes")
        e = params.start.shape[0]
        count = e if count is None else count
        params, pad = pad_batch(params, n_dev)
        E = e + pad
        order = deal(params, count, n_dev, share, share_runs, priority, key)
        params = jax.tree.map(lambda a: a[order], params)
        args = (params, jnp.asarray(order < count))
        if share:
            block = E // n_dev
            local = [
                roots_of(jax.tree.map(lambda a, d=d: a[d * block : (d + 1) * block], params))
                for d in range(n_dev)
            ]
            args += (jnp.asarray(np.concatenate(local)),)
        return args, np.argsort(order), count

    def run(params: EpisodeParams, count: int | None = None, stats: bool = False, key=None):
        """The Traces (NumPy arrays) of the first ``count`` episodes (all by default; the
        others are padding that keeps the shape, and the compilation, and costs no lane
        time); ``stats``: (Traces, {"passes", "lane_passes"} summed over the devices,
        "passes_per_device"}); ``key`` (count,): the episodes' priority, lowest first
        (instead of ``priority``'s)."""
        args, inverse, count = arguments(params, count, key)
        # to the host first: reordering a sharded result would be a program with
        # collectives across the devices, and a device that finishes its pool much later
        # than the others (more than XLA's CPU rendezvous timeout of 40 s) aborts it.
        # Several processes (jax.distributed): each places its devices' blocks of the
        # same whole batch, and the results are all-gathered once every pool is done.
        if hosts.process_count() > 1:
            hosts.check_same(args, "the pool's episodes")
            args = hosts.to_global(args, batch_sharding(DEVICE_AXIS))
            out, ran = hosts.to_host(jitted(*args))
        else:
            out, ran = jax.tree.map(np.asarray, jitted(*args))
        out = jax.tree.map(lambda a: a[inverse][:count], out)
        if stats:
            return out, {
                "passes": int(np.sum(ran.passes)),
                "lane_passes": int(np.sum(ran.lane_passes)),
                "passes_per_device": ran.passes.tolist(),
                "class_lane_passes_per_device": ran.class_lane_passes.tolist(),
                "class_blocked_per_device": ran.class_blocked.tolist(),
            }
        return out

    run.jitted = jitted
    run.arguments = arguments  # (for experiments.compile_parts: the program's stages, timed)
    return run


def deal(
    params: EpisodeParams,
    count: int,
    n_dev: int,
    share: bool,
    share_runs: int | None = None,
    priority: str = PRIORITY,
    key=None,
) -> np.ndarray:
    """The order of the E episodes (``params``, padded to a multiple of ``n_dev``; the first
    ``count`` real) over the devices' contiguous blocks, as :func:`make_pool_runner` runs
    them: dealt (sharing: :func:`_alike_blocks`; else episode i to device i mod n), then
    each block by the priority (``key`` (count,), lowest first, else ``priority``'s)."""
    E = params.start.shape[0]
    if share:
        order = _alike_blocks(params, count, n_dev, share_runs)
    else:
        # episode i to device i mod n, so that each device gets its share of the real ones
        order = np.arange(E).reshape(E // n_dev, n_dev).T.reshape(-1)
    if key is not None:
        key = np.asarray(key, dtype=float)
        if key.shape != (count,):
            raise ValueError(f"make_pool_runner's run: key of shape {key.shape}, expected ({count},)")
        return prioritized(order, key, count, n_dev)
    if priority == "rule":
        return prioritized(order, np.asarray(params.k)[:count], count, n_dev)
    return order


def prioritized(order: np.ndarray, key: np.ndarray, count: int, n_dev: int) -> np.ndarray:
    """``order`` (E,) with each device's contiguous block (E / ``n_dev`` episodes) rearranged:
    its real episodes (indices below ``count``) by increasing ``key`` (count,), ties in
    the block's order, then its padding. A pool loads the lowest-numbered waiting
    episodes first, so this is the order in which they take lanes; which device runs
    which episode is unchanged."""
    blocks = np.asarray(order).reshape(n_dev, -1)
    k = np.concatenate([np.asarray(key, dtype=float), np.zeros(blocks.size - count)])
    return np.concatenate([b[np.lexsort((k[b], b >= count))] for b in blocks])


# runs per device of the sharing pool's deal (_alike_blocks): at least SHARE_RUNS, and
# runs of about SHARE_RUN_EPISODES episodes where a device has more (docs/jax.md)
SHARE_RUNS = 4
SHARE_RUN_EPISODES = 64


def share_runs(count: int, n_dev: int) -> int:
    """Runs per device in the sharing pool's deal of ``count`` episodes over ``n_dev``."""
    return max(SHARE_RUNS, count // (n_dev * SHARE_RUN_EPISODES))


def _alike_blocks(params: EpisodeParams, count: int, n_dev: int, runs: int | None = None) -> np.ndarray:
    """An order of the E episodes for ``n_dev`` devices' contiguous blocks when they share
    steps: the first ``count`` sorted by class (:func:`roots_of`), expanded horizon and k,
    and dealt out in ``runs`` rounds (default :func:`share_runs`) of one run of
    consecutive episodes per device (the episodes that share most stay together in a
    run, and every device gets runs from all over the decision space, so the devices'
    work is alike); each device an even share of them, its block followed by its share
    of the padding."""
    runs = share_runs(count, n_dev) if runs is None else runs
    E = params.start.shape[0]
    roots = roots_of(jax.tree.map(lambda a: np.asarray(a)[:count], params))
    k, big = (np.asarray(a)[:count] for a in (params.k, params.large_per_size))
    real = list(np.lexsort((k, big, roots)))
    quota = [count * (d + 1) // n_dev - count * d // n_dev for d in range(n_dev)]
    mine: list[list[int]] = [[] for _ in range(n_dev)]
    at = 0
    for r in range(runs):
        for d in range(n_dev):
            size = quota[d] * (r + 1) // runs - quota[d] * r // runs
            mine[d] += real[at : at + size]
            at += size
    pads = list(range(count, E))
    block = E // n_dev
    out: list[int] = []
    for d in range(n_dev):
        out += mine[d] + pads[: block - len(mine[d])]
        pads = pads[block - len(mine[d]) :]
    return np.asarray(out)


def default_lanes(episodes: int, classes: int = 1) -> tuple[int, ...]:
    """The pool's widths over every device for ``episodes`` episodes: on a CPU
    :func:`cpu_lanes` per device, then an eighth of them once no episode waits
    (:func:`widths`; measured best there, docs/jax.md), elsewhere a quarter of the
    episodes, narrowed the same way (not measured); each a multiple of the device count.
    With ``classes`` > 1 horizon classes (:func:`run_pool`), CLASS_LANES times as many
    (measured at 2000 and 10,000 episodes with two classes, docs/jax.md), each width at
    least ``classes`` per device."""
    n = len(jax.devices())
    each = -(-episodes // n)
    per = cpu_lanes(each) if jax.default_backend() == "cpu" else max(1, -(-episodes // (4 * n)))
    ws = widths(max(1, min(per, each)))
    if classes > 1:
        ws = tuple(dict.fromkeys(max(classes, int(round(w * CLASS_LANES))) for w in ws))
    return tuple(n * w for w in ws)


class Layout(NamedTuple):
    """A pool's lanes and horizon classes (:func:`make_pool_runner`'s arguments)."""

    lanes: tuple[int, ...]
    classes: tuple[int, ...] | None
    class_shares: tuple[float, ...] | None


def evaluator_layout(episodes: int, n_min: int, n_max: int) -> Layout:
    """The evaluator's pool for ``episodes`` episodes of horizons ``n_min``..``n_max``
    (the tuner's JAX evaluator and the bench): on a CPU with at least CLASS_EPISODES
    episodes per device, the horizon classes (n_min, n_max) split by CLASS_SHARES, at the
    widest of :func:`default_lanes` for two classes (one width: each width compiles a pass
    of two iterations); otherwise no classes, at :func:`default_lanes`."""
    each = -(-episodes // len(jax.devices()))
    if jax.default_backend() == "cpu" and each >= CLASS_EPISODES and n_min < n_max:
        return Layout(default_lanes(episodes, 2)[:1], (n_min, n_max), CLASS_SHARES)
    return Layout(default_lanes(episodes), None, None)


def cpu_lanes(each: int) -> int:
    """Lanes per device on a CPU for ``each`` episodes per device: the power of two nearest
    each / CPU_EPISODES_PER_LANE, clipped to [CPU_LANES, CPU_LANES_MAX] (16 up to 181
    episodes, 32 from 182 to 362, 64 from 363)."""
    target = max(each / CPU_EPISODES_PER_LANE, 1.0)
    return int(np.clip(2 ** round(np.log2(target)), CPU_LANES, CPU_LANES_MAX))
