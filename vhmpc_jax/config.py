"""TOML configuration: scenarios, scenario sets and robot/controller settings.

Every file is validated once on load into frozen dataclasses; any problem raises
:class:`ConfigError` with a one-line message naming the file, the key and what was
expected. The paper's simulation values are the defaults of :class:`RobotConfig`.
"""

from __future__ import annotations

import dataclasses
import math
import tomllib
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from vhmpc_jax.obstacles import Obstacle

CONFIG_DIR = Path(__file__).resolve().parent.parent / "configs"
DEFAULT_ROBOT = CONFIG_DIR / "robot" / "paper_sim.toml"


class ConfigError(ValueError):
    """A configuration file is unreadable or invalid; the message is one line."""


_REQUIRED = object()


def _is_number(v: Any) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


class _Table:
    """One TOML table being read: typed getters, then a check for unknown keys."""

    def __init__(self, data: Any, file: str, prefix: str = ""):
        if not isinstance(data, dict):
            where = prefix.rstrip(".") or "top level"
            raise ConfigError(f"{file}: {where}: expected a table, got {_show(data)}")
        self.data, self.file, self.prefix, self.used = data, file, prefix, set()

    def fail(self, key: str, expected: str, value: Any = _REQUIRED) -> ConfigError:
        got = "it is missing" if value is _REQUIRED else f"got {_show(value)}"
        return ConfigError(f"{self.file}: key '{self.prefix}{key}': expected {expected}, {got}")

    def _raw(self, key: str, default: Any, expected: str) -> Any:
        self.used.add(key)
        if key not in self.data:
            if default is _REQUIRED:
                raise self.fail(key, expected)
            return default
        return self.data[key]

    def number(
        self,
        key: str,
        default: Any = _REQUIRED,
        check: Callable[[float], bool] = lambda v: True,
        expected: str = "a number",
    ) -> float:
        v = self._raw(key, default, expected)
        if not _is_number(v) or not check(v):
            raise self.fail(key, expected, v)
        return float(v)

    def integer(
        self,
        key: str,
        default: Any = _REQUIRED,
        check: Callable[[int], bool] = lambda v: True,
        expected: str = "an integer",
    ) -> int:
        v = self._raw(key, default, expected)
        if not isinstance(v, int) or isinstance(v, bool) or not check(v):
            raise self.fail(key, expected, v)
        return int(v)

    def string(self, key: str, default: Any = _REQUIRED, choices: tuple[str, ...] = ()) -> str:
        expected = f"one of {', '.join(repr(c) for c in choices)}" if choices else "a string"
        v = self._raw(key, default, expected)
        if not isinstance(v, str) or (choices and v not in choices) or not v:
            raise self.fail(key, expected, v)
        return v

    def vector(
        self,
        key: str,
        n: int,
        default: Any = _REQUIRED,
        check: Callable[[float], bool] = lambda v: True,
        expected: str | None = None,
    ) -> tuple[float, ...]:
        expected = expected or f"a list of {n} numbers"
        v = self._raw(key, default, expected)
        if not isinstance(v, (list, tuple)) or len(v) != n:
            raise self.fail(key, expected, v)
        if not all(_is_number(c) and check(c) for c in v):
            raise self.fail(key, expected, v)
        return tuple(float(c) for c in v)

    def table(self, key: str, required: bool = False) -> _Table:
        v = self._raw(key, _REQUIRED if required else {}, "a table")
        if not isinstance(v, dict):
            raise self.fail(key, "a table", v)
        return _Table(v, self.file, f"{self.prefix}{key}.")

    def tables(self, key: str) -> list[_Table]:
        v = self._raw(key, [], "an array of tables ([[...]])")
        if not isinstance(v, list):
            raise self.fail(key, "an array of tables ([[...]])", v)
        out = []
        for i, item in enumerate(v):
            if not isinstance(item, dict):
                raise self.fail(f"{key}[{i}]", "a table", item)
            out.append(_Table(item, self.file, f"{self.prefix}{key}[{i}]."))
        return out

    def finish(self) -> None:
        unknown = sorted(set(self.data) - self.used)
        if unknown:
            allowed = ", ".join(sorted(self.used))
            raise ConfigError(
                f"{self.file}: unknown key '{self.prefix}{unknown[0]}' (allowed here: {allowed})"
            )


def _show(v: Any) -> str:
    text = repr(v)
    return text if len(text) <= 60 else text[:57] + "..."


def _read_toml(path: str | Path) -> tuple[dict, str]:
    path = Path(path)
    name = str(path)
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise ConfigError(f"{name}: file not found") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise ConfigError(f"{name}: cannot read the file ({exc})") from None
    try:
        return tomllib.loads(text), name
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{name}: not valid TOML ({exc})") from None


# --------------------------------------------------------------------------- scenarios


@dataclass(frozen=True)
class Scenario:
    """A navigation task: start and goal poses, a time limit and static obstacles."""

    name: str
    start: tuple[float, float, float]
    goal: tuple[float, float, float]
    obstacles: tuple[Obstacle, ...]
    time_limit: float = 30.0
    source: str = ""

    def with_start(self, start: tuple[float, float, float], name: str | None = None) -> Scenario:
        return dataclasses.replace(self, start=tuple(float(s) for s in start), name=name or self.name)


def _read_obstacles(top: _Table) -> tuple[Obstacle, ...]:
    obstacles = []
    for ot in top.tables("obstacles"):
        kind = ot.string("type", choices=("box", "circle"))
        if kind == "box":
            lo = ot.vector("min", 2)
            hi = ot.vector("max", 2)
            if not (hi[0] > lo[0] and hi[1] > lo[1]):
                raise ot.fail("max", f"a corner strictly above and right of min {list(lo)}", list(hi))
            obstacles.append(Obstacle.box(lo, hi))
        else:
            center = ot.vector("center", 2)
            radius = ot.number("radius", check=lambda v: v > 0, expected="a positive radius in m")
            obstacles.append(Obstacle.circle(center, radius))
        ot.finish()
    return tuple(obstacles)


def _check_pose_free(top: _Table, key: str, pose: tuple[float, ...], obstacles) -> None:
    for i, ob in enumerate(obstacles):
        if float(ob.signed_distance(np.array(pose[:2]))) <= 0.0:
            raise top.fail(
                key,
                f"a pose outside every obstacle (it lies inside obstacles[{i}], a {ob.kind})",
                list(pose),
            )


def _scenario_from_table(top: _Table, name: str) -> Scenario:
    scen_name = top.string("name")
    start = top.vector("start", 3, expected="[x, y, theta] (3 numbers)")
    goal = top.vector("goal", 3, expected="[x, y, theta] (3 numbers)")
    time_limit = top.number("time_limit", 30.0, check=lambda v: v > 0, expected="a positive time in s")
    obstacles = _read_obstacles(top)
    _check_pose_free(top, "start", start, obstacles)
    _check_pose_free(top, "goal", goal, obstacles)
    top.finish()
    return Scenario(scen_name, start, goal, obstacles, time_limit, name)


def load_scenario(path: str | Path) -> Scenario:
    """Read and validate one scenario file."""
    data, name = _read_toml(path)
    return _scenario_from_table(_Table(data, name), name)


@dataclass(frozen=True)
class ScenarioSet:
    """Several scenarios evaluated together (e.g. the paper's 20 evaluation starts)."""

    name: str
    scenarios: tuple[Scenario, ...]
    source: str = ""


def random_starts(
    seed: int, count: int, x: tuple[float, float], y: tuple[float, float], theta: float
) -> np.ndarray:
    """``count`` start poses (count, 3) drawn uniformly in the open box x × y, NumPy PCG64."""
    rng = np.random.default_rng(seed)
    px = rng.uniform(x[0], x[1], size=count)
    py = rng.uniform(y[0], y[1], size=count)
    return np.stack([px, py, np.full(count, theta)], axis=1)


def load_scenario_set(path: str | Path) -> ScenarioSet:
    """Read a scenario set: a base scenario plus explicit and/or seeded random starts.

    A plain scenario file is also accepted and gives a set of one.
    """
    data, name = _read_toml(path)
    top = _Table(data, name)
    if "scenario" not in data:
        scen = _scenario_from_table(top, name)
        return ScenarioSet(scen.name, (scen,), name)
    set_name = top.string("name")
    base_ref = top.string("scenario")
    base = load_scenario(Path(name).parent / base_ref)
    starts: list[tuple[float, ...]] = []
    include = top._raw("include_base_start", True, "true or false")
    if not isinstance(include, bool):
        raise top.fail("include_base_start", "true or false", include)
    if include:
        starts.append(base.start)
    extra = top._raw("starts", [], "a list of [x, y, theta] poses")
    if not isinstance(extra, list) or not all(
        isinstance(s, list) and len(s) == 3 and all(_is_number(c) for c in s) for s in extra
    ):
        raise top.fail("starts", "a list of [x, y, theta] poses", extra)
    starts.extend(tuple(float(c) for c in s) for s in extra)
    rt = top.table("random_starts")
    if rt.data:
        count = rt.integer("count", check=lambda v: v >= 1, expected="a positive integer")
        seed = rt.integer("seed", check=lambda v: v >= 0, expected="a non-negative integer")
        xr = rt.vector("x", 2, expected="[min, max] in m with min < max")
        yr = rt.vector("y", 2, expected="[min, max] in m with min < max")
        for key, rng in (("x", xr), ("y", yr)):
            if not rng[0] < rng[1]:
                raise rt.fail(key, "[min, max] in m with min < max", list(rng))
        theta = rt.number("theta", 0.0)
        rt.finish()
        starts.extend(tuple(s) for s in random_starts(seed, count, xr, yr, theta))
    fields = _random_fields(top.table("random_obstacles"), base)
    top.finish()
    if not starts:
        raise top.fail("starts", "at least one start (base start, starts or random_starts)", [])
    scenarios = []
    for f, obstacles in enumerate(fields):
        for i, s in enumerate(starts):
            _check_pose_free(top, f"starts[{i}]", s, obstacles)
            tag = f"{base.name}#{i:02d}" if len(fields) == 1 else f"{base.name}#f{f:02d}s{i:02d}"
            scenarios.append(dataclasses.replace(base.with_start(s, name=tag), obstacles=obstacles))
    return ScenarioSet(set_name, tuple(scenarios), name)


def _random_fields(rt: _Table, base: Scenario) -> list[tuple[Obstacle, ...]]:
    """Obstacle fields of a scenario set's ``[random_obstacles]`` table (or the base's alone).

    ``fields`` fields of ``count`` obstacles each (boxes and circles alternately drawn by
    ``kinds``), sizes (box side, circle diameter) uniform in ``size``, centres uniform in
    ``x`` × ``y``, NumPy PCG64 with ``seed``; an obstacle that comes within ``clearance``
    m of the start or the goal is drawn again. ``keep_base`` keeps the base's obstacles.
    """
    if not rt.data:
        return [base.obstacles]
    fields = rt.integer("fields", check=lambda v: v >= 1, expected="a positive integer")
    count = rt.integer("count", check=lambda v: v >= 1, expected="a positive integer")
    seed = rt.integer("seed", check=lambda v: v >= 0, expected="a non-negative integer")
    ranges = {}
    for key in ("x", "y", "size"):
        ranges[key] = rt.vector(key, 2, expected="[min, max] with min < max")
        if not ranges[key][0] < ranges[key][1] or (key == "size" and ranges[key][0] <= 0):
            expected = "[min, max] with 0 < min < max" if key == "size" else "[min, max] with min < max"
            raise rt.fail(key, expected, list(ranges[key]))
    kinds = rt._raw("kinds", ["box", "circle"], "a list of 'box' and/or 'circle'")
    if not isinstance(kinds, list) or not kinds or any(k not in ("box", "circle") for k in kinds):
        raise rt.fail("kinds", "a list of 'box' and/or 'circle'", kinds)
    clearance = rt.number("clearance", 0.5, check=lambda v: v >= 0, expected="a non-negative distance in m")
    keep = rt._raw("keep_base", False, "true or false")
    if not isinstance(keep, bool):
        raise rt.fail("keep_base", "true or false", keep)
    rt.finish()
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(fields):
        obstacles = list(base.obstacles) if keep else []
        for j in range(count):
            for _attempt in range(1000):
                c = (rng.uniform(*ranges["x"]), rng.uniform(*ranges["y"]))
                size = rng.uniform(*ranges["size"])
                kind = kinds[j % len(kinds)]
                if kind == "box":
                    ob = Obstacle.box((c[0] - size / 2, c[1] - size / 2), (c[0] + size / 2, c[1] + size / 2))
                else:
                    ob = Obstacle.circle(c, size / 2)
                if all(
                    float(ob.signed_distance(np.array(p[:2]))) > clearance for p in (base.start, base.goal)
                ):
                    obstacles.append(ob)
                    break
            else:
                raise rt.fail("clearance", "a clearance the field can keep around start and goal", clearance)
        out.append(tuple(obstacles))
    return out


# --------------------------------------------------------------------------- robot


@dataclass(frozen=True)
class HorizonRule:
    """Algorithm 1's parameters, stated at the training obstacle.

    ``threshold`` (m) and ``large_horizon`` are the switching distance and the expanded
    horizon at an obstacle of size ``training_size`` (√2 m: the diagonal of the paper's
    1 m training square). Per unit of size they are k and largeHorizon of Algorithm 1.
    """

    threshold: float = 0.9
    large_horizon: int = 16
    training_size: float = math.sqrt(2.0)
    multi_obstacle: str = "max"  # "max": largest triggered horizon; "last": released code

    @property
    def k(self) -> float:
        """Algorithm 1's k: switching distance per metre of obstacle size."""
        return self.threshold / self.training_size

    @property
    def large_per_size(self) -> float:
        """Algorithm 1's largeHorizon: expanded horizon per metre of obstacle size."""
        return self.large_horizon / self.training_size


@dataclass(frozen=True)
class Objectives:
    """The paper's NSGA-II objective constants (realTimeFun, safeFun)."""

    c1: float = 200.0
    c2: float = 8.0
    c3: float = 2.0
    failure_score: float = 10000.0


DEFAULT_IPOPT: dict[str, float | int | str] = {
    # The released code's settings; max_iter bounded (released: 20000) so one stuck solve
    # cannot stall a closed loop for seconds.
    "acceptable_tol": 1e-4,
    "acceptable_obj_change_tol": 1e-4,
    "mu_init": 1e-4,
    "max_iter": 1000,
    "print_level": 0,
}


@dataclass(frozen=True)
class RobotConfig:
    """Robot and controller settings (SI units); defaults are the paper's simulation."""

    name: str = "paper-sim"
    period: float = 0.1
    v_min: float = -0.5
    v_max: float = 0.5
    omega_min: float = -math.pi / 2
    omega_max: float = math.pi / 2
    robot_radius: float = 0.2
    q: tuple[float, float, float] = (10.0, 10.0, 0.1)
    r: tuple[float, float] = (0.5, 0.05)
    p: tuple[float, float, float] = (1000.0, 1000.0, 1.0)
    horizon_min: int = 2
    horizon_max: int = 20
    goal_tolerance: float = 0.1
    collision_tolerance: float = 0.005
    cbf_gamma: float = 0.3
    horizon_rule: HorizonRule = field(default_factory=HorizonRule)
    objectives: Objectives = field(default_factory=Objectives)
    ipopt: tuple[tuple[str, Any], ...] = tuple(DEFAULT_IPOPT.items())
    source: str = ""

    @property
    def u_min(self) -> np.ndarray:
        return np.array([self.v_min, self.omega_min])

    @property
    def u_max(self) -> np.ndarray:
        return np.array([self.v_max, self.omega_max])

    def with_rule(self, threshold: float | None = None, large_horizon: int | None = None) -> RobotConfig:
        rule = self.horizon_rule
        if threshold is not None:
            rule = dataclasses.replace(rule, threshold=float(threshold))
        if large_horizon is not None:
            rule = dataclasses.replace(rule, large_horizon=int(large_horizon))
        return dataclasses.replace(self, horizon_rule=rule)


def load_robot(path: str | Path | None = None) -> RobotConfig:
    """Read and validate a robot/controller file (``configs/robot/paper_sim.toml`` if None)."""
    path = DEFAULT_ROBOT if path is None else Path(path)
    data, name = _read_toml(path)
    top = _Table(data, name)
    d = RobotConfig()
    pos = dict(check=lambda v: v > 0, expected="a positive number")
    nonneg = dict(check=lambda v: v >= 0, expected="a non-negative number")
    name_ = top.string("name", d.name)
    period = top.number("period", d.period, **pos)
    v_max = top.number("v_max", d.v_max, **pos)
    v_min = top.number("v_min", -v_max, check=lambda v: v < v_max, expected=f"a number below v_max = {v_max}")
    omega_max = top.number("omega_max", d.omega_max, **pos)
    omega_min = top.number(
        "omega_min",
        -omega_max,
        check=lambda v: v < omega_max,
        expected=f"a number below omega_max = {omega_max}",
    )
    robot_radius = top.number("robot_radius", d.robot_radius, **nonneg)
    q = top.vector("Q", 3, d.q, check=lambda v: v >= 0, expected="3 non-negative weights")
    r = top.vector("R", 2, d.r, check=lambda v: v >= 0, expected="2 non-negative weights")
    p = top.vector("P", 3, d.p, check=lambda v: v >= 0, expected="3 non-negative weights")
    n_min = top.integer("horizon_min", d.horizon_min, check=lambda v: v >= 1, expected="an integer ≥ 1")
    n_max = top.integer(
        "horizon_max",
        d.horizon_max,
        check=lambda v: v >= n_min,
        expected=f"an integer ≥ horizon_min = {n_min}",
    )
    goal_tol = top.number("goal_tolerance", d.goal_tolerance, **pos)
    coll_tol = top.number("collision_tolerance", d.collision_tolerance, **nonneg)

    ht = top.table("horizon_rule")
    dr = d.horizon_rule
    rule = HorizonRule(
        threshold=ht.number("threshold", dr.threshold, **nonneg),
        large_horizon=ht.integer(
            "large_horizon",
            dr.large_horizon,
            check=lambda v: n_min <= v <= n_max,
            expected=f"an integer in [horizon_min, horizon_max] = [{n_min}, {n_max}]",
        ),
        training_size=ht.number("training_size", dr.training_size, **pos),
        multi_obstacle=ht.string("multi_obstacle", dr.multi_obstacle, choices=("max", "last")),
    )
    ht.finish()

    ct = top.table("cbf")
    gamma = ct.number("gamma", d.cbf_gamma, check=lambda v: 0 < v <= 1, expected="a number in (0, 1]")
    ct.finish()

    obt = top.table("objectives")
    do = d.objectives
    objectives = Objectives(
        c1=obt.number("c1", do.c1),
        c2=obt.number("c2", do.c2, **pos),
        c3=obt.number("c3", do.c3),
        failure_score=obt.number("failure_score", do.failure_score),
    )
    obt.finish()

    it = top.table("ipopt")
    ipopt = dict(DEFAULT_IPOPT)
    for key, value in it.data.items():
        it.used.add(key)
        if not (isinstance(value, (int, float, str)) and not isinstance(value, bool)):
            raise it.fail(key, "a number or a string (an IPOPT option)", value)
        ipopt[key] = value
    top.finish()
    return RobotConfig(
        name=name_,
        period=period,
        v_min=v_min,
        v_max=v_max,
        omega_min=omega_min,
        omega_max=omega_max,
        robot_radius=robot_radius,
        q=q,
        r=r,
        p=p,
        horizon_min=n_min,
        horizon_max=n_max,
        goal_tolerance=goal_tol,
        collision_tolerance=coll_tol,
        cbf_gamma=gamma,
        horizon_rule=rule,
        objectives=objectives,
        ipopt=tuple(ipopt.items()),
        source=name,
    )


def check_compatible(scenario: Scenario, robot: RobotConfig) -> None:
    """Refuse a start or goal where the robot disc already overlaps an obstacle."""
    for key, pose in (("start", scenario.start), ("goal", scenario.goal)):
        for i, ob in enumerate(scenario.obstacles):
            c = float(ob.signed_distance(np.array(pose[:2]))) - robot.robot_radius
            if c < 0:
                raise ConfigError(
                    f"{scenario.source or scenario.name}: key '{key}': expected a pose at least "
                    f"robot_radius = {robot.robot_radius} m (from {robot.source or 'defaults'}) "
                    f"from every obstacle, but it is {c + robot.robot_radius:.3f} m from obstacles[{i}]"
                )
