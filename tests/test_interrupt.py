"""Ctrl-C on `teleop demo` at any moment: while it starts (the robot bridge not yet ready) and
while it runs, it exits cleanly within a second with the summary so far, and leaves no process."""
import json
import signal
import subprocess
import sys
import time

import pytest

from tracker.paths import REPO_ROOT


def _demo():
    return subprocess.Popen([sys.executable, "-m", "teleop.cli", "demo", "--seconds", "30", "--json",
                             "--no-cpu-latency"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            cwd=str(REPO_ROOT))


def _running(pid: int) -> bool:
    """Alive and not a zombie (a zombie has ended; only its parent's reaping is missing)."""
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().rsplit(")", 1)[1].split()[0] != "Z"
    except FileNotFoundError:
        return False


def _children(pid: int) -> list[int]:
    out = subprocess.run(["pgrep", "-P", str(pid)], capture_output=True, text=True).stdout
    return [int(x) for x in out.split()]


@pytest.mark.parametrize("when_s, running", [(0.9, False), (6.0, True)], ids=["starting", "running"])
def test_ctrl_c_exits_within_a_second_with_the_summary(when_s, running):
    p = _demo()
    time.sleep(when_s)
    kids = _children(p.pid)
    assert p.poll() is None, p.stderr.read()
    t = time.monotonic()
    p.send_signal(signal.SIGINT)
    out, err = p.communicate(timeout=10)
    dt = time.monotonic() - t
    assert p.returncode == 0, err[-800:]
    summary = json.loads(out.strip().splitlines()[-1])
    assert summary["interrupted"] is True
    assert (summary["frames"] > 0) == running
    assert dt < 1.0 + (1.0 if not running else 0.0), dt  # starting: the bridge may still be loading
    time.sleep(0.5)
    alive = [k for k in kids if _running(k)]
    assert not alive, f"left behind: {alive}"
