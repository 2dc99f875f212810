"""Benchmark: what the Dynamixel driver adds to a servo tick: one sync write of goal positions and
one sync read of present positions, at 100 Hz for ~3 s, through the vendor SDK at 3 Mbaud over a
pseudo-terminal to the protocol simulator (teleop/drivers/dynamixel_sim.py), which runs in its own
process as a real bus would (in-process, the simulator would compete for the GIL with the SDK's
busy-polling receive loop).

One JSON line (contract): {"bench": "driver.dynamixel", "joints": 16, "tick_ms": {median, p95, p99}}
plus write_ms and read_ms alone, failed reads, and wire_ms: the time the same bytes would take on a
real bus at the baud rate (a pty moves them at memory speed), which a real hand adds on top, with
the servos' Return Delay Time and the USB adapter's latency timer. Target: <= 1 ms per tick.

Run: .venv/bin/python benchmarks/driver.py [--seconds S] [--joints N]
"""
from __future__ import annotations

import sys
from pathlib import Path

# benchmarks/retarget.py would shadow the `retarget` package: keep this folder off the path
sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != Path(__file__).resolve().parent]

import argparse  # noqa: E402
import json  # noqa: E402
import logging  # noqa: E402
import math  # noqa: E402
import subprocess  # noqa: E402
import time  # noqa: E402
from types import SimpleNamespace  # noqa: E402

import numpy as np  # noqa: E402

from teleop.drivers import dynamixel_sim as ds  # noqa: E402
from teleop.drivers.base import DriverFault  # noqa: E402
from teleop.drivers.dynamixel import from_config  # noqa: E402
from tracker.paths import REPO_ROOT  # noqa: E402
from tracker.stats import summary  # noqa: E402

BAUD = 3000000
KEYS = ("median", "p95", "p99")


def stand_in_hand(n: int) -> SimpleNamespace:
    """A LEAP-like hand of n joints (what the driver reads of a RobotHand: names and limits, rad)."""
    return SimpleNamespace(actuated=[f"joint_{k}" for k in range(n)], lower=np.full(n, -0.5), upper=np.full(n, 1.5),
                           safe=np.full(n, 0.5), config=SimpleNamespace(path="benchmark"))


def wire_ms(n: int, baud: int) -> float:
    """Time on a real bus for one tick's bytes (8N1: 10 bits a byte), from the packets' own sizes."""
    write = ds.instruction_packet(ds.BROADCAST_ID, ds.SYNC_WRITE, bytes(4 + 5 * n))
    read = ds.instruction_packet(ds.BROADCAST_ID, ds.SYNC_READ, bytes(4 + n))
    status = ds.status_packet(0, 0, bytes(4))
    return (len(write) + len(read) + n * len(status)) * 10 / baud * 1e3


def run(seconds: float, n: int, hz: float) -> dict:
    sim = subprocess.Popen([sys.executable, "-m", "teleop.drivers.dynamixel_sim", "--ids", *map(str, range(n))],
                           stdout=subprocess.PIPE, text=True, cwd=REPO_ROOT)
    try:
        port = sim.stdout.readline().strip()
        hand = stand_in_hand(n)
        # retries 1: every read that misses its 20 ms deadline raises, and is counted
        drv = from_config(hand, {"port": port, "baudrate": BAUD, "timeout_ms": 20, "retries": 1,
                                 "joints": {j: {"id": k, "offset": math.pi} for k, j in enumerate(hand.actuated)}},
                          "benchmark")
        drv.enable()
        tick, wr, rd, failed = [], [], [], 0
        period = 1.0 / hz
        t_next = time.perf_counter()
        for k in range(int(seconds * hz)):
            q = 0.5 + 0.8 * np.sin(2 * np.pi * 0.5 * k * period + np.arange(n))
            t0 = time.perf_counter()
            drv.write(q)
            t1 = time.perf_counter()
            try:
                drv.read()
            except DriverFault:
                failed += 1
            t2 = time.perf_counter()
            tick.append((t2 - t0) * 1e3)
            wr.append((t1 - t0) * 1e3)
            rd.append((t2 - t1) * 1e3)
            t_next += period
            time.sleep(max(0.0, t_next - time.perf_counter()))
        drv.close()
    finally:
        sim.terminate()
        sim.wait(10)
    return {"bench": "driver.dynamixel", "joints": n, "tick_ms": summary(tick, KEYS), "write_ms": summary(wr, KEYS),
            "read_ms": summary(rd, KEYS), "ticks": len(tick), "failed_reads": failed, "hz": hz, "baudrate": BAUD,
            "link": "pty, simulator in its own process", "wire_ms": round(wire_ms(n, BAUD), 3), "target_ms": 1.0}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seconds", type=float, default=3.0)
    ap.add_argument("--joints", type=int, default=16)
    ap.add_argument("--hz", type=float, default=100.0)
    args = ap.parse_args()
    logging.basicConfig(level=logging.ERROR)  # failed reads are counted in the JSON line
    sys.stdout.write(json.dumps(run(args.seconds, args.joints, args.hz)) + "\n")


if __name__ == "__main__":
    main()
