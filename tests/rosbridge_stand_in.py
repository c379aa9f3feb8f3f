"""A rosbridge server's side of the rosbridge v2 protocol, with a unicycle behind it.

No ROS installation runs here, so this stands in for ``rosbridge_server`` and a robot
driver: a real WebSocket server on loopback (the ``websockets`` library) that speaks the
JSON operations roslibpy uses (advertise, unadvertise, publish, subscribe, unsubscribe).
Twist messages published on ``cmd`` drive a unicycle integrated in robot time (``scale``
times the wall clock), whose pose is published on ``pose`` as ``nav_msgs/Odometry`` at
``rate_hz`` of robot time. Every operation received is recorded in ``ops``.
"""

from __future__ import annotations

import json
import math
import threading
import time

from websockets.sync.server import serve


class RosbridgeStandIn:
    def __init__(self, start=(0.0, 0.0, 0.0), cmd="/cmd_vel", pose="/odom", scale=1.0, rate_hz=20.0):
        self.state = list(map(float, start))
        self.cmd_topic, self.pose_topic = cmd, pose
        self.scale, self.rate_hz = float(scale), float(rate_hz)
        self.ops: list[dict] = []
        self.command = (0.0, 0.0)
        self.publishing = True  # the test may pause the pose stream
        self._lock = threading.Lock()
        self._clients: set = set()
        self._server = serve(self._handle, "127.0.0.1", 0)
        self.port = self._server.socket.getsockname()[1]
        self._stop = threading.Event()
        self._threads = [
            threading.Thread(target=self._server.serve_forever, daemon=True),
            threading.Thread(target=self._physics, daemon=True),
        ]
        for t in self._threads:
            t.start()

    def _handle(self, ws) -> None:
        for raw in ws:
            op = json.loads(raw)
            with self._lock:
                self.ops.append(op)
                if op.get("op") == "subscribe" and op.get("topic") == self.pose_topic:
                    self._clients.add(ws)
                elif op.get("op") == "unsubscribe":
                    self._clients.discard(ws)
                elif op.get("op") == "publish" and op.get("topic") == self.cmd_topic:
                    msg = op["msg"]
                    self.command = (float(msg["linear"]["x"]), float(msg["angular"]["z"]))
        with self._lock:
            self._clients.discard(ws)

    def publish(self, msg: dict) -> None:
        """Send ``msg`` on the pose topic to every subscriber."""
        data = json.dumps({"op": "publish", "topic": self.pose_topic, "msg": msg})
        with self._lock:
            clients = list(self._clients)
        for ws in clients:
            try:
                ws.send(data)
            except Exception:  # a client that has just gone
                pass

    def odometry(self) -> dict:
        x, y, th = self.state
        q = {"x": 0.0, "y": 0.0, "z": math.sin(th / 2), "w": math.cos(th / 2)}
        pose = {"position": {"x": x, "y": y, "z": 0.0}, "orientation": q}
        return {"header": {"frame_id": "odom"}, "pose": {"pose": pose, "covariance": [0.0] * 36}}

    def _physics(self) -> None:
        dt = 0.005  # robot seconds per integration step
        next_pub, t_robot, last = 0.0, 0.0, time.monotonic()
        while not self._stop.is_set():
            time.sleep(dt / self.scale)
            now = time.monotonic()
            elapsed = (now - last) * self.scale
            last = now
            v, w = self.command
            x, y, th = self.state
            n = max(1, round(elapsed / dt))
            h = elapsed / n
            for _ in range(n):
                x, y, th = x + h * v * math.cos(th), y + h * v * math.sin(th), th + h * w
            self.state = [x, y, th]
            t_robot += elapsed
            if self.publishing and t_robot >= next_pub:
                self.publish(self.odometry())
                next_pub = t_robot + 1.0 / self.rate_hz

    def seen(self, op: str, topic: str) -> list[dict]:
        with self._lock:
            return [o for o in self.ops if o.get("op") == op and o.get("topic") == topic]

    def close(self) -> None:
        self._stop.set()
        self._server.shutdown()
        for t in self._threads:
            t.join(timeout=5)
