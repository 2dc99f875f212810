"""Ctrl-C on `teleop demo` at any moment: while it starts (the robot bridge not yet ready) and
while it runs, it exits cleanly and promptly with the summary so far, and leaves no process."""
import json
import signal
import subprocess
import sys
import time

import pytest

from tracker.paths import REPO_ROOT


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


def _python_children(pid: int) -> list[int]:
    out = []
    for k in _children(pid):
        try:
            with open(f"/proc/{k}/cmdline", "rb") as f:
                if b"python" in f.read():
                    out.append(k)
        except FileNotFoundError:
            pass
    return out


@pytest.mark.parametrize("running", [False, True], ids=["starting", "running"])
def test_ctrl_c_exits_promptly_with_the_summary(running, tmp_path):
    """Starting: Ctrl-C once the demo's camera and bridge processes are up (the handler is in place by then),
    while the tracker, the retargeter and the bridge are still being made ready. Running: once the
    recording has frames in it. The bounds lie below the hangs they guard against (a 3 s wait for
    a bridge that never answered, on top of the start-up; the bridge's 5 s kill) and leave room
    for a slow machine."""
    rec = tmp_path / "i.mcap"
    p = subprocess.Popen([sys.executable, "-m", "teleop.cli", "demo", "--seconds", "30", "--json",
                          "--no-cpu-latency", "--record", str(rec)], stdout=subprocess.PIPE,
                         stderr=subprocess.PIPE, text=True, cwd=str(REPO_ROOT))
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline and p.poll() is None:
        kids = _python_children(p.pid)
        # both the camera and the bridge process: the signal must leave neither behind
        if len(kids) >= 2 and (not running or (rec.exists() and rec.stat().st_size > 1_000_000)):
            break
        time.sleep(0.05)
    assert p.poll() is None, p.stderr.read()
    assert len(kids) >= 2, f"the demo did not start its camera and bridge processes: {kids}"
    t = time.monotonic()
    p.send_signal(signal.SIGINT)
    out, err = p.communicate(timeout=20)
    dt = time.monotonic() - t
    assert p.returncode == 0, err[-800:]
    summary = json.loads(out.strip().splitlines()[-1])
    assert summary["interrupted"] is True
    assert (summary["frames"] > 0) == running
    # starting: the retargeter being built when the signal came is finished first (about 1 s)
    assert dt < (4.0 if not running else 2.5), dt
    deadline = time.monotonic() + 10
    while time.monotonic() < deadline and any(_running(k) for k in kids):
        time.sleep(0.1)
    alive = [k for k in kids if _running(k)]
    assert not alive, f"left behind: {alive}"
