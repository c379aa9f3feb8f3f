"""``python -m vhmpc_jax.robot_sim --port P --scenario FILE``: a robot that speaks the firmware's protocol.

Unicycle dynamics (the same RK4 as the controller's model) integrated in real time from
the scenario's start pose; the firmware's behaviour (hardware/esp32/vhmpc_protocol.c):
commands verified (HMAC tag, replay window), clamped to the robot file's limits, HOLD
drives zero, an e-stop flag stops at once and latches, and no valid command within the
watchdog zeroes the motors. Telemetry goes to whoever sent the last valid command.

Impairments for tests and demos: ``--loss`` drops each datagram (both directions) with
that probability, ``--latency-ms`` delays each, ``--pose-noise`` adds Gaussian noise (m,
and rad for θ) to the reported pose. ``--time-scale K`` runs the robot's clock K times
faster than the wall clock: latency, motion and the watchdog are all in robot time, so an
accelerated run sees what the real robot would (a controller that stalls for 300 ms of
robot time is stopped by the watchdog, whatever the scale). On SIGINT/SIGTERM, or after
``--duration`` wall seconds, it writes its counters as one JSON line (and to ``--stats``).
"""

from __future__ import annotations

import argparse
import heapq
import json
import signal
import socket
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from vhmpc_jax.config import ConfigError, load_robot, load_scenario
from vhmpc_jax.deploy import protocol as P
from vhmpc_jax.dynamics import rk4_step
from vhmpc_jax.obstacles import distances
from vhmpc_jax.ops import NUMPY


@dataclass
class Firmware:
    """The firmware's command handling and watchdog (mirrors vhmpc_robot_* in C)."""

    v_min: float
    v_max: float
    omega_min: float
    omega_max: float
    watchdog_s: float = 0.3
    v: float = 0.0
    omega: float = 0.0
    status: int = int(P.Status.WATCHDOG)
    last_cmd_seq: int = 0
    last_valid: float | None = None
    watchdog_trips: int = 0
    estops: int = 0
    clamped: int = 0
    last_trip: float | None = None  # time.monotonic() of the last watchdog trip

    def apply(self, c: P.Command, now: float) -> None:
        self.last_valid, self.last_cmd_seq = now, c.seq
        self.status &= ~int(P.Status.WATCHDOG | P.Status.CLAMPED)
        if c.flags & P.Flag.ESTOP:
            if not self.status & P.Status.ESTOP:
                self.estops += 1
            self.status |= int(P.Status.ESTOP)
        if self.status & P.Status.ESTOP:
            self.v = self.omega = 0.0
            return
        v = min(max(c.v, self.v_min), self.v_max)
        w = min(max(c.omega, self.omega_min), self.omega_max)
        if (v, w) != (c.v, c.omega):
            self.status |= int(P.Status.CLAMPED)
            self.clamped += 1
        if c.flags & P.Flag.HOLD:
            v = w = 0.0
        self.v, self.omega = v, w

    def tick(self, now: float) -> None:
        if self.last_valid is None or now - self.last_valid > self.watchdog_s:
            if not self.status & P.Status.WATCHDOG:
                self.watchdog_trips += 1
                self.last_trip = now
            self.v = self.omega = 0.0
            self.status |= int(P.Status.WATCHDOG)


@dataclass(order=True)
class _Delayed:
    due: float
    order: int
    data: bytes = field(compare=False)
    addr: tuple = field(compare=False)


def _clearance(scenario, robot, x) -> float:
    if not scenario.obstacles:
        return float("inf")
    return float(distances(scenario.obstacles, x[:2]).min()) - robot.robot_radius


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m vhmpc_jax.robot_sim", description=__doc__.splitlines()[0])
    ap.add_argument("--port", type=int, required=True)
    ap.add_argument("--host", default="127.0.0.1")
    ap.add_argument("--scenario", required=True, help="its start pose is the robot's")
    ap.add_argument("--robot", default=None, help="limits (default configs/robot/paper_real.toml)")
    ap.add_argument("--key-file")
    ap.add_argument("--insecure", action="store_true", help="all-zero key (both sides must)")
    ap.add_argument("--loss", type=float, default=0.0)
    ap.add_argument("--latency-ms", type=float, default=0.0, help="one-way delay, robot-clock ms")
    ap.add_argument("--pose-noise", type=float, default=0.0, help="std. dev. of the reported pose, m / rad")
    ap.add_argument("--rate-hz", type=float, default=50.0, help="physics and telemetry rate (robot clock)")
    ap.add_argument("--watchdog-ms", type=float, default=300.0, help="robot-clock ms")
    ap.add_argument("--time-scale", type=float, default=1.0)
    ap.add_argument("--duration", type=float, default=None, help="stop after this many wall seconds")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--stats", default=None, help="also write the counters to this JSON file")
    args = ap.parse_args(argv)
    try:
        from vhmpc_jax.config import CONFIG_DIR

        robot = load_robot(args.robot or CONFIG_DIR / "robot" / "paper_real.toml")
        scenario = load_scenario(args.scenario)
        key = P.load_key(args.key_file, args.insecure)
        if not 0.0 <= args.loss < 1.0:
            raise ConfigError(f"--loss: expected a probability in [0, 1), got {args.loss}")
        if args.time_scale <= 0 or args.rate_hz <= 0:
            raise ConfigError("--time-scale and --rate-hz: expected positive numbers")
    except ConfigError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    if args.insecure and not args.key_file:
        print("warning: --insecure: packets are signed with an all-zero key", file=sys.stderr)

    rng = np.random.default_rng(args.seed)
    watchdog_wall = args.watchdog_ms / 1e3 / args.time_scale
    fw = Firmware(robot.v_min, robot.v_max, robot.omega_min, robot.omega_max, watchdog_wall)
    receive = P.Receiver(key, P.decode_command)
    seq = P.Sequence()
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind((args.host, args.port))
    sock.setblocking(False)
    x = np.asarray(scenario.start, float)
    # the true clearance (the robot's own pose, every physics tick): what a bumper would feel
    min_clearance = _clearance(scenario, robot, x)
    scale = args.time_scale
    delay_wall = args.latency_ms / 1e3 / scale
    dt_wall = 1.0 / args.rate_hz / scale
    pending: list[_Delayed] = []
    order = 0
    peer = None
    counts = {"commands_in": 0, "lost_in": 0, "telemetry_out": 0, "lost_out": 0}
    stop = {"now": False}

    def on_signal(signum, frame):
        stop["now"] = True

    signal.signal(signal.SIGINT, on_signal)
    signal.signal(signal.SIGTERM, on_signal)
    t0 = time.monotonic()
    next_tick = t0
    while not stop["now"] and (args.duration is None or time.monotonic() - t0 < args.duration):
        now = time.monotonic()
        while True:  # incoming: impair, then (maybe later) the firmware's handling
            try:
                data, addr = sock.recvfrom(2048)
            except BlockingIOError:
                break
            counts["commands_in"] += 1
            if rng.random() < args.loss:
                counts["lost_in"] += 1
                continue
            order += 1
            heapq.heappush(pending, _Delayed(now + delay_wall, order, data, ("in", addr)))
        while pending and pending[0].due <= now:
            item = heapq.heappop(pending)
            direction, addr = item.addr
            if direction == "in":
                cmd = receive(item.data)
                if cmd is not None:
                    fw.apply(cmd, now)
                    peer = addr
            else:
                try:
                    sock.sendto(item.data, addr)
                except OSError:
                    pass
        fw.tick(now)
        if now >= next_tick:
            x = rk4_step(NUMPY, x, np.array([fw.v, fw.omega]), dt_wall * scale)
            next_tick += dt_wall
            min_clearance = min(min_clearance, _clearance(scenario, robot, x))
            if peer is not None:
                noise = rng.normal(0.0, args.pose_noise, 3) if args.pose_noise > 0 else np.zeros(3)
                robot_us = int((now - t0) * scale * 1e6)
                tel = P.Telemetry(
                    seq(),
                    robot_us,
                    *(float(v) for v in x + noise),
                    fw.v,
                    fw.omega,
                    fw.status,
                    fw.last_cmd_seq,
                )
                counts["telemetry_out"] += 1
                if rng.random() < args.loss:
                    counts["lost_out"] += 1
                else:
                    order += 1
                    heapq.heappush(
                        pending,
                        _Delayed(now + delay_wall, order, P.encode_telemetry(key, tel), ("out", peer)),
                    )
        time.sleep(max(0.0, min(next_tick, pending[0].due if pending else next_tick) - time.monotonic()))
    sock.close()
    stats = {
        **counts,
        "accepted": receive.accepted,
        "dropped": receive.dropped,
        "watchdog_trips": fw.watchdog_trips,
        "last_watchdog_trip_monotonic": fw.last_trip,
        "estops": fw.estops,
        "clamped": fw.clamped,
        "final_pose": [float(v) for v in x],
        "min_clearance": min_clearance if np.isfinite(min_clearance) else None,  # m
        "final_command": [fw.v, fw.omega],
        "status": fw.status,
    }
    line = json.dumps(stats)
    print(line, flush=True)
    if args.stats:
        Path(args.stats).write_text(line + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
