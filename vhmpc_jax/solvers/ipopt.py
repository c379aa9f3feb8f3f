"""The reference MPC solver: CasADi multiple shooting solved by IPOPT.

Notation
--------
N          : horizon; one IPOPT solver is built per (N, obstacle kinds, CBF) and reused
w          : decision vector = [X (N+1, 3) row-major, U (N, 2) row-major]
p          : parameters = [x0 (3), goal (3), obstacle params (n_obs, 4) row-major]
g          : constraints = [X_0 − x0 (3), X_{k+1} − RK4(X_k, U_k) (3N), obstacle (n_obs·N)]

Obstacle positions and sizes are parameters, so moving an obstacle or changing the
goal never rebuilds a solver; only a new horizon or a new set of obstacle kinds does,
and :meth:`IpoptMPC.prepare` builds those before the first solve.
"""

from __future__ import annotations

import time
from collections.abc import Iterable
from dataclasses import dataclass

import casadi as ca
import numpy as np

from vhmpc_jax import problem
from vhmpc_jax.config import ConfigError, RobotConfig
from vhmpc_jax.dynamics import unicycle_rk4_step
from vhmpc_jax.horizon import Plan, carry_over_indices
from vhmpc_jax.obstacles import Obstacle
from vhmpc_jax.ops import casadi_ops


@dataclass(frozen=True)
class IpoptResult:
    """One IPOPT call: the plan, IPOPT's verdict, and the wall time of the call in s."""

    plan: Plan
    success: bool
    return_status: str
    iterations: int
    wall_s: float
    max_violation: float


@dataclass
class _Built:
    solver: ca.Function
    lbg: np.ndarray
    ubg: np.ndarray
    lbx: np.ndarray
    ubx: np.ndarray
    constraints: ca.Function  # w, p -> g, for checking a solution

    def __post_init__(self):
        # the bounds converted to CasADi matrices once, not on every solve
        self.bounds = {k: ca.DM(getattr(self, k)) for k in ("lbx", "ubx", "lbg", "ubg")}


class IpoptMPC:
    """Builds and caches one IPOPT solver per horizon; solves warm-started problems.

    ``cbf=True`` uses the discrete CBF constraint with the robot file's γ. ``codegen=True``
    compiles the NLP's functions (cost, constraints, their derivatives) to C with CasADi's
    JIT and the system compiler, instead of CasADi's virtual machine: the same problem,
    a faster evaluation per IPOPT iteration (``python -m vhmpc_jax.deploy.bench``).
    """

    # IPOPT options of the solvers that start from the previous solve's multipliers (the
    # deploy controller's). MUMPS's own row/column scaling is off too, and IPOPT takes the
    # linear solver's step without computing its residual (``fast_step_computation``):
    # this problem's KKT systems are small and well scaled, and both shorten each solve
    # with the same first controls (``python -m vhmpc_jax.deploy.bench``: p50, and
    # max_u0_diff against the plain build).
    WARM_OPTIONS = {
        "warm_start_init_point": "yes",
        "warm_start_bound_push": 1e-6,
        "warm_start_mult_bound_push": 1e-6,
        "mu_init": 1e-6,
        "mumps_scaling": 0,
        "mumps_permuting_scaling": 0,
        "fast_step_computation": "yes",
    }
    # CasADi's own options for those solvers: no multipliers of the parameters (one
    # derivative evaluation after every solve that nothing here reads).
    WARM_NLPSOL_OPTIONS = {"calc_lam_p": False}

    def __init__(
        self,
        robot: RobotConfig,
        obstacles: tuple[Obstacle, ...],
        cbf: bool = False,
        codegen: bool = False,
        warm_duals: bool = False,
        report_violation: bool = True,
    ):
        self.robot = robot
        self.codegen = codegen
        # The largest constraint violation of each solution (IpoptResult.violation, NaN when
        # off): ~0.07 ms a solve, which the deploy controller, whose latency budget is 2 ms
        # and which does not use it, leaves out.
        self.report_violation = report_violation
        # Warm-start IPOPT's multipliers too (``warm_start_init_point``), from the previous
        # solve's, shifted and resized like the plan: the same solutions (to IPOPT's tolerance along
        # the paper's loops) in fewer iterations (tested). Used by the deploy controller;
        # the reference loop, like the paper's code, starts the multipliers afresh.
        self.warm_duals = warm_duals
        self._duals: tuple[int, np.ndarray, np.ndarray] | None = None  # (n, lam_g, lam_x)
        self._warm_cache: dict[int, _Built] = {}
        self.kinds = tuple(ob.kind for ob in obstacles)
        self.obstacle_params = np.array([ob.params for ob in obstacles], dtype=float).reshape(-1)
        self.cbf = cbf
        self._cache: dict[int, _Built] = {}
        self.builds = 0
        self.build_s = 0.0

    def set_obstacles(self, obstacles: tuple[Obstacle, ...]) -> None:
        """Move or resize obstacles (same kinds, same order) without rebuilding anything."""
        kinds = tuple(ob.kind for ob in obstacles)
        if kinds != self.kinds:
            raise ValueError(f"obstacle kinds {kinds} differ from the built solvers' {self.kinds}")
        self.obstacle_params = np.array([ob.params for ob in obstacles], dtype=float).reshape(-1)

    def _get(self, n: int, warm: bool = False) -> _Built:
        cache = self._warm_cache if warm else self._cache
        if n not in cache:
            t0 = time.perf_counter()
            cache[n] = self._build(n, warm)
            self.build_s += time.perf_counter() - t0
            self.builds += 1
        return cache[n]

    def prepare(self, horizons: Iterable[int]) -> None:
        """Build the solvers for ``horizons`` now, so no solve ever pays for a build."""
        for n in horizons:
            self._get(int(n))
            if self.warm_duals:
                self._get(int(n), warm=True)

    def forget(self) -> None:
        """Drop the multipliers kept for the next warm start (a new run begins)."""
        self._duals = None

    def _shifted_duals(self, n: int) -> tuple[np.ndarray, np.ndarray] | None:
        """The previous solve's multipliers for horizon n: shifted one stage, resized."""
        if self._duals is None:
            return None
        m, lam_g, lam_x = self._duals
        k = len(self.kinds)
        _, iu = carry_over_indices(np, m, n, 1)
        ix, _ = carry_over_indices(np, m, n, 1)
        dyn = lam_g[3 : 3 + 3 * m].reshape(m, 3)[iu].reshape(-1)
        obs = lam_g[3 + 3 * m :].reshape(m, k)[iu].reshape(-1)
        lx = lam_x[: 3 * (m + 1)].reshape(m + 1, 3)[ix].reshape(-1)
        lu = lam_x[3 * (m + 1) :].reshape(m, 2)[iu].reshape(-1)
        return np.concatenate([lam_g[:3], dyn, obs]), np.concatenate([lx, lu])

    def _build(self, n: int, warm: bool = False) -> _Built:
        ops = casadi_ops()
        rb = self.robot
        n_obs = len(self.kinds)
        X = ca.SX.sym("X", 3, n + 1)
        U = ca.SX.sym("U", 2, n)
        P = ca.SX.sym("P", 6 + 4 * n_obs)
        x0, goal = P[0:3], P[3:6]
        obs = [P[6 + 4 * j : 10 + 4 * j] for j in range(n_obs)]
        gamma = rb.cbf_gamma if self.cbf else None

        cost = 0
        g_init = [X[:, 0] - x0]
        g_dyn, g_obs = [], []
        for k in range(n):
            cost += problem.stage_cost(ops, X[:, k], U[:, k], goal, rb.q, rb.r)
            g_dyn.append(X[:, k + 1] - unicycle_rk4_step(ops, X[:, k], U[:, k], rb.period))
            for j, kind in enumerate(self.kinds):
                g_obs.append(
                    problem.obstacle_constraint(
                        ops, kind, obs[j], X[:, k], X[:, k + 1], rb.robot_radius, gamma
                    )
                )
        cost += problem.terminal_cost(ops, X[:, n], goal, rb.p)
        w = ca.vertcat(ca.vec(X), ca.vec(U))
        g = ca.vertcat(*g_init, *g_dyn, *g_obs)
        n_eq = 3 * (n + 1)
        lbg = np.zeros(n_eq + len(g_obs))
        ubg = np.concatenate([np.zeros(n_eq), np.full(len(g_obs), np.inf)])
        lbx = np.concatenate([np.full(3 * (n + 1), -np.inf), np.tile(rb.u_min, n)])
        ubx = np.concatenate([np.full(3 * (n + 1), np.inf), np.tile(rb.u_max, n)])
        opts = {"ipopt": {"sb": "yes", **dict(rb.ipopt)}, "print_time": False}
        if warm:
            opts["ipopt"] |= self.WARM_OPTIONS
            opts |= self.WARM_NLPSOL_OPTIONS
        if self.codegen:
            opts |= {"jit": True, "compiler": "shell", "jit_options": {"flags": ["-O2"], "verbose": False}}
        try:
            solver = ca.nlpsol(
                f"mpc_N{n}{'_warm' if warm else ''}", "ipopt", {"x": w, "p": P, "f": cost, "g": g}, opts
            )
        except RuntimeError as exc:
            reason = str(exc).strip().splitlines()[-1].split(": ", 1)[-1]
            raise ConfigError(
                f"{rb.source or rb.name}: table 'ipopt': expected IPOPT options, IPOPT says: {reason}"
            ) from None
        constraints = ca.Function(f"g_N{n}", [w, P], [g])
        return _Built(solver, lbg, ubg, lbx, ubx, constraints)

    def params(self, x0: np.ndarray, goal: np.ndarray) -> np.ndarray:
        return np.concatenate([np.asarray(x0, float), np.asarray(goal, float), self.obstacle_params])

    def solve(self, x0: np.ndarray, goal: np.ndarray, guess: Plan, retry: bool = False) -> IpoptResult:
        """Solve the problem of horizon ``guess.horizon`` from the initial guess ``guess``.

        ``retry``: a stall or cold restart; with ``warm_duals`` it starts the multipliers
        afresh (the previous ones belong to the guess that failed).
        """
        n = guess.horizon
        duals = self._shifted_duals(n) if self.warm_duals and not retry else None
        b = self._get(n, warm=duals is not None)
        w0 = np.concatenate([guess.X.reshape(-1), guess.U.reshape(-1)])
        p = self.params(x0, goal)
        extra = {} if duals is None else {"lam_g0": duals[0], "lam_x0": duals[1]}
        t0 = time.perf_counter()
        sol = b.solver(x0=w0, p=p, **b.bounds, **extra)
        wall = time.perf_counter() - t0
        stats = b.solver.stats()
        w = np.asarray(sol["x"]).reshape(-1)
        plan = Plan(w[: 3 * (n + 1)].reshape(n + 1, 3), w[3 * (n + 1) :].reshape(n, 2))
        viol = self.violation(w, p, b) if self.report_violation else float("nan")
        ok = bool(stats.get("success", False)) and np.all(np.isfinite(w))
        if self.warm_duals:
            lam = (np.asarray(sol["lam_g"]).reshape(-1), np.asarray(sol["lam_x"]).reshape(-1))
            self._duals = (n, *lam) if ok and all(np.all(np.isfinite(v)) for v in lam) else None
        return IpoptResult(
            plan,
            ok,
            str(stats.get("return_status", "unknown")),
            int(stats.get("iter_count", -1)),
            wall,
            viol,
        )

    def violation(self, w: np.ndarray, p: np.ndarray, built: _Built | None = None) -> float:
        """Largest violation of any constraint (equality or obstacle) at ``w``."""
        b = built or self._get((len(w) - 3) // 5)
        g = np.asarray(b.constraints(w, p)).reshape(-1)
        return float(max(np.max(b.lbg - g), np.max(g - b.ubg), 0.0))
