"""A ROS 2 link through rosbridge (roslibpy): ``--link ros://HOST:9090?cmd=/cmd_vel&pose=/amcl_pose``.

For robots with a ROS 2 stack (the paper's Hawkbot ships one): commands are published as
``geometry_msgs/Twist`` on ``cmd`` (default ``/cmd_vel``), the pose is read from ``pose``
(default ``/amcl_pose``) of type ``pose_type`` (``geometry_msgs/PoseWithCovarianceStamped``
by default; ``geometry_msgs/PoseStamped`` and ``nav_msgs/Odometry`` are understood too).
On the robot: ``ros2 launch rosbridge_server rosbridge_websocket_launch.xml``; here:
``pip install roslibpy`` (the ``ros`` extra). The robot's own driver then owns the
watchdog and the limits; rosbridge carries no HMAC (secure the network instead).
The message conversions below are plain functions, tested without a ROS installation.
"""

from __future__ import annotations

import math
import threading
import time
from urllib.parse import parse_qs, urlparse

from vhmpc_jax.config import ConfigError
from vhmpc_jax.deploy import protocol as P

POSE_TYPES = ("geometry_msgs/PoseWithCovarianceStamped", "geometry_msgs/PoseStamped", "nav_msgs/Odometry")


def parse_ros_url(url: str) -> dict:
    u = urlparse(url)
    if u.scheme != "ros" or not u.hostname:
        raise ConfigError(
            f"--link: expected ros://HOST[:PORT][?cmd=TOPIC&pose=TOPIC&pose_type=TYPE], got {url!r}"
        )
    q = {k: v[-1] for k, v in parse_qs(u.query).items()}
    unknown = set(q) - {"cmd", "pose", "pose_type"}
    if unknown:
        raise ConfigError(f"--link: unknown query key {sorted(unknown)[0]!r} (allowed: cmd, pose, pose_type)")
    pose_type = q.get("pose_type", POSE_TYPES[0])
    if pose_type not in POSE_TYPES:
        raise ConfigError(f"--link: pose_type: expected one of {', '.join(POSE_TYPES)}, got {pose_type!r}")
    return {
        "host": u.hostname,
        "port": u.port or 9090,
        "cmd": q.get("cmd", "/cmd_vel"),
        "pose": q.get("pose", "/amcl_pose"),
        "pose_type": pose_type,
    }


def yaw(q: dict) -> float:
    """Heading (rad) of a geometry_msgs/Quaternion dict."""
    x, y, z, w = (float(q[k]) for k in ("x", "y", "z", "w"))
    return math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


def pose_of(msg: dict, pose_type: str) -> tuple[float, float, float]:
    """(x, y, θ) of a pose message of one of :data:`POSE_TYPES`."""
    if pose_type == "geometry_msgs/PoseStamped":
        pose = msg["pose"]
    else:  # PoseWithCovarianceStamped and Odometry nest a PoseWithCovariance
        pose = msg["pose"]["pose"]
    return float(pose["position"]["x"]), float(pose["position"]["y"]), yaw(pose["orientation"])


def twist(v: float, omega: float) -> dict:
    """A geometry_msgs/Twist dict for a unicycle command."""
    return {"linear": {"x": float(v), "y": 0.0, "z": 0.0}, "angular": {"x": 0.0, "y": 0.0, "z": float(omega)}}


class RosbridgeLink:
    """The controller's link interface (send, poll, close, counters) over rosbridge."""

    def __init__(self, url: str):
        cfg = parse_ros_url(url)
        try:
            import roslibpy
        except ImportError:
            raise ConfigError("--link ros://: needs roslibpy (pip install 'vhmpc_jax[ros]')") from None
        self.addr = (cfg["host"], cfg["port"])
        self.client = roslibpy.Ros(host=cfg["host"], port=cfg["port"])
        self.client.run(timeout=10)
        self.cmd = roslibpy.Topic(self.client, cfg["cmd"], "geometry_msgs/Twist")
        self.pose_topic = roslibpy.Topic(self.client, cfg["pose"], cfg["pose_type"])
        self.pose_type = cfg["pose_type"]
        self._lock = threading.Lock()
        self._inbox: list[P.Telemetry] = []
        self._seq = P.Sequence()
        self.receive = P.Receiver(bytes(32), P.decode_telemetry)  # counters only (rosbridge has no tags)
        self.sent = 0
        self.pose_topic.subscribe(self._on_pose)

    def _on_pose(self, msg: dict) -> None:
        try:
            x, y, th = pose_of(msg, self.pose_type)
        except (KeyError, TypeError, ValueError):
            self.receive.dropped[P.Drop.MALFORMED.value] += 1
            return
        # rosbridge gives no measured velocity here: NaN, so the controller waits out its
        # stop timeout at the goal instead of reading "stopped".
        t = P.Telemetry(self._seq(), time.monotonic_ns() // 1000, x, y, th, math.nan, math.nan, 0, self.sent)
        with self._lock:
            self._inbox.append(t)
            self.receive.accepted += 1

    def send(self, v: float, omega: float, flags: int = 0) -> int:
        if flags & (P.Flag.HOLD | P.Flag.ESTOP):
            v = omega = 0.0
        self.cmd.publish(twist(v, omega))
        self.sent += 1
        return self.sent

    def poll(self) -> list[P.Telemetry]:
        with self._lock:
            out, self._inbox = self._inbox, []
        return out

    def close(self, timeout: float = 2.0) -> None:
        """Unsubscribe, unadvertise and close the WebSocket, then stop roslibpy's reactor.

        roslibpy's ``terminate`` alone stops the reactor before it has written what is
        queued, so the last commands (the zero twists of a shutdown) and the goodbyes never
        left (found by tests/test_deploy.py against a rosbridge-protocol server). Closing
        first and waiting for the connection to go flushes them.
        """
        gone = threading.Event()
        self.client.on("close", lambda *_: gone.set())
        self.pose_topic.unsubscribe()
        self.cmd.unadvertise()
        if self.client.is_connected:
            self.client.close()
            gone.wait(timeout)
        self.client.terminate()
