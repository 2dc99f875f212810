"""The CPU latency request (PM QoS): held while asked, released after, refused without a crash."""
import os
import struct

import pytest

from teleop.cli import main
from teleop.realtime import PM_QOS_DEVICE, request_cpu_latency


def test_the_request_writes_one_s32_and_keeps_the_file_open(tmp_path):
    dev = tmp_path / "cpu_dma_latency"
    dev.write_bytes(b"")
    with request_cpu_latency(17, device=str(dev)) as req:
        assert req.held and req._fd is not None
        os.fstat(req._fd)  # open while held
        assert struct.unpack("=i", dev.read_bytes()) == (17,)
    assert req._fd is None and req.to_json() == {"requested_us": 17, "held": True}


def test_a_machine_without_pm_qos_gets_a_reason_not_an_error(tmp_path, caplog):
    req = request_cpu_latency(0, device=str(tmp_path / "missing"))
    assert not req.held and "missing" in req.reason and "No such file" in req.reason
    assert "not held" in caplog.text
    req.release()  # nothing to release: no error
    assert request_cpu_latency(None).to_json() == {"requested_us": None, "held": False, "reason": "not requested"}
    with pytest.raises(ValueError):
        request_cpu_latency(-1)


def _current_latency() -> int:
    with open(PM_QOS_DEVICE, "rb") as f:
        return struct.unpack("=i", f.read(4))[0]


@pytest.mark.skipif(not os.access(PM_QOS_DEVICE, os.R_OK | os.W_OK), reason="no writable /dev/cpu_dma_latency")
def test_the_kernel_takes_the_request_and_drops_it_on_release():
    before = _current_latency()
    if before <= 3:
        pytest.skip(f"another process holds a CPU latency of {before} µs")
    with request_cpu_latency(3) as req:
        assert req.held
        assert _current_latency() == 3  # the kernel's aggregate: the least request held
    assert _current_latency() == before


def test_cli_rejects_a_negative_latency(caplog):
    assert main(["demo", "--seconds", "1", "--cpu-latency-us", "-5"]) == 2
    assert "--cpu-latency-us must be >= 0" in caplog.text


def test_a_negative_stall_check_is_an_error_not_a_skip(tmp_path, caplog):
    from teleop.realtime import machine_stalls
    from teleop.recorder import Recorder

    rec = tmp_path / "empty.mcap"
    Recorder(rec).close()  # a valid recording: the check on the option comes before any replay
    assert main(["latency", str(rec), "--stall-check", "-1"]) == 2
    assert "--stall-check must be >= 0 s" in caplog.text
    with pytest.raises(ValueError):
        machine_stalls(0)


def test_a_paced_pipeline_lets_the_command_go_before_the_frames_other_work(monkeypatch):
    """Zenoh's threads need the GIL for a moment after a put: the paced loop sleeps (releasing it)
    between sending and the deferred checks; as fast as possible, it does not."""
    from types import SimpleNamespace

    from teleop import pipeline
    from tracker.sources.pacing import Pacer

    calls = []
    Tracker, Retargeter, Sender = _fake_pipeline_parts(calls)
    real_sleep = pipeline.time.sleep
    monkeypatch.setattr(pipeline.time, "sleep", lambda s: (calls.append(("sleep", s)), real_sleep(s)))
    frames = [SimpleNamespace(groundtruth=None) for _ in range(3)]
    pipeline.run_pipeline(frames, Tracker(), Retargeter(), Sender(), Pacer(1000.0))
    sends = [i for i, c in enumerate(calls) if c == "send"]
    assert len(sends) == 3
    for i in sends:
        assert calls[i + 1] == ("sleep", pipeline.HANDOFF_PAUSE_S) and calls[i + 2] == "idle"
    calls.clear()
    pipeline.run_pipeline(frames, Tracker(), Retargeter(), Sender(), None)
    assert calls == ["send", "idle"] * 3


def test_the_hiccup_meter_sees_a_stopped_process():
    """SIGSTOP a process that runs the meter for 60 ms: it must report a gap of about that length,
    in the frame period where it happened."""
    import json
    import signal
    import subprocess
    import sys
    import time

    code = ("import json; from teleop.realtime import machine_stalls\n"
            "print('go', flush=True); print(json.dumps(machine_stalls(1.0)))\n")
    p = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True)
    assert p.stdout.readline().strip() == "go"
    time.sleep(0.3)
    os.kill(p.pid, signal.SIGSTOP)
    time.sleep(0.06)
    os.kill(p.pid, signal.SIGCONT)
    out = json.loads(p.communicate(timeout=10)[0].strip().splitlines()[-1])
    assert out["periods"] == 30
    assert max(out["largest_gaps_ms"]) >= 55
    assert out["periods_with_gap_over_15ms"] >= round(1 / 30, 4)  # the period (or two) it fell in
    assert out["stalled_ms_total"] >= 55


def test_frame_gc_collects_between_frames_only():
    import gc
    import weakref

    from teleop.realtime import FrameGc

    assert gc.isenabled()
    with FrameGc(gen1_every=2, gen2_every=4) as fg:
        assert not gc.isenabled() and gc.get_freeze_count() > 0  # set-up objects frozen, no automatic runs

        class Node:
            pass

        freed = []
        a, b = Node(), Node()
        a.other, b.other = b, a  # a reference cycle: only the collector frees it
        weakref.finalize(a, freed.append, "a")
        del a, b
        for _ in range(2000):  # allocations that would have triggered automatic collections
            [object() for _ in range(10)]
        assert not freed
        fg.between_frames()
        assert freed == ["a"]
        for _ in range(7):
            fg.between_frames()
        # calls 1..8: gen 2 at 4 and 8, gen 1 at 2 and 6, gen 0 otherwise
        assert fg.summary() == {0: {"n": 4, "max_ms": fg.summary()[0]["max_ms"]},
                                1: {"n": 2, "max_ms": fg.summary()[1]["max_ms"]},
                                2: {"n": 2, "max_ms": fg.summary()[2]["max_ms"]}}
    assert gc.isenabled() and gc.get_freeze_count() == 0


def test_the_pipeline_collects_once_per_frame(monkeypatch):
    import gc
    from types import SimpleNamespace

    from teleop import pipeline

    Tracker, Retargeter, Sender = _fake_pipeline_parts([])
    st = pipeline.run_pipeline([SimpleNamespace(groundtruth=None)] * 25, Tracker(), Retargeter(), Sender(), None)
    assert sum(v["n"] for v in st.gc.values()) == 25 and st.gc[1]["n"] == 2
    assert gc.isenabled()


def _fake_pipeline_parts(calls: list):
    """A tracker, retargeter and sender that only log their calls (for the loop's order)."""
    from types import SimpleNamespace

    import numpy as np

    class Tracker:
        def step(self, fr):
            return SimpleNamespace(status="tracking", theta=np.zeros(28), alpha=None)

        def idle(self):
            calls.append("idle")

    class Retargeter:
        def step(self, theta, alpha, t):
            return SimpleNamespace(q=np.zeros(3), alpha_r=None)

    class Sender:
        seq, last_payload = 0, b""

        def send(self, *a, **k):
            calls.append("send")
            self.seq += 1

        def poll_status(self):
            return None

    return Tracker, Retargeter, Sender


def test_the_stall_watcher_marks_intervals_that_met_a_stop():
    """A stopped watcher (as the host stopping the machine) logs one gap across the stop. Other
    gaps may come at any time on a loaded machine (an idle-class process yields to everything), so
    only the stop's own gap is asserted here; which intervals meet which gaps is the next test."""
    import signal
    import time

    from teleop.realtime import StallWatcher

    w = StallWatcher(min_gap_ms=5.0)
    time.sleep(0.2)
    t0 = time.time_ns()
    os.kill(w.proc.pid, signal.SIGSTOP)
    time.sleep(0.06)
    os.kill(w.proc.pid, signal.SIGCONT)
    t1 = time.time_ns()
    time.sleep(0.1)
    gaps = w.stop()
    across = [(t, ms) for t, ms in gaps if t <= t0 + 10_000_000 and t + ms * 1e6 >= t1 - 10_000_000]
    assert across and all(ms >= 50 for _, ms in across), gaps
    assert all(ms >= 5.0 for _, ms in gaps), gaps  # only gaps over min_gap_ms are logged
    assert w.overlapping(t0 + 10_000_000, t0 + 20_000_000)  # inside the stop
    assert w.proc.returncode == 0


def test_the_stall_watcher_says_which_intervals_met_its_gaps():
    from teleop.realtime import StallWatcher

    w = StallWatcher.__new__(StallWatcher)  # the gaps as a watcher would have logged them
    w.gaps = [(1_000_000_000, 50.0), (2_000_000_000, 5.0)]
    assert w.overlapping(1_010_000_000, 1_020_000_000)  # inside
    assert w.overlapping(990_000_000, 1_001_000_000)  # across its start
    assert w.overlapping(1_049_000_000, 1_100_000_000)  # across its end
    assert w.overlapping(900_000_000, 2_100_000_000)  # around both
    assert not w.overlapping(900_000_000, 999_000_000)  # before
    assert not w.overlapping(1_051_000_000, 1_999_000_000)  # between
    assert not w.overlapping(2_006_000_000, 2_100_000_000)  # after


def test_end_to_end_runs_from_capture_with_the_queue_as_its_own_stage():
    """A sensor's frame carries its capture time on the host clock: the command carries that time
    (the robot's e2e is from capture) and the wait before the pipeline took it is the queue stage."""
    import time
    from types import SimpleNamespace

    from teleop import pipeline

    sent = []
    Tracker, Retargeter, Sender = _fake_pipeline_parts([])

    class Recording(Sender):
        def send(self, q, source_t_ns=0, **k):
            sent.append(source_t_ns)
            super().send()

    now = time.time_ns()
    frames = [SimpleNamespace(groundtruth=None, host_capture_ns=now - 20_000_000, clock="camera")]
    st = pipeline.run_pipeline(frames, Tracker(), Retargeter(), Recording(), None)
    assert sent == [now - 20_000_000] and st.capture_clock == "camera"
    assert 20.0 <= st.stage_ms["queue"][0] < 1000.0
    sent.clear()
    st = pipeline.run_pipeline([SimpleNamespace(groundtruth=None)], Tracker(), Retargeter(), Recording(), None)
    assert st.capture_clock == "release" and "queue" not in st.stage_ms and abs(sent[0] - time.time_ns()) < 1e9


def test_a_live_camera_gives_the_newest_frame_and_counts_the_skipped():
    import time
    from types import SimpleNamespace

    from tracker.sources.newest import NewestFrames

    class Camera:  # 100 frames at 200 Hz
        live = True

        def __iter__(self):
            for i in range(100):
                time.sleep(0.005)
                yield SimpleNamespace(index=i, arrival_ns=0)

    src = NewestFrames(Camera())
    got = []
    for fr in src:
        got.append(fr.index)
        time.sleep(0.03)  # a consumer six times slower than the camera
    assert got[-1] == 99 and got == sorted(got)
    assert src.skipped == 100 - len(got) and src.skipped > 50


def test_a_stalled_live_camera_does_not_hold_ctrl_c():
    """The camera sends nothing; Ctrl-C (the stop event) ends the iteration at once and closes the
    source (a Kinect's driver process is killed then)."""
    import threading
    import time
    from types import SimpleNamespace

    from tracker.sources.newest import NewestFrames

    closed = threading.Event()

    class Stalled:
        live = True

        def __iter__(self):
            yield SimpleNamespace(index=0, arrival_ns=0)
            closed.wait(30)  # a camera that stopped sending (until closed)

        def close(self):
            closed.set()

    stop = threading.Event()
    src = NewestFrames(Stalled(), stop)
    it = iter(src)
    assert next(it).index == 0
    threading.Timer(0.2, stop.set).start()
    t = time.monotonic()
    assert list(it) == []
    assert time.monotonic() - t < 5.0 and closed.is_set()  # not the camera's 30 s wait
