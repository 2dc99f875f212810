"""Benchmark: how fast the product starts. `teleop demo --seconds 2` end to end (wall time from
launch to exit), the first command's time after the command line started (``first_command_s`` of
the demo's summary), and the import time of the command line, over a few runs on a warm machine
(the compiled kernels and the mesh cache in place: one run first that is not counted).

Run: .venv/bin/python benchmarks/startup.py [--runs N]. Prints JSON lines.
"""
from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != Path(__file__).resolve().parent]

from tracker.stats import summary  # noqa: E402


def demo_once() -> tuple[float, float | None]:
    t = time.monotonic()
    out = subprocess.run([sys.executable, "-m", "teleop.cli", "demo", "--seconds", "2", "--json"], cwd=ROOT,
                         capture_output=True, text=True, timeout=120)
    wall = time.monotonic() - t
    if out.returncode != 0:
        raise SystemExit(f"teleop demo failed: {out.stderr[-500:]}")
    return wall, json.loads(out.stdout.strip().splitlines()[-1]).get("first_command_s")


def import_once() -> float:
    out = subprocess.run([sys.executable, "-X", "importtime", "-c", "import teleop.cli"], cwd=ROOT,
                         capture_output=True, text=True, timeout=60)
    last = [line for line in out.stderr.splitlines() if line.strip().endswith("teleop.cli")][-1]
    return int(last.split("|")[1]) / 1e6  # cumulative µs → s


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--runs", type=int, default=3)
    args = ap.parse_args()
    demo_once()  # warm: compiled kernels, the mesh and sphere caches, the synergy map
    walls, firsts = zip(*(demo_once() for _ in range(args.runs)))
    print(json.dumps({"bench": "startup.demo", "runs": args.runs, "seconds": 2,
                      "wall_s": summary(walls, ("median", "max")), "first_command_s": summary(firsts, ("median", "max")),
                      "import_cli_s": round(import_once(), 3), "targets": {"wall_s": 4.0, "first_command_s": 2.0}}))


if __name__ == "__main__":
    main()
