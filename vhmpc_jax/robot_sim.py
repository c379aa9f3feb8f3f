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
Once its socket is bound it prints ``listening on HOST:PORT`` to stderr.

The physics advance tick by tick, each tick first taking the commands due by then, with
each command's kernel arrival time (Linux): if this process is held up (a busy host), the
ticks it missed replay the commands as firmware that never stalled would have run them,
and only their telemetry leaves late (docs/deploy.md, "A simulated robot").
"""

from __future__ import annotations

import argparse
import heapq
import json
import select
import signal
import socket
import struct
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from vhmpc_jax.config import ConfigError, load_robot, load_scenario
from vhmpc_jax.deploy import protocol as P
from vhmpc_jax.dynamics import unicycle_rk4_step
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


SO_TIMESTAMPNS = 35  # Linux's socket option: the kernel's receive time of each datagram


def _timestamps_on(sock: socket.socket) -> None:
    """Ask the kernel to stamp each datagram with its arrival time (Linux only)."""
    if sys.platform.startswith("linux"):
        sock.setsockopt(socket.SOL_SOCKET, SO_TIMESTAMPNS, 1)


def _receive_all(sock: socket.socket, now: float) -> list[tuple[bytes, tuple, float]]:
    """Every waiting datagram with its arrival time on the monotonic clock.

    The kernel's stamp where there is one (it is on the real-time clock, so it is moved
    by the clocks' current offset), else ``now``; never later than ``now``.
    """
    got = []
    offset = time.time() - time.monotonic()
    while True:
        try:
            data, anc, _, addr = sock.recvmsg(2048, socket.CMSG_SPACE(16))
        except BlockingIOError:
            return got
        arrived = now
        for level, kind, payload in anc:
            if level == socket.SOL_SOCKET and kind == SO_TIMESTAMPNS and len(payload) >= 16:
                sec, nsec = struct.unpack("qq", payload[:16])
                if sec > 0:
                    arrived = min(now, sec + nsec * 1e-9 - offset)
        got.append((data, addr, arrived))


def _deliver(pending: list, until: float, receive, fw: Firmware, sock: socket.socket, peer):
    """Hand the firmware every command, and the link every telemetry packet, due by ``until``."""
    while pending and pending[0].due <= until:
        item = heapq.heappop(pending)
        direction, addr = item.addr
        if direction == "in":
            cmd = receive(item.data)
            if cmd is not None:
                fw.apply(cmd, item.due)
                peer = addr
        else:
            try:
                sock.sendto(item.data, addr)
            except OSError:
                pass
    return peer


def _clearance(scenario, robot, x) -> float:
    if not scenario.obstacles:
        return float("inf")
    return float(distances(scenario.obstacles, x[:2]).min()) - robot.robot_radius


LISTENING = "listening on "


def wait_listening(proc: subprocess.Popen, within: float = 60.0) -> None:
    """Block until the robot_sim subprocess ``proc`` (stderr piped, text mode) is listening.

    A robot started beside a test or a script binds its socket only after its imports (a
    second or more on a busy machine); datagrams sent before that are lost. Raises
    RuntimeError, with what the process printed, if it exits or stays silent ``within`` s.
    """
    end = time.monotonic() + within
    seen = []
    while (left := end - time.monotonic()) > 0:
        ready, _, _ = select.select([proc.stderr], [], [], left)
        line = proc.stderr.readline() if ready else ""
        if line.startswith(LISTENING):
            return
        if line:
            seen.append(line)
        elif proc.poll() is not None:
            break
    proc.kill()
    proc.wait(timeout=30)
    said = "".join(seen).strip() or "nothing"
    raise RuntimeError(
        f"robot_sim was not listening within {within:.0f} s (exit code {proc.returncode}); it printed: {said}"
    )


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
    _timestamps_on(sock)
    # one line once the socket is bound: a script (or a test) starts sending after it
    print(f"{LISTENING}{args.host}:{sock.getsockname()[1]}", file=sys.stderr, flush=True)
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
        for data, addr, arrived in _receive_all(sock, now):  # incoming: impair, then (maybe later) handle
            counts["commands_in"] += 1
            if rng.random() < args.loss:
                counts["lost_in"] += 1
                continue
            order += 1
            heapq.heappush(pending, _Delayed(arrived + delay_wall, order, data, ("in", addr)))
        # The robot's time advances tick by tick to now, each tick first taking what was due
        # by then. After a stall of this process (a busy host), the ticks it missed replay
        # the commands at their kernel arrival times, as firmware that never stalled would
        # have; only the telemetry of those ticks goes out late.
        while next_tick <= now:
            peer = _deliver(pending, next_tick, receive, fw, sock, peer)
            fw.tick(next_tick)
            x = unicycle_rk4_step(NUMPY, x, np.array([fw.v, fw.omega]), dt_wall * scale)
            min_clearance = min(min_clearance, _clearance(scenario, robot, x))
            if peer is not None:
                noise = rng.normal(0.0, args.pose_noise, 3) if args.pose_noise > 0 else np.zeros(3)
                robot_us = int((next_tick - t0) * scale * 1e6)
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
                    packet = P.encode_telemetry(key, tel)
                    heapq.heappush(pending, _Delayed(next_tick + delay_wall, order, packet, ("out", peer)))
            next_tick += dt_wall
        peer = _deliver(pending, now, receive, fw, sock, peer)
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
