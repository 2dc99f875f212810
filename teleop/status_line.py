"""The live status line of ``teleop run``, ``teleop demo`` and ``teleop latency``: one line on the
terminal, redrawn in place, for the person at the camera::

    tracking  31.2 fps  e2e p50 3.7 / p99 9.8 ms  robot ok 3.6 ms  skipped 0  dropped 0

``StatusLine.update`` is called after every frame (30 Hz and more) and costs a few microseconds:
the figures are kept on every call, the line is redrawn at most ``max_hz`` times a second (from the
caller's thread: no refresh thread competes with the pipeline for the GIL). The end-to-end latency
is the robot's ``last_latency_ms`` (source frame → command received, per command), each command
counted once, its p50/p99 over the whole run so far (interpolated as ``numpy.percentile`` and the
closing summary read them) from a log-spaced histogram (1 % wide bins: constant time per sample, no
sorting). Those samples are the robot statuses this process sees, the latest one per frame: a
command whose status was overtaken before a frame looked is missed (in a 6 s demo, 10 of 184, the
slow first command among them), so over a short run the closing summary's p99, from the bridge's
complete record, may be higher. The frame rate is the recent one (about the last second of the
pipeline's own clock), not the run's average.

Off (``enabled`` false, nothing is ever written) with ``quiet`` or when the stream is not a
terminal (a pipe, a file, ``TERM=dumb``); ``text()`` gives the line as plain text either way. Used
as a context manager it restores the terminal on the way out, an exception or Ctrl-C included: the
last figures stay on screen, the cursor is shown again and the output continues on a new line.
While the line is up, log records from handlers that write to the same terminal are printed above
it (not through it), and their streams are put back on exit.
"""
from __future__ import annotations

import logging
import math
import os
import sys
import time
from collections import deque
from typing import IO, Any

log = logging.getLogger(__name__)

_TRACKING_STYLES = {"tracking": "green", "lost": "red"}
_ROBOT_STYLES = {"ok": "green", "stale": "yellow", "fault": "bold red", "idle": "dim"}


class StreamingQuantiles:
    """Quantiles of a stream of positive values (milliseconds) in constant memory and constant time
    per value: a histogram of log-spaced bins ``rel`` wide (relative), from ``lo`` to ``hi``; values
    outside fall into an underflow/overflow bin. A quantile is read as its bin's geometric middle,
    clamped to the smallest and largest value seen (so one value, or all equal ones, read exact):
    within ``rel / 2`` of the exact figure."""

    def __init__(self, lo: float = 0.01, hi: float = 1e5, rel: float = 0.01) -> None:
        if not (0 < lo < hi) or rel <= 0:
            raise ValueError(f"need 0 < lo < hi and rel > 0, got lo={lo}, hi={hi}, rel={rel}")
        self.lo = lo
        self.rel = rel
        self._log_step = math.log1p(rel)
        self._bins = int(math.ceil(math.log(hi / lo) / self._log_step))
        self.counts = [0] * (self._bins + 2)  # [0]: below lo, [-1]: at or above hi
        self.n = 0
        self.min = math.inf
        self.max = -math.inf

    def add(self, x: float) -> None:
        if not x > 0 or x == math.inf:  # NaN, zero, negative, inf: not a latency
            return
        if x < self.lo:
            i = 0
        else:
            i = min(int(math.log(x / self.lo) / self._log_step) + 1, self._bins + 1)
        self.counts[i] += 1
        self.n += 1
        if x < self.min:
            self.min = x
        if x > self.max:
            self.max = x

    def _value(self, i: int) -> float:
        if i == 0:
            return self.min
        if i == self._bins + 1:
            return self.max
        v = self.lo * math.exp((i - 0.5) * self._log_step)
        return min(max(v, self.min), self.max)

    def quantiles(self, *qs: float) -> list[float | None]:
        """The quantiles ``qs`` (0..1) as ``numpy.percentile`` reads them (linear between the two
        nearest ranks, as the session's closing summary does), one pass over the bins; None each
        while no value came."""
        if self.n == 0:
            return [None] * len(qs)
        pos = []
        for q in qs:
            h = min(max(q, 0.0), 1.0) * (self.n - 1)
            k = int(math.floor(h))
            pos.append((k, min(k + 1, self.n - 1), h - k))
        wanted = sorted({r for k, k1, _ in pos for r in (k, k1)})
        at: dict = {}
        j = 0
        seen = 0  # values in the bins before this one
        for i, c in enumerate(self.counts):
            if not c:
                continue
            seen += c
            while j < len(wanted) and wanted[j] < seen:
                at[wanted[j]] = self._value(i)
                j += 1
            if j == len(wanted):
                break
        return [at[k] + f * (at[k1] - at[k]) for k, k1, f in pos]

    def reset(self) -> None:
        self.counts = [0] * len(self.counts)
        self.n = 0
        self.min = math.inf
        self.max = -math.inf


def _same_terminal(a: Any, b: Any) -> bool:
    try:
        return os.path.samestat(os.fstat(a.fileno()), os.fstat(b.fileno()))
    except (AttributeError, OSError, ValueError):
        return False


class StatusLine:
    """A live one-line status on a terminal (``stream``, default ``sys.stderr``).

    ``quiet``: off. ``label``: a word in front of the line (e.g. ``latency``; ``set_label`` changes
    it). ``max_hz``: redraws per second at most. ``fps_window_s``: the span of the frame rate shown.
    ``capture_logging``: while the line is up, logging handlers writing to the same terminal print
    above it."""

    def __init__(self, quiet: bool = False, stream: IO[str] | None = None, label: str = "",
                 max_hz: float = 10.0, fps_window_s: float = 1.0, capture_logging: bool = True) -> None:
        if max_hz <= 0:
            raise ValueError(f"max_hz must be > 0, got {max_hz}")
        self.stream = stream if stream is not None else sys.stderr
        self.label = label
        self.period = 1.0 / max_hz
        self.fps_window_s = fps_window_s
        self.capture_logging = capture_logging
        self.enabled = not quiet and _isatty(self.stream) and os.environ.get("TERM", "") != "dumb"
        self.redraws = 0  # lines drawn so far (tests, diagnostics)
        self.e2e = StreamingQuantiles()
        self.frames = 0  # update() calls
        self._status = "starting"  # before the first frame
        self._robot = None
        self._robot_key = None
        self._skipped = 0
        self._dropped = 0
        self._stats = None
        self._fps_marks: deque = deque()  # (t, frames) every tenth of the window, on the stats' clock
        self._fps = None
        self._t_drawn = -math.inf
        self._live = None
        self._console = None
        self._swapped: list = []  # (handler, its own stream) while logging is captured

    # ------------------------------------------------------------------ figures
    def update(self, hand_state=None, stats=None, robot_status=None, skipped: int | None = None,
               dropped: int | None = None) -> None:
        """One frame's figures (each argument optional: without ``stats`` the frames are counted
        here, on this process' clock). ``skipped``/``dropped``: totals so far; by default the
        stats' ``skipped``/``dropped`` fields where it has them. Redraws when ``max_hz`` allows."""
        self.frames += 1
        if hand_state is not None:
            self._status = str(getattr(hand_state, "status", "-") or "-")
        elif self.frames == 1:
            self._status = "-"  # frames come, but not the tracker's status
        if robot_status is not None:
            self._robot = robot_status
            key = _command_key(robot_status)
            if key != self._robot_key:
                self._robot_key = key
                self.e2e.add(float(getattr(robot_status, "last_latency_ms", 0.0) or 0.0))
        self._skipped = int(skipped if skipped is not None else getattr(stats, "skipped", 0) or 0)
        self._dropped = int(dropped if dropped is not None else getattr(stats, "dropped", 0) or 0)
        self._mark_fps(stats)
        if self._live is not None:
            now = time.monotonic()
            if now - self._t_drawn >= self.period:
                self._draw(now)

    def _mark_fps(self, stats) -> None:
        if stats is not None and stats is not self._stats:
            self._stats = stats  # a new run (e.g. the next mode of `teleop latency --compare`)
            self._fps_marks.clear()
        if stats is not None:
            t, n = getattr(stats, "t_last", None), int(getattr(stats, "frames", 0))
        else:
            t, n = time.monotonic(), self.frames
        if t is None:
            return
        marks = self._fps_marks
        if marks and n < marks[-1][1]:
            marks.clear()  # the count went back: a new run
        if not marks or t - marks[-1][0] >= self.fps_window_s / 10:
            marks.append((t, n))
            while len(marks) > 2 and t - marks[1][0] >= self.fps_window_s:
                marks.popleft()
        t0, n0 = marks[0]
        if t > t0 and n > n0:
            self._fps = (n - n0) / (t - t0)
        elif stats is not None and hasattr(stats, "fps"):
            self._fps = float(stats.fps())

    def fps(self) -> float | None:
        """The recent frame rate (None before two frames)."""
        return self._fps

    def e2e_ms(self) -> tuple[float | None, float | None]:
        """The end-to-end latency's (p50, p99) so far, ms."""
        p50, p99 = self.e2e.quantiles(0.50, 0.99)
        return p50, p99

    def reset_latency(self) -> None:
        """Start the latency figures over (e.g. for the next mode of a comparison)."""
        self.e2e.reset()
        self._robot_key = None

    def set_label(self, label: str) -> None:
        """The word in front of the line (a phase: ``machine check (2 s)``, ``latency``), drawn now."""
        self.label = label
        if self._live is not None:
            self._draw(time.monotonic())

    # ------------------------------------------------------------------ the line
    def _rich_text(self):
        from rich.text import Text

        fps = f"{self._fps:4.1f}" if self._fps is not None else "   -"
        p50, p99 = self.e2e_ms()
        robot = self._robot
        t = Text(no_wrap=True, overflow="ellipsis", end="")
        if self.label:
            t.append(self.label, "bold")
            t.append("  ")
        t.append(f"{self._status:8s}", _TRACKING_STYLES.get(self._status, "yellow"))
        t.append(f"  {fps} fps  e2e p50 {_ms(p50)} / p99 {_ms(p99)} ms  robot ")
        if robot is None:
            t.append("-")
        else:
            state = str(getattr(robot, "state", "") or "?")
            t.append(state, _ROBOT_STYLES.get(state, "yellow"))
            reason = str(getattr(robot, "reason", "") or "")
            if reason and state != "ok":
                t.append(f" ({reason})", _ROBOT_STYLES.get(state, "yellow"))
            lat = float(getattr(robot, "last_latency_ms", 0.0) or 0.0)
            t.append(f" {_ms(lat if lat > 0 else None)} ms")
        t.append(f"  skipped {self._skipped}", "yellow" if self._skipped else "")
        t.append(f"  dropped {self._dropped}", "yellow" if self._dropped else "")
        return t

    def text(self) -> str:
        """The line as plain text (whether or not it is drawn)."""
        return self._rich_text().plain

    def _draw(self, now: float) -> None:
        self._t_drawn = now
        try:
            self._live.update(self._rich_text(), refresh=True)
            self.redraws += 1
        except OSError as e:  # the terminal went away: the session goes on without its line
            log.debug("status line off: %s", e)
            self._stop_live()
            self.enabled = False

    # ------------------------------------------------------------------ life cycle
    def start(self) -> "StatusLine":
        """Put the line up (a no-op when not ``enabled`` or already up)."""
        if not self.enabled or self._live is not None:
            return self
        from rich.console import Console
        from rich.live import Live

        self._console = Console(file=self.stream, force_terminal=True, highlight=False, soft_wrap=False)
        to_stderr = self.stream is sys.stderr
        self._live = Live(console=self._console, auto_refresh=False, transient=False,
                          redirect_stderr=to_stderr,
                          redirect_stdout=to_stderr and _same_terminal(sys.stdout, self.stream))
        self._live.start()
        if self.capture_logging:
            self._capture_logging()
        self._draw(time.monotonic())
        return self

    def stop(self) -> None:
        """Take the line down: its last figures stay, the cursor is shown, output goes on on a new line."""
        if self._live is None:
            return
        try:
            try:
                self._live.update(self._rich_text(), refresh=False)  # the latest figures, not the last drawn
            finally:
                self._stop_live()
        finally:
            self._release_logging()

    def _stop_live(self) -> None:
        live, self._live = self._live, None
        if live is None:
            return
        try:
            live.stop()
        except BaseException:
            try:  # whatever broke the last redraw, the cursor comes back
                self.stream.write("\x1b[?25h\n")
                self.stream.flush()
            except (OSError, ValueError):
                pass
            raise

    def _capture_logging(self) -> None:
        from rich.file_proxy import FileProxy

        handlers = list(logging.root.handlers)
        for lg in list(logging.Logger.manager.loggerDict.values()):
            handlers += getattr(lg, "handlers", [])
        seen = set()
        for h in handlers:
            if id(h) in seen or type(h) is not logging.StreamHandler:  # not FileHandler & co.
                continue
            seen.add(id(h))
            stream = h.stream
            if isinstance(stream, FileProxy) or not _same_terminal(stream, self.stream):
                continue
            h.acquire()
            try:
                h.flush()
                h.stream = FileProxy(self._console, stream)
            finally:
                h.release()
            self._swapped.append((h, stream))

    def _release_logging(self) -> None:
        swapped, self._swapped = self._swapped, []
        for h, stream in swapped:
            h.acquire()
            try:
                try:
                    h.stream.flush()
                except (OSError, ValueError):
                    pass
                h.stream = stream
            finally:
                h.release()

    def __enter__(self) -> "StatusLine":
        return self.start()

    def __exit__(self, exc_type, exc, tb) -> None:
        self.stop()


def _isatty(stream) -> bool:
    try:
        return bool(stream.isatty())
    except (AttributeError, OSError, ValueError):
        return False


def _command_key(robot_status):
    """Which command a robot status' ``last_latency_ms`` belongs to (a status repeats it until the
    next command: each command's latency is counted once)."""
    seq = getattr(robot_status, "last_seq", 0)
    if seq:
        return ("seq", getattr(robot_status, "sender", ""), seq)
    t_ns = getattr(robot_status, "t_ns", 0)
    return ("t", t_ns) if t_ns else ("id", id(robot_status))


def _ms(v: float | None) -> str:
    return "-" if v is None else f"{v:.1f}"
