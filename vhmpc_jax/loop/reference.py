"""The closed loop around the IPOPT reference controller.

Notation
--------
x_t : plant state (3,) at simulated time t, s
u_t : command (2,) applied to the plant
N_t : horizon of the solve made at t (Algorithm 1 or fixed)
T   : MPC period, s

Plant modes
-----------
``fixed``    : each solve is followed by T seconds of plant motion under its first control
               (the plant and the prediction model are the same RK4 step).
``realtime`` : the paper's free-running loop: while a solve runs (its measured wall time
               τ), the plant moves under the *previous* command; then the new command
               takes over. Simulated time advances by τ per solve, so num_solves / time is
               the solve rate the paper reports in Table 1.

A run ends when ‖x − goal‖ ≤ goal_tolerance (reached), when the robot disc overlaps an
obstacle by more than collision_tolerance (collided), or at the time limit (timed out).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Literal

import numpy as np

from vhmpc_jax import metrics
from vhmpc_jax.config import RobotConfig, Scenario, check_compatible
from vhmpc_jax.dynamics import integrate
from vhmpc_jax.horizon import Plan, cold_start, expanded_horizon, select_horizon, warm_start
from vhmpc_jax.obstacles import distances
from vhmpc_jax.problem import SolveStatus, goal_error
from vhmpc_jax.solvers.ipopt import IpoptMPC
from vhmpc_jax.timing import TimingModel, load_timing

Mode = Literal["fixed", "realtime"]

# The released code re-solves from a goal-repeated guess when IPOPT returns u_0 ≈ 0 while
# the robot is farther than this from the goal (a stalled local optimum).
STALL_GOAL_DISTANCE = 0.2
STALL_CONTROL = 1e-9


@dataclass(frozen=True)
class ControllerSpec:
    """Which controller to run: a fixed horizon or Algorithm 1 (``horizon=None``)."""

    horizon: int | None = None
    cbf: bool = False
    mode: Mode = "fixed"

    @property
    def label(self) -> str:
        name = "N vary" if self.horizon is None else f"N = {self.horizon}"
        return name + (" (barrier)" if self.cbf else "")

    @property
    def slug(self) -> str:
        name = "var" if self.horizon is None else f"N{self.horizon}"
        return name + ("_cbf" if self.cbf else "")


@dataclass
class Episode:
    """Everything one closed-loop run recorded; one row per solve, plus the final state."""

    scenario: Scenario
    robot: RobotConfig
    spec: ControllerSpec
    t: np.ndarray  # (M,) s, time of each solve
    x: np.ndarray  # (M, 3) state at each solve
    u: np.ndarray  # (M, 2) command computed by each solve
    horizon: np.ndarray  # (M,) horizon of each solve
    solve_ms: np.ndarray  # (M,) wall time of each controller step, ms
    status: np.ndarray  # (M,) SolveStatus codes
    ipopt_status: list[str]  # (M,) IPOPT's return status of the last call of each step
    x_final: np.ndarray  # (3,) state when the run ended
    t_final: float
    reached_goal: bool
    collided: bool
    timed_out: bool
    solver_builds: int = 0
    build_s: float = 0.0
    summary: dict = field(default_factory=dict)

    @property
    def points(self) -> np.ndarray:
        """Recorded positions (M+1, 2): every solve's state and the final state."""
        return np.concatenate([self.x[:, :2], self.x_final[None, :2]])


def reachable_horizons(robot: RobotConfig, scenario: Scenario, spec: ControllerSpec) -> list[int]:
    """Every horizon the controller can ask for on this scenario (built before the run)."""
    if spec.horizon is not None:
        return [spec.horizon]
    out = {robot.horizon_min}
    for ob in scenario.obstacles:
        out.add(expanded_horizon(robot.horizon_rule, ob.size, robot.horizon_max, robot.horizon_min))
    return sorted(out)


def mpc_step(solver: IpoptMPC, x: np.ndarray, goal: np.ndarray, guess: Plan) -> tuple[Plan, SolveStatus, str]:
    """One controller step: warm solve, stall and cold retries, fallback to ``guess``.

    ``guess`` is the shifted previous plan; if every solve fails it is applied as is.
    """
    n = guess.horizon
    res = solver.solve(x, goal, guess)
    if res.success:
        if np.all(np.abs(res.plan.U[0]) < STALL_CONTROL) and goal_error(x, goal) > STALL_GOAL_DISTANCE:
            stall_guess = Plan(np.repeat(goal[None, :], n + 1, axis=0), np.zeros((n, 2)))
            retry = solver.solve(x, goal, stall_guess, retry=True)
            if retry.success:
                return retry.plan, SolveStatus.STALL_RESTART, retry.return_status
        return res.plan, SolveStatus.SOLVED, res.return_status
    cold = solver.solve(x, goal, cold_start(x, n), retry=True)
    if cold.success:
        return cold.plan, SolveStatus.COLD_RESTART, cold.return_status
    return guess, SolveStatus.FALLBACK, cold.return_status


@dataclass(frozen=True)
class LoopState:
    """What the closed loop carries from one control step to the next."""

    x: np.ndarray  # (3,) plant state
    t: float  # simulated time, s
    steps: int  # solves made so far
    u_applied: np.ndarray  # (2,) command the plant runs (the real-time mode's previous one)
    prev_plan: Plan | None  # last solve's plan, for the warm start
    prev_dist: np.ndarray | None  # distances to the obstacles at the last solve


@dataclass(frozen=True)
class StepRow:
    """One solve's row of the episode: the state it started from and what it decided."""

    t: float
    x: np.ndarray
    u: np.ndarray
    horizon: int
    ms: float
    status: int
    ipopt_status: str


def initial_state(scenario: Scenario) -> LoopState:
    return LoopState(np.asarray(scenario.start, dtype=float), 0.0, 0, np.zeros(2), None, None)


def finished(state: LoopState, scenario: Scenario, robot: RobotConfig) -> tuple[bool, bool]:
    """(done, reached): the goal is reached or the time limit is up, before this step's solve."""
    if goal_error(state.x, np.asarray(scenario.goal, dtype=float)) <= robot.goal_tolerance:
        return True, True
    return state.t >= scenario.time_limit, False


def choose_horizon(
    state: LoopState, scenario: Scenario, robot: RobotConfig, spec: ControllerSpec, horizon_fn=None
) -> tuple[int, np.ndarray]:
    """The horizon at this state, and the obstacle distances: ``horizon_fn(x)`` when given,
    else the fixed horizon, else Algorithm 1's."""
    dist = distances(scenario.obstacles, state.x[:2])
    if horizon_fn is not None:
        return int(horizon_fn(state.x)), dist
    if spec.horizon is not None:
        return spec.horizon, dist
    sizes = [ob.size for ob in scenario.obstacles]
    n = select_horizon(robot.horizon_rule, dist, state.prev_dist, sizes, robot.horizon_min, robot.horizon_max)
    return n, dist


def advance(
    state: LoopState,
    n: int,
    dist: np.ndarray,
    solver: IpoptMPC,
    scenario: Scenario,
    robot: RobotConfig,
    spec: ControllerSpec,
    clock: TimingModel | None = None,
) -> tuple[StepRow, LoopState, bool]:
    """One control step at horizon ``n``: solve, record, move the plant. Returns the row,
    the next state and whether the robot collided on the way."""
    t_step = time.perf_counter()
    goal = np.asarray(scenario.goal, dtype=float)
    T = robot.period
    guess = warm_start(state.prev_plan, state.x, n, 1 if spec.mode == "fixed" else 0)
    plan, status, ip_status = mpc_step(solver, state.x, goal, guess)
    step_s = time.perf_counter() - t_step
    if clock is not None:
        step_s = float(clock.solve_time(n))
    u = plan.U[0].copy()
    row = StepRow(state.t, state.x, u, n, step_s * 1e3, int(status), ip_status)
    steps = state.steps + 1
    if spec.mode == "fixed":
        x = integrate(state.x, u, T, T)
        t, u_applied = steps * T, state.u_applied  # exact multiples of T, no accumulated rounding
    else:
        x = integrate(state.x, state.u_applied, step_s, T)
        t, u_applied = state.t + step_s, u
    collided = False
    if scenario.obstacles:
        clearance = float(distances(scenario.obstacles, x[:2]).min()) - robot.robot_radius
        collided = clearance < -robot.collision_tolerance
    return row, LoopState(x, t, steps, u_applied, plan, dist), collided


def make_episode(
    scenario: Scenario,
    robot: RobotConfig,
    spec: ControllerSpec,
    rows: list[StepRow],
    final: LoopState,
    reached: bool,
    collided: bool,
    solver_builds: int = 0,
    build_s: float = 0.0,
) -> Episode:
    """The recorded episode (with its summary) from its rows and the state it ended in."""
    ep = Episode(
        scenario=scenario,
        robot=robot,
        spec=spec,
        t=np.array([r.t for r in rows], dtype=float),
        x=np.array([r.x for r in rows], dtype=float).reshape(-1, 3),
        u=np.array([r.u for r in rows], dtype=float).reshape(-1, 2),
        horizon=np.array([r.horizon for r in rows], dtype=int),
        solve_ms=np.array([r.ms for r in rows], dtype=float),
        status=np.array([r.status for r in rows], dtype=int),
        ipopt_status=[r.ipopt_status for r in rows],
        x_final=final.x,
        t_final=final.t,
        reached_goal=reached,
        collided=collided,
        timed_out=not reached and not collided,
        solver_builds=solver_builds,
        build_s=build_s,
    )
    ep.summary = summarize(ep)
    return ep


def run_episode(
    scenario: Scenario,
    robot: RobotConfig,
    spec: ControllerSpec,
    solver: IpoptMPC | None = None,
    clock: TimingModel | None = None,
    horizon_fn=None,
) -> Episode:
    """Run one closed loop with the IPOPT controller and return the recorded episode.

    ``solver`` may be passed to reuse built solvers across runs on the same obstacle kinds.
    ``clock``: in the real-time mode, take each step's duration from this timing model's
    τ(N) instead of the measured wall time (what the JAX real-time loop does), so the run
    is deterministic and comparable with it. ``horizon_fn(x) -> int``, called once per
    control step in order, replaces Algorithm 1 (e.g. a learned horizon policy).
    """
    check_compatible(scenario, robot)
    if spec.horizon is not None and not robot.horizon_min <= spec.horizon <= robot.horizon_max:
        raise ValueError(
            f"horizon {spec.horizon} outside [horizon_min, horizon_max] = "
            f"[{robot.horizon_min}, {robot.horizon_max}] of {robot.source or robot.name}"
        )
    if solver is None:
        solver = IpoptMPC(robot, scenario.obstacles, cbf=spec.cbf)
    else:
        solver.set_obstacles(scenario.obstacles)
    if horizon_fn is None:
        solver.prepare(reachable_horizons(robot, scenario, spec))
    else:
        solver.prepare(list(range(robot.horizon_min, robot.horizon_max + 1)))
    builds_before = solver.builds

    state = initial_state(scenario)
    rows: list[StepRow] = []
    reached = collided = False
    while not collided:
        done, reached = finished(state, scenario, robot)
        if done:
            break
        n, dist = choose_horizon(state, scenario, robot, spec, horizon_fn)
        row, state, collided = advance(state, n, dist, solver, scenario, robot, spec, clock)
        rows.append(row)
    return make_episode(
        scenario, robot, spec, rows, state, reached, collided, solver.builds - builds_before, solver.build_s
    )


_TIMING: list[TimingModel] = []


def timing_model() -> TimingModel:
    """The shipped solve-time model (configs/timing/default.json), read once."""
    if not _TIMING:
        _TIMING.append(load_timing())
    return _TIMING[0]


def summarize(ep: Episode) -> dict:
    """The run's metrics under the documented ``summary.json`` keys."""
    obj = ep.robot.objectives
    pts = ep.points
    num = len(ep.t)
    compute_s = float(ep.solve_ms.sum() / 1e3)
    # realtime: simulated time is the sum of step times, so this is the paper's
    # mpciter / totalTime; fixed: the same solves per second of controller compute.
    solves_per_s = num / compute_s if compute_s > 0 else float("nan")
    # realTimeFun: the measured rate in the real-time mode (the paper's measure); in the
    # fixed mode the timing model's rate, so the objective is deterministic and the same
    # for the IPOPT and the JAX loops.
    modelled = timing_model().solves_per_s(ep.horizon)
    rate = solves_per_s if ep.spec.mode == "realtime" else modelled
    counts = {s.name.lower(): int(np.sum(ep.status == int(s))) for s in SolveStatus}
    return {
        "scenario": ep.scenario.name,
        "robot": ep.robot.name,
        "solver": "ipopt",
        "horizon": "var" if ep.spec.horizon is None else ep.spec.horizon,
        "cbf": ep.spec.cbf,
        "mode": ep.spec.mode,
        "reached_goal": ep.reached_goal,
        "collided": ep.collided,
        "timed_out": ep.timed_out,
        "time_to_goal_s": ep.t_final if ep.reached_goal else None,
        "total_time_s": ep.t_final,
        "num_solves": num,
        "solves_per_s": solves_per_s,
        "rms_curvature": metrics.rms_curvature(pts),
        "rms_curvature_en_route": metrics.rms_curvature_en_route(pts, np.asarray(ep.scenario.goal)),
        "min_clearance_m": metrics.min_clearance(pts, ep.scenario.obstacles, ep.robot.robot_radius),
        "path_length_m": metrics.path_length(pts),
        "modelled_solves_per_s": modelled,
        "real_time_fun": metrics.real_time_fun(rate, obj),
        "safe_fun": metrics.safe_fun(pts, ep.scenario.obstacles, obj),
        "horizons": [int(n) for n in ep.horizon],
        "solve_status_counts": counts,
        "mean_solve_ms": float(ep.solve_ms.mean()) if num else float("nan"),
        "solver_builds_during_run": ep.solver_builds,
    }
