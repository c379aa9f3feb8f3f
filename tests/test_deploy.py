"""Deploy: the protocol (Python and the firmware's C), the simulated robot and the controller.

Everything runs on loopback UDP with real sockets and real subprocesses; every wait is
bounded, and no test assumes how fast a process starts: the simulated robot says when its
socket is bound, and the tests count from the controller's first command or its first
logged cycle (STARTUP_S bounds each wait). A clean CI run (2026-12-21, the suite 2.3 times
as long as on the development machine) broke every test that slept a fixed 0.8 to 3 s.

Most closed-loop runs use ``--time-scale 10`` (the robot's clock ten times the wall clock:
60 s of the real-world scenario in about 6 s); latency, the watchdog and the controller's
keepalive are in robot time on both sides. The runs that must reach the goal without
touching an obstacle use ``--time-scale 2`` (GOAL_SCALE), because the scale multiplies
every stall of a busy host: a frozen robot process delays its telemetry, and the
controller steers on an old pose for that long in robot time. At 5 the same CI run took
the impaired robot 12 mm into an obstacle (the tolerance is 5 mm). Freezing the simulated
robot for 300 ms every second (``python -m experiments.deploy_under_load --stall-sim``,
docs/measurements.md) left 11.1, -9.3 and -15.6 mm of clearance at 5 and 19.8 to 20.9 mm
at 2, as much as with no freezes.
"""

from __future__ import annotations

import csv
import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from vhmpc_jax.config import ConfigError
from vhmpc_jax.deploy import golden
from vhmpc_jax.deploy import protocol as P
from vhmpc_jax.robot_sim import wait_listening

ROOT = Path(__file__).resolve().parent.parent
ESP32 = ROOT / "hardware" / "esp32"
REAL_ROBOT = str(ROOT / "configs" / "robot" / "paper_real.toml")
REAL_SCENARIO = str(ROOT / "configs" / "scenarios" / "paper_real.toml")
KEY = bytes(range(100, 132))


# ------------------------------------------------------------------ protocol


def test_golden_vectors_file_is_what_the_python_implementation_writes():
    assert (ESP32 / "golden_vectors.txt").read_text() == "\n".join(golden.lines()) + "\n"


def test_firmware_protocol_code_passes_the_golden_vectors_when_compiled_for_the_host(tmp_path):
    cc = shutil.which("cc") or shutil.which("gcc")
    assert cc, "a C compiler is needed to test the firmware's protocol code"
    exe = tmp_path / "host_test"
    subprocess.run(
        [cc, "-std=c99", "-O1", "-Wall", "-Wextra", "-Werror", "-o", str(exe),
         str(ESP32 / "host_test.c"), str(ESP32 / "vhmpc_protocol.c"), "-lm"],
        check=True,
    )  # fmt: skip
    out = subprocess.run(
        [str(exe), str(ESP32 / "golden_vectors.txt")], capture_output=True, text=True, timeout=30
    )
    assert out.returncode == 0, out.stderr
    assert out.stdout.startswith("ok ") and int(out.stdout.split()[1]) >= 30


f32 = st.floats(-1e3, 1e3, width=32, allow_nan=False)
u64 = st.integers(0, 2**64 - 1)


@settings(max_examples=200, deadline=None)
@given(seq=u64, t=u64, v=f32, w=f32, flags=st.integers(0, 3), flip=st.integers(0, P.CMD_BYTES * 8 - 1))
def test_commands_round_trip_and_any_flipped_bit_is_rejected(seq, t, v, w, flags, flip):
    c = P.Command(seq, t, v, w, flags)
    data = P.encode_command(KEY, c)
    assert len(data) == P.CMD_BYTES and P.decode_command(KEY, data) == c
    bad = bytearray(data)
    bad[flip // 8] ^= 1 << (flip % 8)
    with pytest.raises(P.Rejected) as err:
        P.decode_command(KEY, bytes(bad))
    assert err.value.reason in (P.Drop.FORGED, P.Drop.MALFORMED)
    with pytest.raises(P.Rejected, match="short"):
        P.decode_command(KEY, data[: flip // 8])
    with pytest.raises(P.Rejected, match="oversized"):
        P.decode_command(KEY, data + b"\x00")
    with pytest.raises(P.Rejected, match="forged"):
        P.decode_command(bytes(32), data)


@settings(max_examples=100, deadline=None)
@given(t=st.builds(P.Telemetry, u64, u64, f32, f32, f32, f32, f32, st.integers(0, 7), u64))
def test_telemetry_round_trips(t):
    assert P.decode_telemetry(KEY, P.encode_telemetry(KEY, t)) == t


@settings(max_examples=200, deadline=None)
@given(seqs=st.lists(st.integers(0, 300), min_size=1, max_size=80))
def test_replay_window_accepts_each_sequence_once_and_nothing_64_behind(seqs):
    w, seen, highest = P.ReplayWindow(), set(), -1
    for s in seqs:
        expected = s not in seen and s > highest - P.WINDOW
        assert w.accept(s) == expected
        if expected:
            seen.add(s)
            highest = max(highest, s)


def test_key_comes_from_a_file_or_the_environment_and_bad_keys_are_named(tmp_path, monkeypatch):
    good = tmp_path / "link.key"
    good.write_text(KEY.hex() + "\n")
    assert P.load_key(str(good), False) == KEY
    monkeypatch.setenv(P.KEY_ENV, KEY.hex())
    assert P.load_key(None, False) == KEY
    monkeypatch.delenv(P.KEY_ENV)
    with pytest.raises(ConfigError, match="--insecure"):
        P.load_key(None, False)
    assert P.load_key(None, True) == bytes(32)
    bad = tmp_path / "short.key"
    bad.write_text("abcd")
    with pytest.raises(ConfigError, match=r"short.key: expected 64 hexadecimal characters"):
        P.load_key(str(bad), False)


# ------------------------------------------------------------- processes on loopback


def _free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _key_file(tmp_path) -> str:
    path = tmp_path / "link.key"
    path.write_text(KEY.hex())
    return str(path)


GOAL_SCALE = "2"  # the --time-scale of the runs that must reach the goal (see the module notes)
# The most a process may take to start: the controller imports CasADi and builds an IPOPT
# solver for every horizon before its first command; the CI machine, with the suite's
# other worker compiling beside it, has taken more than 1.5 s for that (2026-12-21).
STARTUP_S = 120.0


def _sim(port, key_file, tmp_path, *extra, duration=60.0, scale="10"):
    stats = tmp_path / f"sim_{port}.json"
    cmd = [sys.executable, "-m", "vhmpc_jax.robot_sim", "--port", str(port), "--scenario", REAL_SCENARIO]
    cmd += ["--key-file", key_file, "--time-scale", scale, "--duration", str(duration), "--stats", str(stats)]
    cmd += list(extra)
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    wait_listening(proc, within=STARTUP_S)  # its socket is bound: datagrams from now on arrive
    return proc, stats


def _deploy(port, key_file, log, *extra, scale="10"):
    return [sys.executable, "-m", "vhmpc_jax.deploy", "--robot", REAL_ROBOT, "--scenario", REAL_SCENARIO,
            "--link", f"udp://127.0.0.1:{port}", "--key-file", key_file, "--log", str(log),
            "--time-scale", scale, *extra]  # fmt: skip


def _stop(proc) -> None:
    if proc.poll() is None:
        proc.send_signal(signal.SIGTERM)
    proc.wait(timeout=30)


def _cycles(log: Path) -> list[dict]:
    """deploy.csv's complete rows (the controller may be writing its last one)."""
    if not (log / "deploy.csv").exists():
        return []
    with open(log / "deploy.csv", newline="") as fh:
        return [r for r in csv.DictReader(fh) if None not in r.values()]


def _what_happened(run, log: Path, stats: Path) -> str:
    """A failed run's story: the controller's stderr and counters, the robot's own counters."""
    parts = [run.stderr.strip()]
    for path in (log / "summary.json", stats):
        parts.append(f"{path.name}: {path.read_text().strip() if path.exists() else 'missing'}")
    rows = _cycles(log)
    longest = max((float(r["solve_ms"]) for r in rows), default=0.0)
    parts.append(f"{len(rows)} cycles, longest solve {longest:.1f} ms")
    return "\n".join(parts)


@pytest.mark.parametrize("impair", [(), ("--loss", "0.1", "--latency-ms", "30", "--seed", "3")])
def test_deploy_drives_the_simulated_robot_to_the_goal(tmp_path, impair):
    key_file, port = _key_file(tmp_path), _free_port()
    sim, stats = _sim(port, key_file, tmp_path, *impair, scale=GOAL_SCALE)
    try:
        run = subprocess.run(
            _deploy(port, key_file, tmp_path / "log", scale=GOAL_SCALE),
            capture_output=True,
            text=True,
            timeout=120,
        )
    finally:
        _stop(sim)
    assert run.returncode == 0, _what_happened(run, tmp_path / "log", stats)
    assert "goal reached" in run.stdout
    summary = json.loads((tmp_path / "log" / "summary.json").read_text())
    rows = (tmp_path / "log" / "deploy.csv").read_text().splitlines()
    assert summary["solves"] > 50 and len(rows) > 50
    sim_stats = json.loads(stats.read_text())
    x, y, _ = sim_stats["final_pose"]
    assert abs(x - 4.0) < 0.15 and abs(y - 4.0) < 0.15  # the robot itself is at the goal
    assert sim_stats["final_command"] == [0.0, 0.0]
    if impair:
        assert sim_stats["lost_in"] > 0 and sim_stats["lost_out"] > 0
    # the robot's true pose, every physics tick, never entered the collision tolerance
    # (the controller's own check sees only its cycles and would have exited with code 4)
    assert sim_stats["min_clearance"] >= -0.005
    from mcap.reader import make_reader

    with open(tmp_path / "log" / "deploy.mcap", "rb") as fh:
        topics = {ch.topic for _, ch, _ in make_reader(fh).iter_messages()}
    assert topics == {"/vhmpc/cycle", "/vhmpc/summary"}
    from experiments.fig10 import main as fig10

    assert (
        fig10(["--log", str(tmp_path / "log")]) == 0
        and (tmp_path / "log" / "fig10_deploy.png").stat().st_size
    )


@pytest.mark.slow
def test_deploy_in_real_time_with_loss_and_latency_reaches_the_goal(tmp_path):
    # The same run on the wall clock (about 60 s): the 0.5 s period against the 300 ms
    # watchdog, 30 ms of latency and 10 % loss as a robot on Wi-Fi would see them.
    key_file, port = _key_file(tmp_path), _free_port()
    impair = ("--loss", "0.1", "--latency-ms", "30", "--seed", "5")
    sim, stats = _sim(port, key_file, tmp_path, *impair, duration=150.0, scale="1")
    try:
        args = _deploy(port, key_file, tmp_path / "log", scale="1")
        run = subprocess.run(args, capture_output=True, text=True, timeout=200)
    finally:
        _stop(sim)
    assert run.returncode == 0, run.stderr
    s = json.loads(stats.read_text())
    assert s["lost_in"] > 0 and abs(s["final_pose"][0] - 4.0) < 0.15 and abs(s["final_pose"][1] - 4.0) < 0.15
    # the keepalive kept the watchdog from tripping while driving (at most at the start/end)
    assert s["watchdog_trips"] <= 2


def test_killing_the_controller_stops_the_robot_within_the_watchdog(tmp_path):
    # On the wall clock (--time-scale 1): the 300 ms watchdog against the sim's 20 ms physics
    # tick, so a busy machine's scheduling stall of a few tens of ms does not decide the test.
    key_file, port = _key_file(tmp_path), _free_port()
    sim, stats = _sim(port, key_file, tmp_path, duration=STARTUP_S + 60.0, scale="1")
    log = tmp_path / "log"
    ctl = subprocess.Popen(
        _deploy(port, key_file, log, scale="1"), stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL
    )

    def driving():  # two cycles that commanded motion (the CSV is flushed every cycle)
        return ctl.poll() is not None or sum(float(r["v"]) != 0.0 for r in _cycles(log)) >= 2

    try:
        _wait(driving, "the robot driving", timeout=STARTUP_S)
        assert ctl.poll() is None
        ctl.kill()
        killed_at = time.monotonic()
        ctl.wait(timeout=10)
        time.sleep(1.0)  # the watchdog's 300 ms, and then some
    finally:
        _stop(sim)
    s = json.loads(stats.read_text())
    assert s["watchdog_trips"] >= 1 and s["final_command"] == [0.0, 0.0]
    # the last trip came after the kill, within the 300 ms watchdog, one 20 ms physics tick
    # and 30 ms for the scheduler of a busy machine
    assert 0.0 <= s["last_watchdog_trip_monotonic"] - killed_at <= 0.3 + 0.02 + 0.03


class FakeRobot:
    """The test's own end of the link: records commands, sends whatever telemetry it is told."""

    def __init__(self):
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(0.05)
        self.port = self.sock.getsockname()[1]
        self.peer = None
        self.commands: list[tuple[float, P.Command]] = []
        self.seq = P.Sequence()

    def pump(self, seconds: float, reply=None) -> None:
        """Receive (and answer) commands for ``seconds`` counted from the controller's first."""
        self.pump_until(lambda r: r.commands, reply, "the controller's first command")
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            self._receive(reply)

    def pump_until(self, cond, reply, what: str, within: float = STARTUP_S) -> None:
        end = time.monotonic() + within
        while not cond(self):
            if time.monotonic() > end:
                raise AssertionError(f"timed out after {within:.0f} s waiting for {what}")
            self._receive(reply)

    def _receive(self, reply) -> None:
        try:
            data, addr = self.sock.recvfrom(2048)
        except TimeoutError:
            return
        self.peer = addr
        self.commands.append((time.monotonic(), P.decode_command(KEY, data)))
        if reply is not None:
            for packet in reply(self):
                self.sock.sendto(packet, addr)

    def telemetry(self, x=0.0, y=0.0, theta=0.0, seq=None) -> bytes:
        return P.encode_telemetry(KEY, P.Telemetry(seq or self.seq(), 0, x, y, theta, 0.0, 0.0, 0, 1))


def test_controller_drops_and_counts_forged_replayed_and_malformed_telemetry(tmp_path):
    robot = FakeRobot()
    ctl = subprocess.Popen(
        _deploy(robot.port, _key_file(tmp_path), tmp_path / "log", "--link-timeout", "10"),
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    first = robot.telemetry()
    forged = bytearray(robot.telemetry())
    forged[22] ^= 1

    def reply(r):
        return [
            first,
            bytes(forged),
            first[:-3],
            first + b"x",
            b"\x00" * P.TEL_BYTES,
        ]  # first: a replay after once

    try:
        robot.pump(3.0, reply)
    finally:
        out, err = ctl.communicate(timeout=60)
    assert ctl.returncode == 3 and "lost link" in err  # only one valid packet ever: the link times out
    d = json.loads((tmp_path / "log" / "summary.json").read_text())["dropped"]
    assert (
        d["forged"] > 0 and d["replayed"] > 0 and d["short"] > 0 and d["oversized"] > 0 and d["malformed"] > 0
    )


def test_stale_pose_makes_the_controller_hold(tmp_path):
    robot = FakeRobot()
    args = _deploy(
        robot.port, _key_file(tmp_path), tmp_path / "log", "--max-pose-age", "2", "--link-timeout", "100"
    )
    ctl = subprocess.Popen(args, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    sent = {"n": 0}

    def reply(r):
        sent["n"] += 1
        return [r.telemetry()] if sent["n"] <= 2 else []  # then silence: the pose ages

    try:
        robot.pump(2.5, reply)
    finally:
        ctl.send_signal(signal.SIGINT)
        ctl.communicate(timeout=60)
    moving = [c for _, c in robot.commands if not c.flags & P.Flag.HOLD]
    holds_late = [c for t, c in robot.commands[-5:]]
    assert moving, "the controller drove while the pose was fresh"
    assert all(c.flags & P.Flag.HOLD and c.v == 0.0 and c.omega == 0.0 for c in holds_late)
    assert json.loads((tmp_path / "log" / "summary.json").read_text())["stale_holds"] > 0


def test_sigint_sends_zero_commands_and_exits_cleanly(tmp_path):
    robot = FakeRobot()
    args = _deploy(robot.port, _key_file(tmp_path), tmp_path / "log")
    ctl = subprocess.Popen(args, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    moving = lambda r: any(c.v != 0.0 for _, c in r.commands)  # noqa: E731
    robot.pump_until(moving, lambda r: [r.telemetry()], "a moving command")
    ctl.send_signal(signal.SIGINT)
    robot.pump(1.0)
    _, err = ctl.communicate(timeout=30)
    assert ctl.returncode == 130 and "interrupted by SIGINT" in err
    last = [c for _, c in robot.commands[-3:]]
    assert all(c.v == 0.0 and c.omega == 0.0 and c.flags & P.Flag.HOLD for c in last)


def test_each_deploy_log_row_is_on_disk_before_the_next_cycle(tmp_path):
    # what a killed controller leaves: every row written, without the log being closed
    from vhmpc_jax.deploy.log import DeployLog

    log = DeployLog(tmp_path)
    for k in range(3):
        log.write({"t": 0.5 * k, "v": 0.1, "omega": 0.0, "solve_ms": 4.0, "status": "solve_succeeded"})
        assert [float(r["t"]) for r in _cycles(tmp_path)] == [0.5 * i for i in range(k + 1)]
    log.close({"outcome": "test"})


def test_a_stalled_simulated_robot_replays_the_commands_at_their_arrival_times(tmp_path):
    # 0.08 m/s for 0.6 s, then hold, on the wall clock; the robot's process is frozen from
    # 0.1 s to 0.8 s, across the switch. Firmware that never stalled drives 0.048 m. A robot
    # that took what queued up only after the freeze would drive 0.032 m (0.1 s, then its
    # 300 ms watchdog), or 0.008 m if it applied the queue at once.
    key_file, port = _key_file(tmp_path), _free_port()
    sim, stats = _sim(port, key_file, tmp_path, duration=STARTUP_S, scale="1")
    seq = P.Sequence()
    try:
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            t0, frozen = time.monotonic(), None
            while (t := time.monotonic() - t0) < 1.2:
                flags = P.Flag.HOLD if t >= 0.6 else 0
                s.sendto(P.encode_command(KEY, P.Command(seq(), 0, 0.08, 0.0, flags)), ("127.0.0.1", port))
                if frozen is None and t >= 0.1:
                    os.kill(sim.pid, signal.SIGSTOP)
                    frozen = True
                elif frozen and t >= 0.8:
                    os.kill(sim.pid, signal.SIGCONT)
                    frozen = False
                time.sleep(0.02)
            time.sleep(0.2)
    finally:
        os.kill(sim.pid, signal.SIGCONT)
        _stop(sim)
    st_ = json.loads(stats.read_text())
    driven = float(np.hypot(*st_["final_pose"][:2]))  # from the scenario's start at the origin
    # one 20 ms physics tick and a few ms of the sender's own timing, at 0.08 m/s
    assert driven == pytest.approx(0.048, abs=0.08 * 0.03), st_
    assert st_["watchdog_trips"] == 0  # the replayed commands kept the watchdog fed


def test_simulated_robot_rejects_forged_replayed_and_malformed_commands(tmp_path):
    key_file, port = _key_file(tmp_path), _free_port()
    sim, stats = _sim(port, key_file, tmp_path, duration=2.0)
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        good = P.encode_command(KEY, P.Command(P.Sequence()(), 0, 5.0, 0.0, 0))  # 5 m/s: clamped
        forged = bytearray(good)
        forged[21] ^= 2
        for packet in (good, good, bytes(forged), good[:10], good + b"\x01", b"VHC2" + good[4:]):
            s.sendto(packet, ("127.0.0.1", port))
    sim.wait(timeout=30)
    st_ = json.loads(stats.read_text())
    assert st_["accepted"] == 1 and st_["clamped"] == 1
    assert st_["dropped"] == {"short": 1, "oversized": 1, "malformed": 1, "forged": 1, "replayed": 1}
    assert os.path.exists(stats)


# ------------------------------------------------------------------ ROS 2 link (no ROS needed)


def test_ros_link_url_and_message_conversions():
    from vhmpc_jax.deploy import ros

    cfg = ros.parse_ros_url(
        "ros://robot.local:9091?cmd=/hawkbot/cmd_vel&pose=/odom&pose_type=nav_msgs/Odometry"
    )
    assert cfg == {"host": "robot.local", "port": 9091, "cmd": "/hawkbot/cmd_vel", "pose": "/odom",
                   "pose_type": "nav_msgs/Odometry"}  # fmt: skip
    assert ros.parse_ros_url("ros://10.0.0.2")["pose"] == "/amcl_pose"
    for bad, why in (("udp://x:1", "expected ros://"), ("ros://h?speed=1", "unknown query key"),
                     ("ros://h?pose_type=std_msgs/String", "pose_type")):  # fmt: skip
        with pytest.raises(ConfigError, match=why):
            ros.parse_ros_url(bad)
    import math

    for th in (-3.0, -1.0, 0.0, 0.5, 3.1):
        q = {"x": 0.0, "y": 0.0, "z": math.sin(th / 2), "w": math.cos(th / 2)}
        assert ros.yaw(q) == pytest.approx(th, abs=1e-12)
        pose = {"position": {"x": 1.5, "y": -2.0, "z": 0.0}, "orientation": q}
        assert ros.pose_of(
            {"pose": {"pose": pose, "covariance": [0.0] * 36}}, ros.POSE_TYPES[0]
        ) == pytest.approx((1.5, -2.0, th))
        assert ros.pose_of({"pose": pose}, "geometry_msgs/PoseStamped") == pytest.approx((1.5, -2.0, th))
    assert ros.twist(0.1, -0.5) == {
        "linear": {"x": 0.1, "y": 0.0, "z": 0.0},
        "angular": {"x": 0.0, "y": 0.0, "z": -0.5},
    }


def test_an_external_pose_stream_replaces_the_telemetry_pose(tmp_path):
    robot, pose_port = FakeRobot(), _free_port()
    args = _deploy(
        robot.port, _key_file(tmp_path), tmp_path / "log", "--pose", f"udp://127.0.0.1:{pose_port}"
    )
    ctl = subprocess.Popen(args, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    localiser = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    seq = P.Sequence()

    def reply(r):  # the robot reports odometry at the origin; the localiser says otherwise
        localiser.sendto(
            P.encode_telemetry(KEY, P.Telemetry(seq(), 0, 0.5, 0.25, 0.3, 0.0, 0.0, 0, 0)),
            ("127.0.0.1", pose_port),
        )
        return [r.telemetry(0.0, 0.0, 0.0)]

    def driven(r):  # a few cycles driven on the localiser's pose
        return sum(c.v != 0.0 and not c.flags & P.Flag.HOLD for _, c in r.commands) >= 3

    try:
        robot.pump_until(driven, reply, "three moving commands")
    finally:
        ctl.send_signal(signal.SIGINT)
        ctl.communicate(timeout=30)
        localiser.close()
    rows = _cycles(tmp_path / "log")
    assert rows and all((float(r["x"]), float(r["y"])) == (0.5, 0.25) for r in rows)


def test_ros_link_speaks_rosbridge_over_a_websocket():
    """RosbridgeLink against a rosbridge-protocol server on loopback (tests/rosbridge_stand_in.py).

    One link per process: roslibpy's Twisted reactor cannot be restarted once terminated.
    """
    from rosbridge_stand_in import RosbridgeStandIn

    from vhmpc_jax.deploy.ros import RosbridgeLink

    bridge = RosbridgeStandIn(cmd="/hawkbot/cmd_vel", pose="/odom")
    bridge.publishing = False
    try:
        link = RosbridgeLink(
            f"ros://127.0.0.1:{bridge.port}?cmd=/hawkbot/cmd_vel&pose=/odom&pose_type=nav_msgs/Odometry"
        )
        _wait(lambda: bridge.seen("subscribe", "/odom"), "the pose subscription")
        assert bridge.seen("subscribe", "/odom")[0]["type"] == "nav_msgs/Odometry"
        link.send(0.05, -0.2)
        link.send(0.09, 0.3, P.Flag.HOLD)  # hold and e-stop go out as zero twists
        _wait(lambda: len(bridge.seen("publish", "/hawkbot/cmd_vel")) == 2, "two commands")
        sent = [o["msg"] for o in bridge.seen("publish", "/hawkbot/cmd_vel")]
        assert [(m["linear"]["x"], m["angular"]["z"]) for m in sent] == [(0.05, -0.2), (0.0, 0.0)]
        assert bridge.seen("advertise", "/hawkbot/cmd_vel")[0]["type"] == "geometry_msgs/Twist"
        bridge.state = [1.25, -0.5, 2.0]
        bridge.publish(bridge.odometry())
        bridge.publish({"pose": {"position": {"x": 1.0}}})  # malformed: no orientation
        got: list = []
        malformed = P.Drop.MALFORMED.value
        _wait(lambda: got.extend(link.poll()) or link.receive.dropped[malformed] == 1, "the poses")
        assert len(got) == 1 and (got[0].x, got[0].y, got[0].theta) == pytest.approx((1.25, -0.5, 2.0))
        assert link.receive.accepted == 1
        link.close()

        def goodbyes():
            return bridge.seen("unsubscribe", "/odom") and bridge.seen("unadvertise", "/hawkbot/cmd_vel")

        _wait(goodbyes, "the goodbyes")
    finally:
        bridge.close()


def test_deploy_drives_a_robot_through_rosbridge_to_the_goal(tmp_path):
    """The deploy CLI with --link ros:// against the rosbridge stand-in's unicycle, at GOAL_SCALE."""
    from rosbridge_stand_in import RosbridgeStandIn

    from vhmpc_jax.config import load_robot, load_scenario
    from vhmpc_jax.metrics import min_clearance

    scenario, robot = load_scenario(REAL_SCENARIO), load_robot(REAL_ROBOT)
    bridge = RosbridgeStandIn(start=scenario.start, pose="/odom", scale=float(GOAL_SCALE))
    poses = []
    try:
        cmd = [sys.executable, "-m", "vhmpc_jax.deploy", "--robot", REAL_ROBOT, "--scenario", REAL_SCENARIO,
               "--link", f"ros://127.0.0.1:{bridge.port}?pose=/odom&pose_type=nav_msgs/Odometry",
               "--log", str(tmp_path / "log"), "--time-scale", GOAL_SCALE]  # fmt: skip
        proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        while proc.poll() is None:
            poses.append(list(bridge.state))
            time.sleep(0.01)
        out, err = proc.communicate(timeout=120)
    finally:
        bridge.close()
    assert proc.returncode == 0, err
    assert "goal" in out
    # where the stand-in's robot stopped: within the robot file's goal tolerance over (x, y, θ)
    assert np.linalg.norm(np.array(bridge.state) - np.asarray(scenario.goal)) <= robot.goal_tolerance
    clearance = min_clearance(np.array(poses)[:, :2], scenario.obstacles, robot.robot_radius)
    assert clearance >= -0.005, clearance  # the collision tolerance's 5 mm
    assert bridge.command == (0.0, 0.0)  # stopped at the goal


def _wait(cond, what: str, timeout: float = 10.0) -> None:
    end = time.monotonic() + timeout
    while not cond():
        if time.monotonic() > end:
            raise AssertionError(f"timed out waiting for {what}")
        time.sleep(0.01)


def test_sigint_over_rosbridge_leaves_a_zero_twist(tmp_path):
    """The shutdown's zero commands reach the robot before the link closes."""
    from rosbridge_stand_in import RosbridgeStandIn

    from vhmpc_jax.config import load_scenario

    bridge = RosbridgeStandIn(start=load_scenario(REAL_SCENARIO).start, pose="/odom", scale=10.0)
    try:
        cmd = [sys.executable, "-m", "vhmpc_jax.deploy", "--robot", REAL_ROBOT, "--scenario", REAL_SCENARIO,
               "--link", f"ros://127.0.0.1:{bridge.port}?pose=/odom&pose_type=nav_msgs/Odometry",
               "--time-scale", "10"]  # fmt: skip
        proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        _wait(
            lambda: bridge.command[0] > 0.05 or proc.poll() is not None, "the robot moving", timeout=STARTUP_S
        )
        assert proc.poll() is None and bridge.command[0] > 0.05  # interrupted while driving
        proc.send_signal(signal.SIGINT)
        _, err = proc.communicate(timeout=30)
        assert proc.returncode == 130, (proc.returncode, err)
        # the stand-in's server thread takes the last messages in its own time
        _wait(
            lambda: bridge.command == (0.0, 0.0) and bridge.seen("unadvertise", "/cmd_vel"), "the zero twist"
        )
    finally:
        bridge.close()
