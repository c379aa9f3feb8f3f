"""``python -m vhmpc_jax.deploy.golden --out hardware/esp32/golden_vectors.txt``.

Golden packet vectors of the protocol, written by the Python implementation and read by
the firmware's host test (``hardware/esp32/host_test.c``); the test suite checks that
both agree with the file. Floats are written as their IEEE-754 single-precision bits.
The key is a fixed test key, used nowhere else.
"""

from __future__ import annotations

import argparse
import struct
from pathlib import Path

from vhmpc_jax.deploy import protocol as P

TEST_KEY = bytes(range(1, 33))


def f32_bits(x: float) -> str:
    return f"{struct.unpack('<I', struct.pack('<f', x))[0]:08x}"


def f32(x: float) -> float:
    return struct.unpack("<f", struct.pack("<f", x))[0]


COMMANDS = [
    P.Command(1, 0, 0.0, 0.0, 0),
    P.Command(1_765_000_000_000_001, 123_456_789, f32(0.1), f32(-1.5707963), 0),
    P.Command(2**63 + 5, 2**40, f32(-0.05), f32(0.75), int(P.Flag.HOLD)),
    P.Command(42, 7, 0.0, 0.0, int(P.Flag.ESTOP)),
]
TELEMETRY = [
    P.Telemetry(1, 0, 0.0, 0.0, 0.0, 0.0, 0.0, 0, 0),
    P.Telemetry(
        99, 500_000, f32(1.25), f32(-3.5), f32(3.1415927), f32(0.1), f32(-0.2), int(P.Status.CLAMPED), 98
    ),
    P.Telemetry(
        2**50, 2**33, f32(7.0), f32(7.0), f32(-0.001), 0.0, 0.0, int(P.Status.WATCHDOG | P.Status.ESTOP), 3
    ),
]


def lines(key: bytes = TEST_KEY) -> list[str]:
    out = ["# vhmpc protocol v1 golden vectors (python -m vhmpc_jax.deploy.golden)", f"key {key.hex()}"]
    for c in COMMANDS:
        out.append(
            f"command {c.seq} {c.time_us} {f32_bits(c.v)} {f32_bits(c.omega)} {c.flags} "
            f"{P.encode_command(key, c).hex()}"
        )
    for t in TELEMETRY:
        vals = " ".join(f32_bits(v) for v in (t.x, t.y, t.theta, t.v, t.omega))
        out.append(
            f"telemetry {t.seq} {t.time_us} {vals} {t.status} {t.cmd_seq} {P.encode_telemetry(key, t).hex()}"
        )
    good_c = P.encode_command(key, COMMANDS[1])
    good_t = P.encode_telemetry(key, TELEMETRY[1])
    forged = bytearray(good_c)
    forged[20] ^= 0x01
    bad_tag = bytearray(good_t)
    bad_tag[-1] ^= 0x80
    wrong_magic = b"VHX1" + good_c[4:]
    nan_body = struct.pack("<4sQQffI", P.CMD_MAGIC, 5, 5, float("nan"), 0.0, 0)
    rejects = [
        ("command", "short", good_c[:-1]),
        ("command", "short", b""),
        ("command", "oversized", good_c + b"\x00"),
        ("command", "forged", bytes(forged)),
        ("command", "malformed", wrong_magic),
        ("command", "malformed", nan_body + P.tag(key, nan_body)),
        ("command", "forged", P.encode_command(bytes(32), COMMANDS[1])),  # another key
        ("telemetry", "forged", bytes(bad_tag)),
        ("telemetry", "short", good_t[:10]),
        (
            "telemetry",
            "malformed",
            good_c + bytes(P.TEL_BYTES - P.CMD_BYTES),
        ),  # a command where telemetry is due
    ]
    for kind, why, data in rejects:
        out.append(f"reject {kind} {why} {data.hex() or '-'}")
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(
        prog="python -m vhmpc_jax.deploy.golden", description=__doc__.splitlines()[0]
    )
    ap.add_argument("--out", required=True)
    args = ap.parse_args(argv)
    Path(args.out).write_text("\n".join(lines()) + "\n")
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
