"""``python -m vhmpc_jax.deploy``: the IPOPT variable-horizon MPC driving a robot over UDP.

    python -m vhmpc_jax.deploy --robot configs/robot/paper_real.toml \\
        --scenario configs/scenarios/paper_real.toml --link udp://ROBOT:9870 \\
        --key-file ~/.config/vhmpc/link.key --log runs/deploy

Exits 0 when the goal is reached and the robot stopped; otherwise non-zero with a one-line
reason: 2 bad configuration, 3 lost link, 4 collision risk, 5 timed out, 6 stale pose
(an external pose source silent for the link timeout), 130 interrupted
(SIGINT/SIGTERM; zero commands are sent first). See hardware/PROTOCOL.md for the link.
"""

from __future__ import annotations

import argparse
import sys

from vhmpc_jax.config import ConfigError, check_compatible, load_robot, load_scenario


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m vhmpc_jax.deploy", description=__doc__.splitlines()[0])
    ap.add_argument("--robot", required=True)
    ap.add_argument("--scenario", required=True)
    ap.add_argument(
        "--link",
        required=True,
        help="udp://HOST:PORT of the robot, or ros://HOST:PORT?cmd=...&pose=... (rosbridge)",
    )
    ap.add_argument("--key-file", help="64 hex characters; or set $VHMPC_LINK_KEY")
    ap.add_argument("--insecure", action="store_true", help="run without a key (all-zero key; warns)")
    ap.add_argument(
        "--pose",
        help="udp://HOST:PORT: an external pose stream (e.g. a localiser) instead of the telemetry pose",
    )
    ap.add_argument("--log", help="directory for deploy.csv, deploy.mcap and summary.json")
    ap.add_argument("--max-pose-age", type=float, default=1.0, help="s; older poses make the controller hold")
    ap.add_argument("--link-timeout", type=float, default=3.0, help="s without valid telemetry: lost link")
    ap.add_argument(
        "--time-scale", type=float, default=1.0, help="run K times faster (simulated robots only)"
    )
    ap.add_argument("--time-limit", type=float, default=None, help="s (default: the scenario's)")
    ap.add_argument(
        "--margin", type=float, default=0.02, help="m added to the robot radius in the MPC (default 0.02)"
    )
    ap.add_argument(
        "--cold-duals",
        action="store_true",
        help="start IPOPT's multipliers afresh each cycle (as the reference)",
    )
    ap.add_argument(
        "--codegen", action="store_true", help="compile the MPC's functions to C first (CasADi JIT; needs cc)"
    )
    args = ap.parse_args(argv)

    from vhmpc_jax.deploy import protocol as P
    from vhmpc_jax.deploy.controller import Exit, PoseListener, UdpLink, run, settings_from
    from vhmpc_jax.deploy.log import DeployLog

    try:
        robot = load_robot(args.robot)
        scenario = load_scenario(args.scenario)
        check_compatible(scenario, robot)
        if args.link.startswith("ros://"):
            from vhmpc_jax.deploy.ros import RosbridgeLink

            link = RosbridgeLink(args.link)
        else:
            link = UdpLink(args.link, P.load_key(args.key_file, args.insecure))
        pose_source = PoseListener(args.pose, P.load_key(args.key_file, args.insecure)) if args.pose else None
        if args.time_scale <= 0:
            raise ConfigError(f"--time-scale: expected a positive number, got {args.time_scale}")
    except ConfigError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return Exit.CONFIG
    if args.insecure and not args.key_file:
        print(
            "warning: --insecure: commands are signed with an all-zero key; anyone can forge them",
            file=sys.stderr,
        )
    log = DeployLog(__import__("pathlib").Path(args.log)) if args.log else None
    try:
        outcome = run(robot, scenario, link, settings_from(args), log, pose_source)
    finally:
        link.close()
        if pose_source is not None:
            pose_source.close()
    if log is not None:
        log.close({"code": outcome.code, "reason": outcome.reason, **outcome.counters})
    stream = sys.stdout if outcome.code == Exit.GOAL else sys.stderr
    print(outcome.reason, file=stream)
    return outcome.code


if __name__ == "__main__":
    raise SystemExit(main())
