"""The closed loop in JAX: one episode as a bounded loop over control steps, batched at the edge.

Notation
--------
S      : static number of control steps (ceil(time_limit_max / T))
N      : static padded horizon N_max;  C : static obstacle capacity
x      : plant state (3,);  plan U (N, 2) valid up to the horizon in use (single shooting: no state plan)
params : EpisodeParams, every value traced (start, goal, obstacles, Algorithm 1's
         threshold and expanded horizon, a fixed horizon or −1 for Algorithm 1, CBF γ)

The loop mirrors :func:`vhmpc_jax.loop.reference.run_episode` step for step (fixed plant
mode): goal check, time limit, Algorithm 1 (:func:`vhmpc_jax.horizon.algorithm1`), warm
start (:func:`vhmpc_jax.horizon.carry_over_indices`, the multipliers carried the same way), the
solve (:mod:`vhmpc_jax.solvers.jaxmpc`), RK4 plant step, collision check. A finished
episode freezes under a mask; a failed solve (a non-finite solution) applies the shifted
previous plan, as the reference's fallback, and is flagged in ``status``; each solve's
constraint violation is recorded in ``violation``; collisions and timeouts are flags.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from vhmpc_jax import hosts
from vhmpc_jax.config import RobotConfig, Scenario
from vhmpc_jax.dynamics import unicycle_rk4_step
from vhmpc_jax.horizon import algorithm1, carry_over_indices
from vhmpc_jax.obstacles import check_kind, pack, signed_distance
from vhmpc_jax.obstacles import sizes as obstacle_sizes
from vhmpc_jax.ops import jax_ops
from vhmpc_jax.problem import SolveStatus
from vhmpc_jax.solvers import jaxmpc

OPS = jax_ops()


class EpisodeParams(NamedTuple):
    """One episode's inputs, all arrays (a leading batch axis when vmapped)."""

    start: jax.Array  # (3,)
    goal: jax.Array  # (3,)
    codes: jax.Array  # (C,) obstacle kind codes
    params: jax.Array  # (C, 4)
    valid: jax.Array  # (C,) bool
    time_limit: jax.Array  # () s
    k: jax.Array  # () Algorithm 1's k (per metre of size)
    large_per_size: jax.Array  # () Algorithm 1's largeHorizon (per metre of size)
    fixed_horizon: jax.Array  # () int32; −1 selects Algorithm 1
    gamma: jax.Array  # () CBF γ; 1.0 is the plain constraint


class Trace(NamedTuple):
    """Per-step records (S, ...) and the episode's outcome."""

    t: jax.Array  # (S,) simulated time of each solve, s
    x: jax.Array  # (S, 3) state at each solve
    u: jax.Array  # (S, 2) command of each solve
    horizon: jax.Array  # (S,) int32
    status: jax.Array  # (S,) int32 SolveStatus
    active: jax.Array  # (S,) bool: a solve happened at this step
    violation: jax.Array  # (S,) largest obstacle-constraint violation of each solve, m
    x_final: jax.Array  # (3,)
    t_final: jax.Array  # () s
    steps: jax.Array  # () number of solves
    reached_goal: jax.Array  # () bool
    collided: jax.Array  # () bool
    timed_out: jax.Array  # () bool
    nu: jax.Array  # (S,) the horizon before rounding (a horizon policy's output; = horizon for the rules)
    residual: jax.Array  # (S,) each solve's jaxmpc.Solution.residual (0 unless differentiable)
    infeasible: jax.Array  # (S,) bool: a solve whose jaxmpc.Solution.feasible is False
    iterations: jax.Array  # (S,) int32: each solve's interior-point iterations (0 where none)


class HorizonInputs(NamedTuple):
    """What a horizon policy sees at one control step, one entry per obstacle slot (C,)."""

    dist: jax.Array  # distance of the robot centre to the obstacle's boundary, m
    prev_dist: jax.Array  # the same at the previous step (−inf at the first)
    sizes: jax.Array  # size(obs), m
    heading: jax.Array  # cos of the angle between the heading and the way to the obstacle
    valid: jax.Array  # bool: a real obstacle, not padding


class Static(NamedTuple):
    """Sizes and settings fixed at compile time."""

    steps: int
    n_max: int
    n_min: int
    last_rule: bool
    goal_tolerance: float
    collision_tolerance: float
    solver: jaxmpc.Options
    # True: a while loop that stops when the batch is done (fast, forward only);
    # False: a full-length scan, which reverse-mode autodiff (jax.grad) can go through.
    early_stop: bool = True
    # The real-time plant mode: each solve takes the timing model's τ(N) = tau_a + tau_b·N
    # seconds, during which the plant moves under the previous command (see
    # :mod:`vhmpc_jax.loop.reference`); ``substeps`` RK4 steps of at most T cover the
    # longest τ. False: the fixed mode (T per solve).
    realtime: bool = False
    tau_a: float = 0.0
    tau_b: float = 0.0
    substeps: int = 1
    # The obstacles' kind where every episode's obstacles are of one kind ("box" or
    # "circle"; obstacles.one_kind): the solver then evaluates that kind's distance alone
    # in every slot. None: the kind each slot's code names (both distances, one selected).
    # The runners refuse episodes with a valid slot of another kind.
    obstacle_kind: str | None = None
    # True where every episode's constraint is the plain one (γ = 1, no CBF): the solver
    # then leaves out the CBF term's clearance at x_k (its value, gradient and Hessian,
    # which γ = 1 multiplies by 0). The runners refuse episodes with γ ≠ 1.
    plain_only: bool = False


def weights(robot: RobotConfig, gamma) -> jaxmpc.Weights:
    f = jnp.asarray
    return jaxmpc.Weights(
        f(robot.q),
        f(robot.r),
        f(robot.p),
        f(robot.u_min),
        f(robot.u_max),
        f(robot.period),
        f(robot.robot_radius),
        f(gamma),
    )


def _distances(p: EpisodeParams, x):
    d = jax.vmap(lambda c, q: signed_distance(OPS, c, q, x[0], x[1]))(p.codes, p.params)
    return jnp.where(p.valid, d, jnp.inf)


def _headings(p: EpisodeParams, x):
    """cos of the angle between the heading and −∇sd (the way to each obstacle's boundary)."""
    grad = jax.vmap(jax.grad(lambda xy, c, q: signed_distance(OPS, c, q, xy[0], xy[1])), (None, 0, 0))
    g = grad(x[:2], p.codes, p.params)
    g = g / jnp.maximum(jnp.linalg.norm(g, axis=1, keepdims=True), 1e-9)
    return -(g[:, 0] * jnp.cos(x[2]) + g[:, 1] * jnp.sin(x[2]))


def check_static(params: EpisodeParams, st: Static, what: str) -> None:
    """Raise ValueError where the episodes ``params`` do not meet what ``st`` was built for:
    a valid obstacle slot of another kind than :attr:`Static.obstacle_kind`, or a CBF
    episode (γ ≠ 1) under :attr:`Static.plain_only`."""
    check_kind(params.codes, params.valid, st.obstacle_kind, what)
    if st.plain_only:
        gamma = np.asarray(params.gamma).reshape(-1)
        if np.any(gamma != 1.0):
            at = int(np.flatnonzero(gamma != 1.0)[0])
            raise ValueError(
                f"{what}: episode {at} has the CBF constraint (gamma {float(gamma[at])}), but the program "
                "was built for plain constraints only (Static.plain_only); build it with plain_only=False"
            )


def static_for(
    robot: RobotConfig,
    time_limit: float,
    mode: str,
    solver: jaxmpc.Options | None = None,
    obstacle_kind: str | None = None,
    plain_only: bool = False,
) -> Static:
    """The static settings of episodes up to ``time_limit`` in plant ``mode``
    (fixed|realtime); ``obstacle_kind`` and ``plain_only`` as :class:`Static`'s (for
    scenarios, ``obstacles.one_kind(s.obstacles for s in scenarios)``; True for episodes
    without CBF)."""
    solver = solver or jaxmpc.Options(n_max=robot.horizon_max)
    common = (
        robot.horizon_max,
        robot.horizon_min,
        robot.horizon_rule.multi_obstacle == "last",
        robot.goal_tolerance,
        robot.collision_tolerance,
        solver,
    )
    if mode == "fixed":
        steps = int(np.ceil(time_limit / robot.period - 1e-9))
        return Static(steps, *common, obstacle_kind=obstacle_kind, plain_only=plain_only)
    from vhmpc_jax.loop.reference import timing_model  # (the reference imports CasADi)

    tm = timing_model()
    tau_min = tm.solve_time(robot.horizon_min)
    tau_max = tm.solve_time(robot.horizon_max)
    return Static(
        int(np.ceil(time_limit / tau_min - 1e-9)) + 1,
        *common,
        realtime=True,
        tau_a=tm.a,
        tau_b=tm.b,
        substeps=max(1, int(np.ceil(tau_max / robot.period - 1e-9))),
        obstacle_kind=obstacle_kind,
        plain_only=plain_only,
    )


def _hold(x, u, duration, T: float, substeps: int):
    """The plant under u for ``duration`` (traced) s in ceil(duration/T) equal RK4 steps."""
    k = jnp.clip(jnp.ceil(duration / T - 1e-9), 1, substeps)
    dt = duration / k

    def body(i, x):
        return jnp.where(i < k, unicycle_rk4_step(OPS, x, u, dt), x)

    return jax.lax.fori_loop(0, substeps, body, x)


class Carry(NamedTuple):
    """The closed loop's state between control steps."""

    t: jax.Array
    x: jax.Array
    u_applied: jax.Array
    U: jax.Array
    lam: jax.Array
    lam_box: jax.Array  # (N, 4) the input box's multipliers (jaxmpc.Solution.lam_box)
    n_prev: jax.Array
    has_prev: jax.Array
    prev_dist: jax.Array
    done: jax.Array
    reached: jax.Array
    collided: jax.Array
    steps: jax.Array
    # the last solve with a horizon above n_min: its plan, multipliers, state and horizon
    # (0: none yet), for Options.recall_tol
    U_long: jax.Array
    lam_long: jax.Array
    lam_box_long: jax.Array
    x_long: jax.Array
    n_long: jax.Array


class StepProblem(NamedTuple):
    """What one control step solves: the horizon, the warm start, and whether it solves."""

    solve_now: jax.Array
    at_goal: jax.Array
    out_of_time: jax.Array
    dist: jax.Array
    n: jax.Array  # the integer horizon
    nu: jax.Array  # the horizon before rounding
    n_solver: jax.Array  # what the solver gets (ν under a relaxed horizon, else n)
    Ug: jax.Array
    lam_g: jax.Array
    lam_box_g: jax.Array
    recalled: jax.Array  # the warm start is the recalled long plan (Options.recall_tol)


class Loop:
    """One episode's control step, in two halves around the solve: :meth:`prepare` (goal
    check, time limit, Algorithm 1 or the policy, warm start) and :meth:`finish` (the
    command, the plant, the collision check, the step's record). :func:`episode` runs them
    around :func:`jaxmpc.solve`; :mod:`vhmpc_jax.loop.pool` around single iterations."""

    def __init__(self, robot: RobotConfig, st: Static, p: EpisodeParams, policy=None, theta=None):
        self.robot, self.st, self.p, self.policy, self.theta = robot, st, p, policy, theta
        self.w = weights(robot, p.gamma)
        self.obs = jaxmpc.Obstacles(p.codes, p.params, p.valid, st.obstacle_kind, st.plain_only)
        self.sizes = obstacle_sizes(jnp, p.codes, p.params)

    def init(self) -> Carry:
        st, p = self.st, self.p
        N, C, dtype = st.n_max, p.codes.shape[0], p.start.dtype
        return Carry(
            t=jnp.zeros((), dtype),
            x=p.start,
            u_applied=jnp.zeros(2, dtype),
            U=jnp.zeros((N, 2), dtype),
            lam=jnp.zeros((N, C), dtype),
            lam_box=jnp.zeros((N, 4), dtype),
            n_prev=jnp.asarray(st.n_min, jnp.int32),
            has_prev=jnp.asarray(False),
            prev_dist=jnp.full((C,), -jnp.inf, dtype),
            done=jnp.asarray(False),
            reached=jnp.asarray(False),
            collided=jnp.asarray(False),
            steps=jnp.asarray(0, jnp.int32),
            U_long=jnp.zeros((N, 2), dtype),
            lam_long=jnp.zeros((N, C), dtype),
            lam_box_long=jnp.zeros((N, 4), dtype),
            x_long=p.start,
            n_long=jnp.asarray(0, jnp.int32),
        )

    def rule_horizon(self, dist, prev_dist):
        """The horizon of the episode's rule (its fixed horizon, else Algorithm 1) from the
        obstacles' distances now and at the previous step: int32."""
        st, p = self.st, self.p
        n_var = algorithm1(
            jnp,
            dist,
            prev_dist,
            self.sizes,
            p.valid,
            p.k,
            p.large_per_size,
            st.n_min,
            st.n_max,
            last=st.last_rule,
        )
        return jnp.where(p.fixed_horizon > 0, p.fixed_horizon, n_var).astype(jnp.int32)

    def prepare(self, c: Carry) -> StepProblem:
        st, p, N = self.st, self.p, self.st.n_max
        at_goal = jnp.linalg.norm(c.x - p.goal) <= st.goal_tolerance
        out_of_time = c.t >= p.time_limit - 1e-9
        solve_now = ~c.done & ~at_goal & ~out_of_time
        dist = _distances(p, c.x)
        n = self.rule_horizon(dist, c.prev_dist)
        nu = n.astype(p.start.dtype)
        if self.policy is not None:
            inputs = HorizonInputs(dist, c.prev_dist, self.sizes, _headings(p, c.x), p.valid)
            nu = jnp.clip(self.policy(self.theta, inputs), st.n_min, st.n_max)
            n = jnp.round(nu).astype(jnp.int32)
        n_solver = nu if st.solver.temperature > 0.0 else n
        # Single shooting needs only the controls (and the multipliers) of the previous plan.
        # The warm start is shifted by one period in the fixed mode, not in the real-time
        # mode (the plant moved by a fraction of a period), as in the reference.
        _, iu = carry_over_indices(jnp, jnp.maximum(c.n_prev, 1), N, 0 if st.realtime else 1)
        Ug, lam_g, lam_box_g = c.U[iu], c.lam[iu], c.lam_box[iu]
        # Stages beyond the previous horizon (a grown horizon) are padding. The reference
        # pads X with the last state and U with the last control, which disagree; single
        # shooting holds one of them, and takes the states' (the robot at rest there), the
        # point IPOPT's multiple shooting starts its obstacle constraints from.
        grown = jnp.arange(N)[:, None] >= jnp.maximum(c.n_prev, 1)
        Ug = jnp.where(c.has_prev & ~grown, Ug, 0.0)
        lam_g = jnp.where(c.has_prev, lam_g, 0.0)
        # the box's multipliers of the grown stages restart (their controls do)
        lam_box_g = jnp.where(c.has_prev & ~grown, lam_box_g, 0.0)
        # a lengthened horizon at the state of the last long plan: that plan (Options.recall_tol)
        tol = st.solver.recall_tol
        recalled = jnp.asarray(False)
        if tol is not None:
            near = jnp.max(jnp.abs(c.x - c.x_long)) <= tol
            recalled = c.has_prev & (n > c.n_prev) & (c.n_long >= n) & near
            inside = jnp.arange(N)[:, None] < n
            Ug = jnp.where(recalled, jnp.where(inside, c.U_long, 0.0), Ug)
            lam_g = jnp.where(recalled, jnp.where(inside, c.lam_long, 0.0), lam_g)
            lam_box_g = jnp.where(recalled, jnp.where(inside, c.lam_box_long, 0.0), lam_box_g)
        return StepProblem(
            solve_now, at_goal, out_of_time, dist, n, nu, n_solver, Ug, lam_g, lam_box_g, recalled
        )

    def finish(self, c: Carry, q: StepProblem, sol: jaxmpc.Solution):
        """The carry after the step (unchanged but for the end flags where it does not
        solve) and the step's record."""
        robot, st, p, w = self.robot, self.st, self.p, self.w
        T = robot.period
        solve_now = q.solve_now
        U_use = jnp.where(sol.ok, sol.U, q.Ug)
        lam_use = jnp.where(sol.ok, sol.lam, q.lam_g)
        lam_box_use = jnp.where(sol.ok, sol.lam_box, q.lam_box_g)
        status = jnp.where(sol.ok, int(SolveStatus.SOLVED), int(SolveStatus.FALLBACK)).astype(jnp.int32)
        u = jnp.clip(U_use[0], w.u_min, w.u_max)
        if st.realtime:
            tau = st.tau_a + st.tau_b * q.nu
            x_next = _hold(c.x, c.u_applied, tau, T, st.substeps)
            t_next = c.t + tau
        else:
            x_next = unicycle_rk4_step(OPS, c.x, u, T)
            t_next = (c.steps + 1) * T  # exact multiples of T, as the reference
        clearance = jnp.min(_distances(p, x_next)) - robot.robot_radius
        hit = solve_now & (clearance < -st.collision_tolerance)

        keep = lambda new, old: jnp.where(solve_now, new, old)  # noqa: E731
        new = Carry(
            t=keep(t_next, c.t),
            x=keep(x_next, c.x),
            u_applied=keep(u, c.u_applied),
            U=keep(U_use, c.U),
            lam=keep(lam_use, c.lam),
            lam_box=keep(lam_box_use, c.lam_box),
            n_prev=keep(q.n, c.n_prev),
            has_prev=c.has_prev | solve_now,
            prev_dist=keep(q.dist, c.prev_dist),
            done=c.done | q.at_goal | q.out_of_time | hit,
            reached=c.reached | (~c.done & q.at_goal),
            collided=c.collided | hit,
            steps=c.steps + solve_now.astype(jnp.int32),
            **self._long_plan(c, q, sol),
        )
        rec = (
            c.t,
            c.x,
            u,
            jnp.where(solve_now, q.n, 0),
            status,
            solve_now,
            jnp.where(solve_now, sol.violation, 0.0),
            jnp.where(solve_now, q.nu, 0.0),
            jnp.where(solve_now, sol.residual, 0.0),
            solve_now & ~sol.feasible,
            jnp.where(solve_now, sol.iterations, 0).astype(jnp.int32),
        )
        return new, rec

    def _long_plan(self, c: Carry, q: StepProblem, sol: jaxmpc.Solution) -> dict:
        """The carry's long plan after the step: this solve's where it solved (a finite
        solution) with a horizon above n_min, else the last one's (Options.recall_tol)."""
        if self.st.solver.recall_tol is None:
            return {k: getattr(c, k) for k in ("U_long", "lam_long", "lam_box_long", "x_long", "n_long")}
        now = q.solve_now & sol.ok & (q.n > self.st.n_min)
        keep = lambda new, old: jnp.where(now, new, old)  # noqa: E731
        return {
            "U_long": keep(sol.U, c.U_long),
            "lam_long": keep(sol.lam, c.lam_long),
            "lam_box_long": keep(sol.lam_box, c.lam_box_long),
            "x_long": keep(c.x, c.x_long),
            "n_long": keep(q.n, c.n_long),
        }

    @staticmethod
    def unsolved(c: Carry, q: StepProblem) -> Carry:
        """The carry after a step that does not solve (``q.solve_now`` False): what
        :meth:`finish` gives there (only the end flags change), without its plant step."""
        return c._replace(done=c.done | q.at_goal | q.out_of_time, reached=c.reached | (~c.done & q.at_goal))

    @staticmethod
    def grown(c: Carry, q: StepProblem):
        """Whether Algorithm 1 (or the policy) has lengthened the horizon since the previous
        solve (the solver's ``grown``: Options.mu0_grown)."""
        return c.has_prev & (q.n > c.n_prev) & ~q.recalled

    def box_duals(self, q: StepProblem):
        """The box multipliers the solve starts from (None, restarted: Options.warm_box_duals off)."""
        return q.lam_box_g if self.st.solver.warm_box_duals else None

    def solve(self, c: Carry, q: StepProblem) -> jaxmpc.Solution:
        """The whole solve of the step prepared as ``q`` from carry ``c``."""
        return jaxmpc.solve(
            self.w,
            self.obs,
            c.x,
            self.p.goal,
            q.n_solver,
            q.Ug,
            q.lam_g,
            self.st.solver,
            warm=c.has_prev,
            zb0=self.box_duals(q),
            grown=self.grown(c, q),
        )

    def step(self, c: Carry, _i=None):
        """One control step with a whole solve."""
        q = self.prepare(c)
        return self.finish(c, q, self.solve(c, q))


def trace_of(recs, final: Carry) -> Trace:
    """The :class:`Trace` from the per-step records (S, ...) and the final carry."""
    ts, xs, us, ns, status, active, viol, nus, res, infeas, iters = recs
    # The last step may still be running at S: it counts as a timeout, as in the reference.
    return Trace(
        ts,
        xs,
        us,
        ns,
        status,
        active,
        viol,
        final.x,
        final.t,
        final.steps,
        final.reached,
        final.collided,
        ~final.reached & ~final.collided,
        nus,
        res,
        infeas,
        iters,
    )


def episode(robot: RobotConfig, st: Static, p: EpisodeParams, policy=None, theta=None) -> Trace:
    """Run one closed-loop episode (fixed or real-time plant mode); pure, jit- and vmap-able.

    ``policy(theta, HorizonInputs) -> ν`` (static callable; ``theta`` traced) replaces
    Algorithm 1 and the fixed horizon: ν is clipped to [N_min, N_max]; the solver gets ν
    itself under a relaxed horizon (``st.solver.temperature`` > 0) and round(ν) otherwise.
    """
    loop = Loop(robot, st, p, policy, theta)
    init = loop.init()
    if st.early_stop:
        # Stops once the episode is done (under vmap, once every episode of the batch is),
        # instead of computing masked steps up to S.
        step = jax.jit(loop.step)  # jitted: the loop body reuses the trace eval_shape makes
        _, rec0 = jax.eval_shape(step, init)
        bufs = jax.tree.map(lambda r: jnp.zeros((st.steps, *r.shape), r.dtype), rec0)

        def w_cond(state):
            i, c, _ = state
            return (i < st.steps) & ~c.done

        def w_body(state):
            i, c, bufs = state
            c, rec = step(c)
            return i + 1, c, jax.tree.map(lambda b, r: b.at[i].set(r), bufs, rec)

        _, final, recs = jax.lax.while_loop(w_cond, w_body, (jnp.asarray(0), init, bufs))
    else:
        final, recs = jax.lax.scan(loop.step, init, jnp.arange(st.steps))
    return trace_of(recs, final)


def safe_fun(trace: Trace, p: EpisodeParams, c2: float, c3: float):
    """The paper's safeFun of one traced episode, in JAX (as :func:`vhmpc_jax.metrics.safe_fun`).

    Σ exp(−C2·d + C3) over the recorded points (every solve's state and the final state),
    d the distance to the nearest obstacle boundary.
    """
    pts = jnp.concatenate([trace.x, trace.x_final[None]])
    used = jnp.concatenate([trace.active, jnp.ones((1,), bool)])
    d = jax.vmap(lambda x: jnp.min(_distances(p, x)))(pts)
    return jnp.sum(jnp.where(used, jnp.exp(-c2 * d + c3), 0.0))


def episode_params(
    scenario: Scenario,
    robot: RobotConfig,
    horizon: int | None,
    cbf: bool,
    capacity: int,
) -> EpisodeParams:
    """NumPy inputs for one episode (stack several along a new axis to batch them)."""
    codes, params, valid = pack(scenario.obstacles, capacity)
    rule = robot.horizon_rule
    return EpisodeParams(
        start=np.asarray(scenario.start, float),
        goal=np.asarray(scenario.goal, float),
        codes=codes,
        params=params,
        valid=valid,
        time_limit=np.asarray(scenario.time_limit, float),
        k=np.asarray(rule.k, float),
        large_per_size=np.asarray(rule.large_per_size, float),
        fixed_horizon=np.asarray(-1 if horizon is None else horizon, np.int32),
        gamma=np.asarray(robot.cbf_gamma if cbf else 1.0, float),
    )


def with_rule(p: EpisodeParams, k: float, large_per_size: float) -> EpisodeParams:
    """Episode inputs with Algorithm 1's k and largeHorizon (per unit of obstacle size) replaced."""
    return p._replace(k=np.asarray(k, float), large_per_size=np.asarray(large_per_size, float))


def stack(items: list[EpisodeParams]) -> EpisodeParams:
    """Stack episode inputs along a new leading batch axis."""
    return EpisodeParams(*(np.stack(f) for f in zip(*items, strict=True)))


BATCH_AXIS = "batch"


def batched_episodes(robot: RobotConfig, st: Static, policy=None):
    """``episode`` vmapped over a leading batch axis (named, so the solver can branch on the batch).

    With a horizon ``policy`` the function takes ``(params, theta)``, theta shared by the batch.
    """
    st = st._replace(solver=st.solver._replace(batch_axis=BATCH_AXIS))
    if policy is not None:
        return jax.vmap(lambda p, th: episode(robot, st, p, policy, th), (0, None), axis_name=BATCH_AXIS)
    return jax.vmap(lambda p: episode(robot, st, p), axis_name=BATCH_AXIS)


def sharded(robot: RobotConfig, st: Static):
    """(jitted batched episodes with the batch sharded over every device, device count)."""
    fn = batched_episodes(robot, st)
    sharding = batch_sharding(BATCH_AXIS)
    if sharding is None:
        return jax.jit(fn), 1
    return jax.jit(fn, in_shardings=sharding, out_shardings=sharding), sharding.num_devices


def batch_sharding(axis: str):
    """A leading batch axis named ``axis`` split over every device (of every process,
    :mod:`vhmpc_jax.hosts`), None where there is one device."""
    devices = jax.devices()
    if len(devices) == 1:
        return None
    mesh = jax.sharding.Mesh(np.array(devices), (axis,))
    return jax.sharding.NamedSharding(mesh, jax.sharding.PartitionSpec(axis))


def pad_batch(params: EpisodeParams, multiple: int) -> tuple[EpisodeParams, int]:
    """``params`` (B, ...) padded with copies of its last episode up to a multiple of
    ``multiple``, and the number of copies."""
    pad = (-params.start.shape[0]) % multiple
    if pad:
        params = jax.tree.map(lambda a: jnp.concatenate([a, jnp.repeat(a[-1:], pad, axis=0)]), params)
    return params, pad


def make_runner(robot: RobotConfig, st: Static):
    """A jit-compiled function: batched EpisodeParams (B, ...) → batched Trace.

    The batch axis is sharded over every visible device (``jax.sharding``; on a CPU one
    device per core, see :mod:`vhmpc_jax`); a batch is padded with copies of its last
    episode up to a multiple of the device count and the padding is dropped from the
    result. Under ``jax.distributed`` the devices of every process take part: each
    process passes the same whole batch and gets every episode back, as NumPy arrays
    (:mod:`vhmpc_jax.hosts`; a batch that differs between processes is refused).
    """
    jitted, n_dev = sharded(robot, st)

    def run(params: EpisodeParams) -> Trace:
        check_static(params, st, "the batched loop's episodes")
        b = params.start.shape[0]
        params, pad = pad_batch(params, n_dev)
        if hosts.process_count() > 1:
            hosts.check_same(params, "the batched loop's episodes")
            out = hosts.to_host(jitted(hosts.to_global(params, batch_sharding(BATCH_AXIS))))
        else:
            out = jitted(params)
        return jax.tree.map(lambda a: a[:b], out) if pad else out

    run.jitted = jitted  # e.g. jitted._cache_size(): one compilation per batch shape
    return run


def to_episode(
    trace: Trace,
    index: int,
    scenario: Scenario,
    robot: RobotConfig,
    horizon: int | None,
    cbf: bool,
    mode: str = "fixed",
):
    """Episode ``index`` of a batched trace as a reference :class:`Episode` (NumPy).

    Metrics, files and figures then come from the same code as for IPOPT. The JAX loop
    has no per-solve wall time, so ``solve_ms`` holds the timing model's τ(N) (in the
    real-time mode the rate it reports is therefore the modelled one).
    """
    from vhmpc_jax.loop.reference import ControllerSpec, Episode, summarize, timing_model

    tr = jax.tree.map(lambda a: np.asarray(a)[index], trace)
    m = tr.active
    horizons = tr.horizon[m].astype(int)
    steps = int(m.sum())
    ep = Episode(
        scenario=scenario,
        robot=robot,
        spec=ControllerSpec(horizon, cbf, mode),
        t=tr.t[m],
        x=tr.x[m],
        u=tr.u[m],
        horizon=horizons,
        solve_ms=timing_model().solve_time(horizons.astype(float)) * 1e3,
        status=tr.status[m],
        ipopt_status=["" for _ in range(steps)],
        x_final=tr.x_final,
        t_final=float(tr.t_final),
        reached_goal=bool(tr.reached_goal),
        collided=bool(tr.collided),
        timed_out=bool(tr.timed_out),
    )
    ep.summary = summarize(ep) | {
        "solver": "jax",
        "max_violation_m": float(tr.violation[m].max(initial=0.0)),
        "infeasible_solves": int(tr.infeasible[m].sum()),
    }
    return ep


def run_scenarios(
    robot: RobotConfig,
    jobs: list[tuple[Scenario, int | None, bool]],
    capacity: int | None = None,
    solver: jaxmpc.Options | None = None,
    rules: list[tuple[float, float]] | None = None,
    mode: str = "fixed",
    lanes: int | tuple[int, ...] | None = None,
    share: bool = False,
    classes: tuple[int, ...] | None = None,
    class_shares: tuple[float, ...] | None = None,
) -> list:
    """Run (scenario, horizon, cbf) jobs in one batched call; returns reference Episodes.

    ``rules`` optionally gives each job its own Algorithm 1 (k, largeHorizon) per unit size;
    ``mode`` is the plant mode (the real-time mode advances by the timing model's τ(N));
    ``lanes``: through that many lanes of :mod:`vhmpc_jax.loop.pool` (the tuner's JAX
    evaluator) instead of one lockstep batch; ``share``: that pool shares the steps the
    jobs' horizon choices have in common (as the tuner's evaluator does); ``classes``,
    ``class_shares``: that pool's horizon classes (:func:`vhmpc_jax.loop.pool.run_pool`).
    """
    capacity = capacity or max(1, max(len(s.obstacles) for s, _, _ in jobs))
    st = static_for(robot, max(s.time_limit for s, _, _ in jobs), mode, solver)
    params = [episode_params(s, robot, n, cbf, capacity) for s, n, cbf in jobs]
    if rules is not None:
        params = [with_rule(p, k, big) for p, (k, big) in zip(params, rules, strict=True)]
    if lanes is None:
        trace = _runner(robot, st)(jax.tree.map(jnp.asarray, stack(params)))
    else:
        from vhmpc_jax.loop import pool

        run = pool.make_pool_runner(robot, st, lanes, share, classes=classes, class_shares=class_shares)
        trace = run(jax.tree.map(jnp.asarray, stack(params)))
    return [to_episode(trace, i, s, robot, n, cbf, mode) for i, (s, n, cbf) in enumerate(jobs)]


_RUNNERS: dict = {}


def _runner(robot: RobotConfig, st: Static):
    key = (robot, st)
    if key not in _RUNNERS:
        _RUNNERS[key] = make_runner(robot, st)
    return _RUNNERS[key]
