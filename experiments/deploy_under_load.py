"""The deploy loop against the simulated robot while other processes burn the CPU.

    python -m experiments.deploy_under_load [--burners 3] [--runs 3] [--scales 10,5] [--impair]
        [--stall-ms MS [--stall-every S] [--stall-sim]] [--out DIR]

``--time-scale K`` runs the robot's clock K times faster than the wall clock, so a stall
of the host (a busy CI machine) costs K times as much robot time: a solve longer than the
wall period T/K is an overrun, and the robot drives on an old command meanwhile. This
runs ``vhmpc_jax.robot_sim`` and ``vhmpc_jax.deploy`` on loopback (the real-world scenario
and robot) at each scale while ``--burners`` processes spin, optionally with the impaired
test's loss and latency (``--impair``) and with the controller, or with ``--stall-sim`` the
robot, frozen (SIGSTOP) for ``--stall-ms`` every ``--stall-every`` seconds once it drives.
It prints per run the exit code, overruns, the longest solve and the robot's true minimum
clearance over every physics tick. It is why the deploy tests that must reach the goal
run at 2x (tests/test_deploy.py, module notes).
"""

from __future__ import annotations

import argparse
import csv
import json
import multiprocessing as mp
import os
import secrets
import signal
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from vhmpc_jax.config import CONFIG_DIR
from vhmpc_jax.robot_sim import wait_listening

ROBOT = str(CONFIG_DIR / "robot" / "paper_real.toml")
SCENARIO = str(CONFIG_DIR / "scenarios" / "paper_real.toml")


def _burn() -> None:
    x = 0
    while True:
        x += 1


def _free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def run_once(
    scale: str,
    d: Path,
    impair: tuple[str, ...] = (),
    stall_s: float = 0.0,
    stall_every_s: float = 2.0,
    stall_sim: bool = False,
) -> dict:
    d.mkdir(parents=True, exist_ok=True)
    key = d / "link.key"
    key.write_text(secrets.token_bytes(32).hex())  # a fresh link key per run
    port = _free_port()
    sim = subprocess.Popen(
        [sys.executable, "-m", "vhmpc_jax.robot_sim", "--port", str(port), "--scenario", SCENARIO,
         "--key-file", str(key), "--time-scale", scale, "--duration", str(600 / float(scale)),
         "--stats", str(d / "sim.json"), *impair],
        stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    try:
        wait_listening(sim)
        t0 = time.monotonic()
        ctl = subprocess.Popen(
            [sys.executable, "-m", "vhmpc_jax.deploy", "--robot", ROBOT, "--scenario", SCENARIO,
             "--link", f"udp://127.0.0.1:{port}", "--key-file", str(key), "--log", str(d / "log"),
             "--time-scale", scale],
            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
        )  # fmt: skip
        stalls = 0
        while ctl.poll() is None:
            if stall_s > 0 and (d / "log" / "deploy.csv").exists():  # driving: freeze it now and then
                time.sleep(stall_every_s)
                if ctl.poll() is None:
                    frozen = sim if stall_sim else ctl
                    os.kill(frozen.pid, signal.SIGSTOP)
                    time.sleep(stall_s)
                    os.kill(frozen.pid, signal.SIGCONT)
                    stalls += 1
            else:
                time.sleep(0.05)
        wall = time.monotonic() - t0
    finally:
        sim.terminate()
        sim.wait(timeout=30)
    summary = json.loads((d / "log" / "summary.json").read_text())
    robot = json.loads((d / "sim.json").read_text())
    with open(d / "log" / "deploy.csv") as fh:
        solves = [float(r["solve_ms"]) for r in csv.DictReader(fh) if float(r["solve_ms"]) > 0]
    return {
        "time_scale": float(scale),
        "exit_code": ctl.returncode,
        "stalls": stalls,
        "wall_s": round(wall, 1),
        "solves": summary["solves"],
        "overruns": summary["overruns"],
        "longest_solve_ms": round(max(solves), 1),
        "wall_period_ms": round(500.0 / float(scale), 1),
        "min_true_clearance_m": round(robot["min_clearance"], 4),
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(
        prog="python -m experiments.deploy_under_load", description=__doc__.splitlines()[0]
    )
    ap.add_argument("--burners", type=int, default=3, help="CPU-burning processes beside the run")
    ap.add_argument("--runs", type=int, default=3, help="runs per time scale")
    ap.add_argument("--scales", default="10,5", help="comma-separated --time-scale values")
    ap.add_argument(
        "--impair",
        action="store_true",
        help="10 %% loss and 30 ms latency, as the deploy tests' impaired run",
    )
    ap.add_argument(
        "--stall-ms", type=float, default=0.0, help="freeze the controller (SIGSTOP) this long, wall ms"
    )
    ap.add_argument("--stall-sim", action="store_true", help="freeze the simulated robot instead")
    ap.add_argument("--stall-every", type=float, default=2.0, help="wall seconds between the freezes")
    ap.add_argument("--out", type=Path, default=None, help="where the runs' logs and results.json go")
    args = ap.parse_args(argv)
    out = args.out or Path(tempfile.mkdtemp(prefix="deploy-under-load-"))
    burners = [mp.Process(target=_burn, daemon=True) for _ in range(args.burners)]
    for b in burners:
        b.start()
    results = []
    try:
        for i in range(args.runs):
            for scale in args.scales.split(","):
                impair = ("--loss", "0.1", "--latency-ms", "30", "--seed", str(3 + i)) if args.impair else ()
                d = out / f"x{scale.strip()}_{i}"
                r = run_once(scale.strip(), d, impair, args.stall_ms / 1e3, args.stall_every, args.stall_sim)
                print(json.dumps(r), flush=True)
                results.append(r)
    finally:
        for b in burners:
            b.terminate()
    (out / "results.json").write_text(
        json.dumps(
            {
                "burners": args.burners,
                "impair": args.impair,
                "stall_ms": args.stall_ms,
                "stall_every_s": args.stall_every,
                "stall_sim": args.stall_sim,
                "runs": results,
            },
            indent=1,
        )
    )
    print(f"-> {out / 'results.json'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
