"""The live status line (teleop.status_line): drawn on a real pseudo-terminal by a child process,
nothing drawn on a pipe or with quiet, the terminal restored after an exception and after Ctrl-C,
log records printed above the line, and the figures (p50/p99, recent fps, skipped/dropped)."""
from __future__ import annotations

import fcntl
import json
import math
import os
import re
import select
import signal
import struct
import subprocess
import sys
import termios
import time
from pathlib import Path
from types import SimpleNamespace as NS

import numpy as np
import pytest

from teleop.status_line import StatusLine, StreamingQuantiles

ROOT = Path(__file__).resolve().parents[1]

#: the line the scripted run of PRELUDE's drive() ends on
EXPECTED = "tracking  31.2 fps  e2e p50 3.7 / p99 9.8 ms  robot ok 3.6 ms  skipped 2  dropped 1"

# The child's side: fake pipeline stats and robot statuses with the fields StatusLine reads.
PRELUDE = r'''
import json, logging, os, signal, sys, time
from types import SimpleNamespace as NS
from teleop.status_line import StatusLine

class Stats:  # teleop.pipeline.PipelineStats, the fields the status line reads
    def __init__(self):
        self.frames, self.t_first, self.t_last, self.skipped = 0, None, None, 0
    def fps(self):
        return 0.0 if self.frames < 2 else (self.frames - 1) / (self.t_last - self.t_first)

def drive(line, n=100, sleep=0.0, stats=None):
    """n frames at 31.2 fps; e2e 3.7 ms, 9.8 ms on frames 48, 98, ..., the last 3.6 ms; 2 skipped, 1 dropped."""
    st = stats or Stats()
    for i in range(n):
        st.frames, st.t_first, st.t_last = i + 1, 0.0, i / 31.2
        lat = 3.6 if i == n - 1 else (9.8 if i % 50 == 48 else 3.7)
        robot = NS(state="ok", reason="", last_latency_ms=lat, last_seq=i + 1, sender="pipeline", t_ns=i)
        line.update(NS(status="tracking"), st, robot, skipped=2, dropped=1)
        if sleep:
            time.sleep(sleep)
    return st

def result(**kw):
    print("RESULT " + json.dumps(kw), flush=True)
'''

_ESC = re.compile(r"\x1b\[[0-?]*[ -/]*[@-~]|\x1b\][^\x07\x1b]*(\x07|\x1b\\)|\x1b[()][A-Za-z0-9]|\x1b[=>]")


def _env() -> dict:
    env = {k: v for k, v in os.environ.items()
           if k not in ("COLUMNS", "LINES", "NO_COLOR", "FORCE_COLOR", "TTY_COMPATIBLE", "TTY_INTERACTIVE")}
    env["TERM"] = "xterm"
    env["PYTHONPATH"] = str(ROOT) + os.pathsep + env.get("PYTHONPATH", "")
    return env


def _set_ctty() -> None:  # in the child: the pty (its stdin) becomes its controlling terminal
    fcntl.ioctl(0, termios.TIOCSCTTY, 0)
    # ^C must interrupt the child as it does a session started from a shell: a test run launched
    # as a background job (``make test &``) ignores SIGINT, and a child would inherit that
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def run_on_pty(code: str, cols: int = 120, on_output=None, timeout: float = 30.0) -> tuple[int, bytes]:
    """Run PRELUDE + ``code`` in a child whose stdin/stdout/stderr are a pseudo-terminal's slave
    (``cols`` wide, TERM=xterm, the pty its controlling terminal: ^C interrupts it); everything
    written there, read from the master side. ``on_output(bytes so far)`` may return bytes to type."""
    master, slave = os.openpty()
    fcntl.ioctl(slave, termios.TIOCSWINSZ, struct.pack("HHHH", 24, cols, 0, 0))
    proc = subprocess.Popen([sys.executable, "-c", PRELUDE + code], stdin=slave, stdout=slave, stderr=slave,
                            cwd=ROOT, env=_env(), start_new_session=True, preexec_fn=_set_ctty)
    os.close(slave)
    out = b""
    deadline = time.monotonic() + timeout
    try:
        while True:
            left = deadline - time.monotonic()
            if left <= 0:
                proc.kill()
                pytest.fail(f"the child ran past {timeout} s; its output: {out[-2000:]!r}")
            ready, _, _ = select.select([master], [], [], min(left, 0.5))
            if not ready:
                continue
            try:
                data = os.read(master, 65536)
            except OSError:  # EIO: the child closed the slave side (it exited)
                break
            if not data:
                break
            out += data
            if on_output is not None:
                typed = on_output(out)
                if typed:
                    os.write(master, typed)
        rc = proc.wait(timeout=10)
    finally:
        os.close(master)
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    return rc, out


def plain(raw: bytes) -> str:
    return _ESC.sub("", raw.decode("utf-8", "replace"))


def screen_lines(raw: bytes) -> list[str]:
    """What stays on the screen: ANSI escapes stripped, each line what follows its last carriage
    return (the status line is redrawn after ``\\r`` + erase-line)."""
    return [ln.rstrip("\r").split("\r")[-1] for ln in plain(raw).split("\n")]


def result_of(raw: bytes) -> dict:
    m = re.search(r"RESULT (\{.*\})", plain(raw))
    assert m, f"no RESULT line in {plain(raw)[-2000:]!r}"
    return json.loads(m.group(1))


def assert_cursor_restored(raw: bytes) -> None:
    hide, show = raw.rfind(b"\x1b[?25l"), raw.rfind(b"\x1b[?25h")
    assert hide >= 0, "the cursor was never hidden: no live line was drawn"
    assert show > hide, "the cursor is still hidden at the end"


# ----------------------------------------------------------------------------- on a terminal
def test_line_on_a_terminal_redrawn_in_place_and_throttled():
    code = r'''
line = StatusLine()
t0 = time.monotonic()
with line:
    drive(line, n=100, sleep=0.004)
wall = time.monotonic() - t0
result(enabled=line.enabled, redraws=line.redraws, wall=wall, text=line.text())
'''
    rc, raw = run_on_pty(code)
    assert rc == 0, plain(raw)
    res = result_of(raw)
    assert res["enabled"] is True
    assert res["text"] == EXPECTED
    assert_cursor_restored(raw)
    text = plain(raw)
    # the figures on the screen, on one line: the last line drawn is the final state
    lines = [ln for ln in screen_lines(raw) if ln]
    assert lines[0] == EXPECTED, lines
    assert lines[1].startswith("RESULT "), lines
    assert len(lines) == 2, lines  # redrawn in place: no stack of status lines
    for fig in ("31.2 fps", "p50 3.7", "p99 9.8 ms", "robot ok 3.6 ms", "skipped 2", "dropped 1"):
        assert fig in text
    # several redraws, each in place (carriage return + erase line), never a new line in between
    drawn = text[:text.index("RESULT")]
    assert drawn.count("fps") >= 3, drawn
    assert drawn.rstrip("\r\n").count("\n") == 0, drawn
    assert raw.count(b"\r\x1b[2K") >= 2
    # throttled to 10 Hz (100 updates): the first line, one per 0.1 s, the final one
    assert 2 <= res["redraws"] <= res["wall"] * 10 + 3, res
    assert res["redraws"] < 30, res


def test_line_fits_a_narrow_terminal():
    code = r'''
line = StatusLine()
with line:
    drive(line, n=20)
result(redraws=line.redraws)
'''
    rc, raw = run_on_pty(code, cols=40)
    assert rc == 0, plain(raw)
    lines = [ln for ln in screen_lines(raw) if ln and not ln.startswith("RESULT")]
    assert len(lines) == 1, lines  # one line, cut, never wrapped onto a second
    assert len(lines[0]) <= 40 and lines[0].startswith("tracking  31.2 fps"), lines


def test_terminal_restored_after_an_exception():
    code = r'''
line = StatusLine()
try:
    with line:
        drive(line, n=10)
        raise RuntimeError("boom")
except RuntimeError:
    print("AFTER", flush=True)
'''
    rc, raw = run_on_pty(code)
    assert rc == 0, plain(raw)
    assert_cursor_restored(raw)
    lines = screen_lines(raw)
    i = lines.index("AFTER")  # on a line of its own: the status line ended with a newline
    assert lines[i - 1].startswith("tracking ") and "fps" in lines[i - 1], lines


def test_terminal_restored_after_ctrl_c():
    code = r'''
line = StatusLine()
try:
    with line:
        st = drive(line, n=10)
        while True:  # until ^C, as a session runs until Ctrl-C
            drive(line, n=10, sleep=0.01, stats=st)
except KeyboardInterrupt:
    print("INTERRUPTED", flush=True)
'''
    typed = []

    def ctrl_c(out: bytes):
        if not typed and b"tracking" in out:
            typed.append(True)
            return b"\x03"  # ^C on the terminal: SIGINT to the child
        return None

    rc, raw = run_on_pty(code, on_output=ctrl_c)
    assert typed, "the line never showed"
    assert rc == 0, plain(raw)
    assert_cursor_restored(raw)
    lines = screen_lines(raw)
    i = next(k for k, ln in enumerate(lines) if "INTERRUPTED" in ln)
    assert "fps" not in lines[i], lines  # not glued to the status line
    assert "tracking" in lines[i - 1] and "fps" in lines[i - 1], lines


def test_quiet_draws_nothing_on_a_terminal():
    code = r'''
line = StatusLine(quiet=True)
with line:
    drive(line, n=100, sleep=0.001)
result(enabled=line.enabled, redraws=line.redraws, text=line.text())
'''
    rc, raw = run_on_pty(code)
    assert rc == 0, plain(raw)
    assert raw.startswith(b"RESULT "), raw[:500]  # not a byte before the child's own output
    assert b"\x1b" not in raw
    res = result_of(raw)
    assert res == {"enabled": False, "redraws": 0, "text": EXPECTED}


def test_log_records_print_above_the_line():
    code = r'''
logging.basicConfig(level=logging.INFO, stream=sys.stderr, format="%(levelname)s %(name)s: %(message)s")
handler = logging.root.handlers[0]
line = StatusLine()
with line:
    st = drive(line, n=50, sleep=0.002)
    logging.getLogger("child").warning("camera hiccup")
    drive(line, n=100, sleep=0.002)
result(restored=handler.stream is sys.stderr)
'''
    rc, raw = run_on_pty(code)
    assert rc == 0, plain(raw)
    lines = [ln for ln in screen_lines(raw) if ln]
    assert lines == ["WARNING child: camera hiccup", EXPECTED, lines[2]], lines
    assert result_of(raw) == {"restored": True}


# ----------------------------------------------------------------------------- not a terminal
def test_nothing_drawn_on_a_pipe_and_text_still_gives_the_line():
    code = r'''
line = StatusLine()
with line:
    drive(line, n=100)
print(json.dumps({"enabled": line.enabled, "redraws": line.redraws, "text": line.text()}))
'''
    p = subprocess.run([sys.executable, "-c", PRELUDE + code], capture_output=True, cwd=ROOT, env=_env(),
                       timeout=30)
    assert p.returncode == 0, p.stderr
    assert p.stderr == b""  # the status line's stream: not a byte
    assert json.loads(p.stdout) == {"enabled": False, "redraws": 0, "text": EXPECTED}
    assert p.stdout.count(b"\n") == 1


def test_disabled_line_writes_nothing_to_its_stream():
    import io

    buf = io.StringIO()
    for line in (StatusLine(stream=buf), StatusLine(quiet=True, stream=buf)):
        assert not line.enabled
        with line:
            line.update(NS(status="lost"), None, None)
            line.set_label("latency")
        assert "lost" in line.text()
    assert buf.getvalue() == ""


# ----------------------------------------------------------------------------- the figures
class _Stats:
    def __init__(self):
        self.frames, self.t_first, self.t_last, self.skipped = 0, None, None, 0

    def fps(self):
        return 0.0 if self.frames < 2 else (self.frames - 1) / (self.t_last - self.t_first)


def _robot(lat, seq, state="ok", reason=""):
    return NS(state=state, reason=reason, last_latency_ms=lat, last_seq=seq, sender="pipeline", t_ns=seq)


def test_the_line_before_and_after_frames():
    line = StatusLine(quiet=True)
    assert line.text() == "starting     - fps  e2e p50 - / p99 - ms  robot -  skipped 0  dropped 0"
    st = _Stats()
    st.frames, st.t_first, st.t_last, st.skipped = 1, 0.0, 0.0, 4
    line.update(NS(status="lost"), st, _robot(12.5, 7, state="fault", reason="timeout"))
    assert line.text() == ("lost       0.0 fps  e2e p50 12.5 / p99 12.5 ms  robot fault (timeout) 12.5 ms  "
                           "skipped 4  dropped 0")  # skipped: the stats' own count by default
    line.set_label("latency")
    line.update(NS(status="tracking"), None, None, skipped=5, dropped=3)
    assert line.text().startswith("latency  tracking ")
    assert line.text().endswith("robot fault (timeout) 12.5 ms  skipped 5  dropped 3")


def test_each_command_latency_counted_once():
    """A robot status repeats its last command's latency until the next command (50 Hz status,
    30 Hz commands): one sample per command, not per frame."""
    line = StatusLine(quiet=True)
    for seq in range(1, 11):
        line.update(None, None, _robot(2.0, seq))
    for _ in range(30):  # the same command (seq 11) seen on 30 frames
        line.update(None, None, _robot(50.0, 11))
    assert line.e2e.n == 11
    assert line.e2e_ms() == pytest.approx((2.0, 45.2), rel=0.005)  # without: p50 50 ms
    line.update(None, None, _robot(0.0, 12, state="idle"))  # no latency (yet): not a sample
    assert line.e2e.n == 11


def test_fps_is_the_recent_rate():
    line = StatusLine(quiet=True)
    st = _Stats()
    t = 0.0
    for rate, seconds in ((31.2, 2.0), (15.0, 2.0)):
        for _ in range(int(rate * seconds)):
            st.frames += 1
            st.t_first = 0.0 if st.t_first is None else st.t_first
            st.t_last = t
            line.update(NS(status="tracking"), st, None)
            t += 1 / rate
    assert st.fps() > 20  # the run's average
    assert line.fps() == pytest.approx(15.0, abs=0.3)  # what the camera does now
    assert " 15.0 fps " in line.text()
    st2 = _Stats()  # a new run (the next mode of `teleop latency --compare`): its own rate
    for k in range(10):
        st2.frames, st2.t_first, st2.t_last = k + 1, 0.0, k / 60.0
        line.update(None, st2, None)
    assert line.fps() == pytest.approx(60.0, rel=0.01)


def test_fps_without_stats_counts_updates():
    line = StatusLine(quiet=True)
    for _ in range(6):
        line.update()
        time.sleep(0.02)
    assert 2 < line.fps() < 60  # at most 50/s on this process' clock (sleeps may run long)
    assert line.text().split()[:2] == ["-", f"{line.fps():.1f}"]  # no tracker status given: not "starting"


def test_streaming_quantiles_match_the_summary(rng):
    """Within 0.6 % of the figures tracker.stats.summary (numpy.percentile) gives the closing summary."""
    q = StreamingQuantiles()
    bins = len(q.counts)
    x = rng.lognormal(mean=math.log(4.0), sigma=0.6, size=20000)
    x[::500] = 80.0  # a tail
    for v in x:
        q.add(float(v))
    assert len(q.counts) == bins and q.n == len(x)  # constant memory
    for p, got in zip((0.5, 0.9, 0.99, 0.999), q.quantiles(0.5, 0.9, 0.99, 0.999)):
        want = np.percentile(x, p * 100)
        assert got == pytest.approx(want, rel=0.006), (p, got, want)
    assert q.quantiles(0.0, 1.0) == [x.min(), x.max()]
    small = [3.0, 4.0, 10.0, 200.0]  # few samples: interpolated as numpy does, not the max
    q.reset()
    for v in small:
        q.add(v)
    assert q.quantiles(0.5, 0.99) == pytest.approx([np.percentile(small, 50), np.percentile(small, 99)], rel=0.006)


def test_streaming_quantiles_edges():
    q = StreamingQuantiles()
    assert q.quantiles(0.5, 0.99) == [None, None]
    q.add(3.7)
    assert q.quantiles(0.5, 0.99) == [3.7, 3.7]  # one value reads exact
    for v in (float("nan"), 0.0, -1.0, float("inf")):
        q.add(v)
    assert q.n == 1
    q.add(1e-4)  # below the histogram's range, and above it
    q.add(1e7)
    assert q.quantiles(0.0, 1.0) == [1e-4, 1e7]
    q.reset()
    assert q.n == 0 and q.quantiles(0.5) == [None]


def test_update_is_cheap_every_frame():
    """30 000 frames' updates (over 16 minutes at 30 Hz) in well under a second: nothing grows or
    is sorted per frame."""
    line = StatusLine(quiet=True)
    st = _Stats()
    hs = NS(status="tracking")
    robots = [_robot(3.0 + (k % 97) / 10, k + 1) for k in range(30000)]
    t0 = time.perf_counter()
    for k, r in enumerate(robots):
        st.frames, st.t_first, st.t_last = k + 1, 0.0, k / 30.0
        line.update(hs, st, r)
    dt = time.perf_counter() - t0
    assert line.e2e.n == 30000
    assert dt < 1.0, f"{dt / 30000 * 1e6:.1f} µs per update"
    assert len(line._fps_marks) <= 12
