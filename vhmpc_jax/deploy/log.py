"""Deploy logs: one row per control cycle in ``deploy.csv`` and ``deploy.mcap``.

The MCAP file (written with the ``mcap`` library, JSON messages with a JSON schema) opens
in Foxglove and other MCAP tools: topic ``/vhmpc/cycle`` holds the rows below, topic
``/vhmpc/summary`` the run's outcome and counters. ``python -m experiments.fig10 --log
DIR`` draws the CSV like the paper's Fig. 10. The CSV is flushed after every row, so a
controller that crashes or is killed leaves every cycle it ran; the MCAP file is complete
only after a clean exit.
"""

from __future__ import annotations

import csv
import json
import time
from pathlib import Path

COLUMNS = (
    "t",  # robot-clock time of the cycle, s
    "x",
    "y",
    "theta",  # pose used (telemetry or external source)
    "pose_age_s",
    "meas_v",
    "meas_omega",  # the robot's measured velocities
    "robot_status",  # telemetry status bits (protocol.Status)
    "v",
    "omega",  # command sent
    "horizon",  # 0 when no solve ran (hold)
    "solve_ms",
    "status",  # solved, cold_restart, stall_restart, fallback, overrun, stale_hold, goal_hold
)

_SCHEMA = {
    "type": "object",
    "properties": {c: {"type": "string" if c == "status" else "number"} for c in COLUMNS},
}


class DeployLog:
    def __init__(self, out: Path):
        from mcap.writer import Writer

        out.mkdir(parents=True, exist_ok=True)
        self.out = out
        self._csv_file = open(out / "deploy.csv", "w", newline="")
        self._csv = csv.DictWriter(self._csv_file, fieldnames=list(COLUMNS))
        self._csv.writeheader()
        self._mcap_file = open(out / "deploy.mcap", "wb")
        self._mcap = Writer(self._mcap_file)
        self._mcap.start(profile="", library="vhmpc_jax")
        schema = self._mcap.register_schema(
            name="vhmpc.Cycle", encoding="jsonschema", data=json.dumps(_SCHEMA).encode()
        )
        self._cycle = self._mcap.register_channel(
            topic="/vhmpc/cycle", message_encoding="json", schema_id=schema
        )
        summary = self._mcap.register_schema(
            name="vhmpc.Summary", encoding="jsonschema", data=b'{"type":"object"}'
        )
        self._summary = self._mcap.register_channel(
            topic="/vhmpc/summary", message_encoding="json", schema_id=summary
        )

    def write(self, row: dict) -> None:
        row = {c: row.get(c, "") for c in COLUMNS}
        self._csv.writerow(row)
        self._csv_file.flush()  # once a cycle: a controller that is killed leaves its rows
        ns = time.time_ns()
        self._mcap.add_message(self._cycle, log_time=ns, publish_time=ns, data=json.dumps(row).encode())

    def close(self, summary: dict) -> None:
        ns = time.time_ns()
        self._mcap.add_message(self._summary, log_time=ns, publish_time=ns, data=json.dumps(summary).encode())
        self._mcap.finish()
        self._mcap_file.close()
        self._csv_file.close()
        (self.out / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
