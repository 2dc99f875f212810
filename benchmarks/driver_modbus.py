"""Benchmark: the Modbus hand driver's servo tick (one goal write, function 16, then one present read,
function 3) at 100 Hz for ~3 s against the simulated hand (teleop.drivers.modbus_sim) over loopback
TCP. Target: <= 1 ms a tick.

By default the simulator runs in its own process (``python -m teleop.drivers.modbus_sim``), as a
real hand would be outside ours; ``--in-process`` runs it on threads of this process (it then shares
the GIL with the driver). Prints one JSON line; times in milliseconds.

What the figures are: the driver (pymodbus's sync client) and pymodbus's asyncio server in Python.
The first request of a tick costs ~0.3 ms more than the second on the 2-core sandbox: the simulator
sleeps 9 ms between ticks and waking it takes that long (back to back, both requests take ~0.22 ms).
A real hand adds its own reply time instead, and on RTU the wire time (``rtu_wire_ms_at_115200``).

Run: .venv/bin/python benchmarks/driver_modbus.py [--seconds S] [--in-process]
"""
from __future__ import annotations

import sys
from pathlib import Path

# benchmarks/retarget.py would shadow the `retarget` package: keep this folder off the path
sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != Path(__file__).resolve().parent]

import argparse  # noqa: E402
import json  # noqa: E402
import logging  # noqa: E402
import subprocess  # noqa: E402
import time  # noqa: E402
from types import SimpleNamespace  # noqa: E402

import numpy as np  # noqa: E402

from teleop.drivers.modbus import from_config  # noqa: E402
from teleop.drivers.modbus_sim import INSPIRE_ERROR, INSPIRE_GOAL, INSPIRE_PRESENT, ModbusHandSim  # noqa: E402
from tracker.paths import REPO_ROOT  # noqa: E402
from tracker.stats import summary  # noqa: E402

#: the Inspire RH56's actuators in register order, and their ranges (radians, dex-urdf's URDF)
JOINTS = [("pinky_proximal_joint", 1.47), ("ring_proximal_joint", 1.47), ("middle_proximal_joint", 1.47),
          ("index_proximal_joint", 1.47), ("thumb_proximal_pitch_joint", 0.6), ("thumb_proximal_yaw_joint", 1.308)]
KEYS = ("median", "p95", "p99")
RTU_BAUD = 115200


def rtu_wire_ms(n: int, baud: int = RTU_BAUD) -> float:
    """What one tick's four RTU frames take on an RS-485 wire (8N1: 10 bits a byte), with the 3.5
    characters of silence that end each frame: function 16 of n registers (9 + 2n bytes) and its
    reply (8), function 3 (8) and its reply (5 + 2n). Loopback TCP moves them at memory speed."""
    nbytes = (9 + 2 * n) + 8 + 8 + (5 + 2 * n)
    return round((nbytes + 4 * 3.5) * 10 / baud * 1e3, 3)


def inspire_hand():
    """The Inspire hand's model where ../shared has it, else a stand-in with its joints and limits
    (the driver uses only ``actuated``, ``lower`` and ``upper``)."""
    try:
        from retarget.robot_hand import RobotHand, RobotHandConfig

        return RobotHand(RobotHandConfig.load(REPO_ROOT / "configs" / "hands" / "inspire_right.yaml")), "inspire_right"
    except Exception:  # noqa: BLE001 - no shared data (or no Pinocchio): the stand-in is as good for timing
        names = [j for j, _ in JOINTS]
        return SimpleNamespace(actuated=names, lower=np.zeros(6), upper=np.array([u for _, u in JOINTS])), "stand-in"


def start_sim(in_process: bool):
    """(port, stop) of a simulated hand with the Inspire register map."""
    if in_process:
        sim = ModbusHandSim(6).start()
        return sim.port, sim.stop
    p = subprocess.Popen([sys.executable, "-m", "teleop.drivers.modbus_sim", "--joints", "6", "--port", "0"],
                         stdout=subprocess.PIPE, text=True, cwd=REPO_ROOT)
    line = json.loads(p.stdout.readline())

    def stop():
        p.terminate()
        p.wait(timeout=5)

    return line["port"], stop


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=3.0)
    ap.add_argument("--hz", type=float, default=100.0)
    ap.add_argument("--in-process", action="store_true", help="run the simulator on threads of this process")
    args = ap.parse_args()
    logging.basicConfig(level=logging.WARNING)
    hand, hand_name = inspire_hand()
    by_name = dict(JOINTS)
    joints = {name: {"index": k, "raw_min": 0, "raw_max": 1000, "rad_at_min": by_name[name], "rad_at_max": 0.0}
              for k, (name, _) in enumerate(JOINTS)}
    port, stop = start_sim(args.in_process)
    drv = from_config(hand, {"host": "127.0.0.1", "port": port, "registers": {
        "goal": INSPIRE_GOAL, "present": INSPIRE_PRESENT, "error": INSPIRE_ERROR}, "joints": joints}, "benchmark")
    tick, wr, rd, b2b, late = [], [], [], [], 0
    try:
        drv.enable()
        lo, hi = np.asarray(hand.lower, float), np.asarray(hand.upper, float)
        period = 1.0 / args.hz
        n = int(round(args.seconds * args.hz))
        t_next = time.perf_counter()
        for k in range(n):
            # a slow open-close sweep, so every goal differs from the last
            q = lo + (hi - lo) * (0.5 + 0.4 * np.sin(2 * np.pi * 0.5 * k * period))
            t0 = time.perf_counter()
            drv.write(q)
            t1 = time.perf_counter()
            drv.read()
            t2 = time.perf_counter()
            wr.append((t1 - t0) * 1e3)
            rd.append((t2 - t1) * 1e3)
            tick.append((t2 - t0) * 1e3)
            t_next += period
            delay = t_next - time.perf_counter()
            if delay > 0:
                time.sleep(delay)
            else:
                late += 1
        # a control: the same ticks back to back (no idle between them for the simulator to fall asleep in)
        for k in range(n):
            t0 = time.perf_counter()
            drv.write(lo + (hi - lo) * (0.5 + 0.4 * np.sin(0.01 * k)))
            drv.read()
            b2b.append((time.perf_counter() - t0) * 1e3)
        faults = drv.faults()
    finally:
        drv.close()
        stop()
    print(json.dumps({"bench": "driver.modbus", "joints": 6, "hand": hand_name, "transport": "tcp loopback",
                      "simulator": "in-process" if args.in_process else "subprocess", "hz": args.hz,
                      "ticks": len(tick), "tick_ms": summary(tick, KEYS), "tick_max_ms": round(max(tick), 3),
                      "write_ms": summary(wr, KEYS), "read_ms": summary(rd, KEYS), "late_ticks": late,
                      "back_to_back_tick_ms": summary(b2b, KEYS),
                      "rtu_wire_ms_at_115200": rtu_wire_ms(6), "target_ms": 1.0,
                      "within_target": {"median": bool(np.median(tick) <= 1.0),
                                        "p99": bool(np.percentile(tick, 99) <= 1.0)}, "faults": faults}))


if __name__ == "__main__":
    main()
