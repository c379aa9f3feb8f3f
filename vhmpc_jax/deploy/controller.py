"""The deployed controller: the IPOPT variable-horizon MPC driving a robot over a link.

Notation
--------
T        : the robot file's period (s); the loop runs on ``time.monotonic`` deadlines k·T/scale
pose     : the latest telemetry (or external pose source) sample and its arrival time
plan     : the last IPOPT solution; an overrun cycle applies it shifted instead

Each cycle: read every waiting datagram; leave with a reason if the link is lost; hold
(zero, HOLD flag) while the pose is older than ``max_pose_age``; stop when the goal is
reached and leave once the robot reports standing still; leave if the pose's clearance
is below −collision_tolerance (collision risk); otherwise Algorithm 1, the warm-started
solve (warm → stall → cold → fallback, as the reference), the command, and a log row.
SIGINT and SIGTERM send zero commands and leave cleanly.
"""

from __future__ import annotations

import dataclasses
import math
import signal
import socket
import time
from dataclasses import dataclass, field
from urllib.parse import urlparse

import numpy as np

from vhmpc_jax.config import ConfigError, RobotConfig, Scenario
from vhmpc_jax.deploy import protocol as P
from vhmpc_jax.deploy.log import DeployLog
from vhmpc_jax.horizon import select_horizon, shift, warm_start
from vhmpc_jax.loop.reference import ControllerSpec, mpc_step, reachable_horizons
from vhmpc_jax.obstacles import distances
from vhmpc_jax.problem import goal_error
from vhmpc_jax.solvers.ipopt import IpoptMPC


class Exit:
    """Exit codes of ``python -m vhmpc_jax.deploy``."""

    GOAL = 0
    CONFIG = 2
    LOST_LINK = 3
    COLLISION_RISK = 4
    TIMED_OUT = 5
    STALE_POSE = 6
    INTERRUPTED = 130


def parse_link(url: str) -> tuple[str, int]:
    u = urlparse(url)
    if u.scheme != "udp" or not u.hostname or not u.port:
        raise ConfigError(f"--link: expected udp://HOST:PORT, got {url!r}")
    return u.hostname, u.port


class UdpLink:
    """Commands out, telemetry in, over one UDP socket (verified, de-duplicated, counted)."""

    def __init__(self, url: str, key: bytes):
        self.addr = parse_link(url)
        self.key = key
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("0.0.0.0" if self.addr[0] not in ("127.0.0.1", "localhost") else "127.0.0.1", 0))
        self.sock.setblocking(False)
        self.receive = P.Receiver(key, P.decode_telemetry)
        self.seq = P.Sequence()
        self.sent = 0

    def send(self, v: float, omega: float, flags: int = 0) -> int:
        seq = self.seq()
        cmd = P.Command(seq, time.monotonic_ns() // 1000, float(v), float(omega), int(flags))
        try:
            self.sock.sendto(P.encode_command(self.key, cmd), self.addr)
        except OSError:
            pass
        self.sent += 1
        return seq

    def poll(self) -> list[P.Telemetry]:
        return _drain(self.sock, self.receive)

    def close(self) -> None:
        self.sock.close()


def _drain(sock: socket.socket, receive: P.Receiver) -> list[P.Telemetry]:
    """Every datagram waiting on a non-blocking socket that the receiver accepts."""
    out = []
    while True:
        try:
            data, _ = sock.recvfrom(2048)
        except (BlockingIOError, ConnectionRefusedError):
            return out
        msg = receive(data)
        if msg is not None:
            out.append(msg)


class PoseListener:
    """An external pose stream (e.g. a localiser's map-frame poses) replacing the telemetry's.

    It listens on ``udp://HOST:PORT`` for telemetry-format datagrams (signed with the link
    key; only x, y, θ are used) and offers the same ``poll`` as the robot link.
    """

    def __init__(self, url: str, key: bytes):
        self.addr = parse_link(url)
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(self.addr)
        self.sock.setblocking(False)
        self.receive = P.Receiver(key, P.decode_telemetry)

    def poll(self) -> list[P.Telemetry]:
        return _drain(self.sock, self.receive)

    def close(self) -> None:
        self.sock.close()


@dataclass
class Settings:
    max_pose_age: float = 1.0  # s (robot clock) before the controller holds
    link_timeout: float = 3.0  # s (robot clock) without valid telemetry: lost link
    time_scale: float = 1.0  # > 1 runs faster than real time (tests against robot_sim)
    stopped_speed: float = 1e-3  # |v|, |ω| below this count as standing still
    stop_wait: float = 2.0  # s (robot clock) to wait for the robot to stop at the goal
    time_limit: float | None = None  # s (robot clock); default the scenario's
    codegen: bool = False  # compile the NLP functions to C (CasADi JIT) before the first command
    warm_duals: bool = True  # warm-start IPOPT's multipliers (same solutions, fewer iterations)
    keepalive: float = 0.1  # s (robot clock): resend the last command this often between cycles
    # m added to the robot radius in the MPC's constraints (not in the collision check): a
    # margin for what the model does not see (latency, lost datagrams, pose noise)
    margin: float = 0.02


@dataclass
class Outcome:
    code: int
    reason: str
    counters: dict = field(default_factory=dict)


def run(
    robot: RobotConfig,
    scenario: Scenario,
    link: UdpLink,
    settings: Settings,
    log: DeployLog | None,
    pose_source: PoseListener | None = None,
) -> Outcome:
    spec = ControllerSpec(None, mode="realtime")
    mpc_robot = dataclasses.replace(robot, robot_radius=robot.robot_radius + settings.margin)
    solver = IpoptMPC(
        mpc_robot,
        scenario.obstacles,
        codegen=settings.codegen,
        warm_duals=settings.warm_duals,
        report_violation=False,
    )
    solver.prepare(reachable_horizons(robot, scenario, spec))  # every horizon, before the first command
    goal = np.asarray(scenario.goal, float)
    sizes = [ob.size for ob in scenario.obstacles]
    T = robot.period
    wall = T / settings.time_scale  # the cycle, wall seconds
    keepalive = settings.keepalive / settings.time_scale  # wall seconds
    limit = settings.time_limit or scenario.time_limit
    counters = {"cycles": 0, "overruns": 0, "stale_holds": 0, "fallbacks": 0, "solves": 0}
    stop = {"signal": None}

    def on_signal(signum, frame):
        stop["signal"] = signum

    old = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    tel: P.Telemetry | None = None  # the robot's latest telemetry
    tel_at = None
    pose: P.Telemetry | None = None  # the pose in use (telemetry, or the external source)
    pose_at = None
    prev_plan = None
    prev_dist = None
    start = time.monotonic()
    goal_since = None

    def robot_time(now: float) -> float:
        return (now - start) * settings.time_scale

    def finish(code: int, reason: str) -> Outcome:
        for _ in range(3):  # zero, several times: UDP may drop one
            link.send(0.0, 0.0, P.Flag.HOLD)
        for s, h in old.items():
            signal.signal(s, h)
        return Outcome(code, reason, counters | {"dropped": link.receive.dropped, "sent": link.sent})

    k = 0
    last_cmd = None  # (v, ω, flags) of the last command, repeated as a keepalive

    def command(v: float, omega: float, flags: int = 0) -> None:
        nonlocal last_cmd
        link.send(v, omega, flags)
        last_cmd = (v, omega, flags)

    while True:
        deadline = start + k * wall
        # Between cycles, repeat the last command every keepalive seconds (robot clock), so
        # a period longer than the robot's watchdog (the paper's 0.5 s against 300 ms)
        # does not stop the robot, and a lost datagram costs less than a period.
        while (left := deadline - time.monotonic()) > 0:
            time.sleep(min(left, keepalive))
            if last_cmd is not None and deadline - time.monotonic() > 0.2 * keepalive:
                link.send(*last_cmd)
        k += 1
        now = time.monotonic()
        if stop["signal"] is not None:
            name = signal.Signals(stop["signal"]).name
            return finish(Exit.INTERRUPTED, f"interrupted by {name}: zero commands sent")
        for msg in link.poll():
            if tel is None or msg.seq > tel.seq:
                tel, tel_at = msg, now
        if pose_source is None:
            pose, pose_at = tel, tel_at
        else:
            for msg in pose_source.poll():
                if pose is None or msg.seq > pose.seq:
                    pose, pose_at = msg, now
        t = robot_time(now)
        if t > limit:
            return finish(Exit.TIMED_OUT, f"timed out after {limit:.1f} s without reaching the goal")
        if tel is None or pose is None:
            if t > settings.link_timeout:
                return finish(
                    Exit.LOST_LINK, f"lost link: no valid telemetry from {link.addr[0]}:{link.addr[1]}"
                )
            command(0.0, 0.0, P.Flag.HOLD)
            continue
        age = (now - pose_at) * settings.time_scale
        silent = (now - tel_at) * settings.time_scale
        if silent > settings.link_timeout:
            return finish(Exit.LOST_LINK, f"lost link: no valid telemetry for {silent:.1f} s")
        if age > settings.link_timeout:  # the telemetry is alive but the pose source is not
            return finish(Exit.STALE_POSE, f"stale pose: the pose source is silent for {age:.1f} s")
        counters["cycles"] += 1
        x = np.array([pose.x, pose.y, pose.theta], float)
        row = {
            "t": t,
            "x": x[0],
            "y": x[1],
            "theta": x[2],
            "pose_age_s": age,
            "meas_v": tel.v,
            "meas_omega": tel.omega,
            "robot_status": tel.status,
        }
        if age > settings.max_pose_age:
            counters["stale_holds"] += 1
            command(0.0, 0.0, P.Flag.HOLD)
            _log(log, row | {"v": 0.0, "omega": 0.0, "horizon": 0, "solve_ms": 0.0, "status": "stale_hold"})
            continue
        dist = distances(scenario.obstacles, x[:2])  # once per cycle: the check and Algorithm 1
        if scenario.obstacles:
            clearance = float(dist.min()) - robot.robot_radius
            if clearance < -robot.collision_tolerance:
                command(0.0, 0.0, P.Flag.ESTOP)
                return finish(
                    Exit.COLLISION_RISK, f"collision risk: clearance {clearance:.3f} m at {x.round(3)}"
                )
        if goal_error(x, goal) <= robot.goal_tolerance:
            command(0.0, 0.0, P.Flag.HOLD)
            goal_since = goal_since if goal_since is not None else t
            _log(log, row | {"v": 0.0, "omega": 0.0, "horizon": 0, "solve_ms": 0.0, "status": "goal_hold"})
            still = abs(tel.v) < settings.stopped_speed and abs(tel.omega) < settings.stopped_speed
            if still and tel.cmd_seq > 0:
                return finish(Exit.GOAL, f"goal reached at t = {t:.1f} s and the robot stopped")
            if t - goal_since > settings.stop_wait:
                return finish(Exit.GOAL, f"goal reached at t = {t:.1f} s (the robot did not report a stop)")
            continue
        goal_since = None
        n = select_horizon(robot.horizon_rule, dist, prev_dist, sizes, robot.horizon_min, robot.horizon_max)
        guess = warm_start(prev_plan, x, n, 1)
        t_solve = time.perf_counter()
        plan, status, _ = mpc_step(solver, x, goal, guess)
        solve_s = time.perf_counter() - t_solve
        counters["solves"] += 1
        overrun = solve_s > wall
        if overrun and prev_plan is not None:
            counters["overruns"] += 1
            late = max(1, int(math.ceil(solve_s / wall)))
            u = shift(prev_plan, late).U[0]
        else:
            u = plan.U[0]
        if status.name == "FALLBACK":
            counters["fallbacks"] += 1
        u = np.clip(u, robot.u_min, robot.u_max)
        command(float(u[0]), float(u[1]))
        prev_plan, prev_dist = plan, dist
        _log(
            log,
            row
            | {
                "v": float(u[0]),
                "omega": float(u[1]),
                "horizon": n,
                "solve_ms": solve_s * 1e3,
                "status": "overrun" if overrun else status.name.lower(),
            },
        )


def _log(log: DeployLog | None, row: dict) -> None:
    if log is not None:
        log.write(row)


def settings_from(args) -> Settings:
    return dataclasses.replace(
        Settings(),
        max_pose_age=args.max_pose_age,
        link_timeout=args.link_timeout,
        time_scale=args.time_scale,
        time_limit=args.time_limit,
        codegen=args.codegen,
        margin=args.margin,
        warm_duals=not args.cold_duals,
    )
