"""Real-time help for the per-frame loops: a PM QoS CPU latency request that keeps the CPUs awake
(``request_cpu_latency``), the garbage collector kept out of the frames (``FrameGc``), and hiccup
meters that measure how often the machine itself stops (``machine_stalls``, ``StallWatcher``).

Between frames the pipeline sleeps for most of each 33 ms period, and an idle CPU goes into an
idle state (on a VM: the vCPU halts and the host takes it away). Waking from it, the next frame's
work runs on cold caches and a vCPU the host has to schedule back: measured here, a paced tracker
step takes 5.7 ms against 3.0 ms back to back. Linux's PM QoS interface, ``/dev/cpu_dma_latency``,
takes the longest wake-up latency (µs) the system may have; 0 keeps idle CPUs polling instead of
halting. It is what real-time tools (cyclictest, tuned's latency-performance profile) do, it is
system-wide, and it lasts exactly as long as the file stays open: the kernel drops the request
when the process ends, even on SIGKILL. The price is power: idle CPUs spin.
"""
from __future__ import annotations

import gc
import logging
import os
import struct
import time
from dataclasses import dataclass, field

log = logging.getLogger(__name__)

PM_QOS_DEVICE = "/dev/cpu_dma_latency"


@dataclass
class CpuLatencyRequest:
    """A PM QoS request: ``held`` says whether the kernel took it (it stays True after
    ``release()``, for the summary); False with a ``reason`` when the device is missing or not
    writable, and the pipeline then runs as before."""

    requested_us: int | None
    held: bool = False
    reason: str = ""
    _fd: int | None = None

    def to_json(self) -> dict:
        return {"requested_us": self.requested_us, "held": self.held, **({"reason": self.reason} if self.reason else {})}

    def release(self) -> None:
        if self._fd is not None:
            os.close(self._fd)
            self._fd = None

    def __enter__(self) -> "CpuLatencyRequest":
        return self

    def __exit__(self, *exc) -> None:
        self.release()


def request_cpu_latency(max_us: int | None = 0, device: str = PM_QOS_DEVICE) -> CpuLatencyRequest:
    """Ask for CPU wake-up latency of at most ``max_us`` µs until ``release()`` (or the end of a
    ``with`` block, or of the process). ``None`` asks nothing. Never raises for a machine that
    cannot grant it: the request comes back with ``held`` False and a reason, logged once."""
    if max_us is None:
        return CpuLatencyRequest(None, reason="not requested")
    if max_us < 0:
        raise ValueError(f"CPU latency must be >= 0 µs, got {max_us}")
    try:
        fd = os.open(device, os.O_WRONLY)
    except OSError as e:
        reason = f"{device}: {e.strerror}"
        log.warning("CPU latency request not held (%s): idle CPUs may add milliseconds to each frame", reason)
        return CpuLatencyRequest(max_us, reason=reason)
    try:
        os.write(fd, struct.pack("=i", int(max_us)))  # the kernel's binary form: one native s32
    except OSError as e:
        os.close(fd)
        reason = f"{device}: {e.strerror}"
        log.warning("CPU latency request not held (%s)", reason)
        return CpuLatencyRequest(max_us, reason=reason)
    log.info("holding a CPU wake-up latency of at most %d µs (%s) while the pipeline runs", max_us, device)
    return CpuLatencyRequest(max_us, held=True, _fd=fd)


def _clock_gaps(min_gap_s: float, keep_going) -> list[tuple[float, int, float]]:
    """Read the clock in a tight loop while ``keep_going(elapsed_s)``; every gap between two
    readings longer than ``min_gap_s`` as (start, s since the loop began; start, wall-clock ns;
    length, ms). Both hiccup meters run this loop."""
    gaps = []
    t0 = last = time.perf_counter()
    while keep_going(last - t0):
        now = time.perf_counter()
        if now - last > min_gap_s:
            gaps.append((last - t0, time.time_ns() - int((now - last) * 1e9), (now - last) * 1000))
        last = now
    return gaps


def machine_stalls(seconds: float, period_ms: float = 1000 / 30, min_gap_ms: float = 0.5) -> dict:
    """A hiccup meter: one thread that only reads the clock for ``seconds``. Every gap between two
    readings longer than ``min_gap_ms`` is time the thread did not run, because the scheduler or,
    on a VM, the host took the CPU away. Reports how many frame periods (``period_ms``, 30 Hz by
    default) hold a gap longer than 5, 10 and 15 ms, the total stalled time and the largest gaps.
    A frame whose work overlaps a gap longer than 15 ms cannot reach the robot within 15 ms, so the
    share of such periods is the floor this machine sets under a latency test's p99."""
    if not seconds > 0:
        raise ValueError(f"the stall check needs a duration > 0 s, got {seconds}")
    gaps = [(t, ms) for t, _, ms in _clock_gaps(min_gap_ms / 1000, lambda elapsed: elapsed < seconds)]
    periods = max(round(seconds * 1000 / period_ms), 1)
    out = {"seconds": seconds, "periods": periods, "stalled_ms_total": round(sum(g for _, g in gaps), 1)}
    for thr in (5, 10, 15):
        hit = {min(int(t * 1000 / period_ms), periods - 1) for t, g in gaps if g > thr}
        out[f"periods_with_gap_over_{thr}ms"] = round(len(hit) / periods, 4)
    out["largest_gaps_ms"] = sorted(round(g, 1) for _, g in gaps)[-5:]
    return out


@dataclass
class FrameGc:
    """Python's garbage collector kept out of the frames. Automatic collection runs whenever
    allocations pass a threshold, so in the middle of a frame: measured in the pipeline, a full
    (generation 2) collection took up to 69 ms, and gen 0/1 ones up to 2.5/3.4 ms. Instead:
    ``start()`` collects once, freezes everything alive after set-up (the modules, the model, the
    sessions: a full collection no longer walks them) and switches automatic collection off;
    ``between_frames()``, called where the loop has time to spare, collects the young generation
    each time, generation 1 every ``gen1_every`` calls and generation 2 (the objects since the
    freeze) every ``gen2_every``; ``stop()`` restores the collector as it was. ``summary()``
    gives how many collections of each generation ran and the longest."""

    gen1_every: int = 10
    gen2_every: int = 300
    calls: int = 0
    # per generation: collections run and the longest (bounded state: the bridge runs for hours)
    n: dict = field(default_factory=lambda: {0: 0, 1: 0, 2: 0})
    max_ms: dict = field(default_factory=lambda: {0: None, 1: None, 2: None})
    _was_enabled: bool = True

    def start(self) -> "FrameGc":
        self._was_enabled = gc.isenabled()
        gc.collect()
        gc.freeze()
        gc.disable()
        return self

    def between_frames(self) -> None:
        self.calls += 1
        gen = 2 if self.calls % self.gen2_every == 0 else 1 if self.calls % self.gen1_every == 0 else 0
        t = time.perf_counter()
        gc.collect(gen)
        ms = (time.perf_counter() - t) * 1000
        self.n[gen] += 1
        self.max_ms[gen] = ms if self.max_ms[gen] is None else max(self.max_ms[gen], ms)

    def stop(self) -> None:
        gc.unfreeze()
        if self._was_enabled:
            gc.enable()

    def summary(self) -> dict:
        """{generation: {"n", "max_ms"}} of the collections run between frames."""
        return {g: {"n": self.n[g], "max_ms": None if self.max_ms[g] is None else round(self.max_ms[g], 3)}
                for g in self.n}

    def __enter__(self) -> "FrameGc":
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()


class StallWatcher:
    """A hiccup meter beside a running pipeline: a child process at the idle scheduling class
    (SCHED_IDLE: any other thread takes its CPU at once) that reads the clock and logs every gap
    longer than ``min_gap_ms``, with its wall-clock start. The pipeline's own work preempts it for
    a few ms at a time; a gap far longer than that is the whole machine stopped (on a VM: the
    host took the vCPUs away, measured to stop both at once). ``overlapping(t0_ns, t1_ns)`` says
    whether an interval, e.g. a frame's way from camera to robot, met such a gap."""

    def __init__(self, min_gap_ms: float = 10.0) -> None:
        import subprocess
        import sys

        self.min_gap_ms = min_gap_ms
        code = f"from teleop.realtime import _watch_stalls; _watch_stalls({min_gap_ms / 1000!r})"
        self.proc = subprocess.Popen([sys.executable, "-c", code], stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                                     text=True)
        if self.proc.stdout.readline().strip() != "ready":
            raise RuntimeError("the stall watcher did not start")
        self.gaps: list[tuple[int, float]] = []

    def stop(self) -> list[tuple[int, float]]:
        """Stop watching; the gaps seen, as (start in wall-clock ns, length in ms)."""
        import json

        out, _ = self.proc.communicate("stop\n", timeout=10)
        self.gaps = [(int(t), float(ms)) for t, ms in json.loads(out.strip().splitlines()[-1])]
        return self.gaps

    def overlapping(self, t0_ns: int, t1_ns: int) -> bool:
        """Whether the interval [t0_ns, t1_ns] (wall clock) met one of the gaps seen."""
        return any(t < t1_ns and t + ms * 1e6 > t0_ns for t, ms in self.gaps)


def _watch_stalls(min_gap_s: float) -> None:
    """The stall watcher's child process: at SCHED_IDLE, the clock loop until a line arrives on
    stdin; then the gaps as JSON [[wall-clock start ns, ms], ...] on stdout."""
    import json
    import select
    import sys

    os.sched_setscheduler(0, os.SCHED_IDLE, os.sched_param(0))
    print("ready", flush=True)
    polls = [0]

    def keep_going(_elapsed: float) -> bool:
        polls[0] += 1  # look at stdin only now and then: a select costs more than a clock read
        return polls[0] % 2000 != 0 or not select.select([sys.stdin], [], [], 0)[0]

    gaps = _clock_gaps(min_gap_s, keep_going)
    print(json.dumps([(wall, round(ms, 3)) for _, wall, ms in gaps]), flush=True)
