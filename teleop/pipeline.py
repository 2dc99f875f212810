"""The teleoperation pipeline: frames → tracker → retargeter → Zenoh, each stage timed.

The robot bridge runs as its own process (``start_bridge`` starts one on loopback for the demo);
the command carries the time the frame became available, so the bridge measures end-to-end latency.
"""
from __future__ import annotations

import logging
import signal
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path


from .bus import BusConfig, free_port
from tracker.stats import summary
from tracker.hand_state import drives_robot

from .command_sender import CommandSender
from .realtime import FrameGc

log = logging.getLogger(__name__)


class BridgeProcess:
    """A robot bridge (`teleop robot`) in a child process that exits with its parent."""

    def __init__(self, hand_config: str | Path, bus: BusConfig, timeout_ms: float = 200.0,
                 ros2_topic: str | None = None, ros2_domain: int = 0, extra_args: list[str] | None = None) -> None:
        """``ros2_topic``: the bridge mirrors what it applies as ROS 2 JointState on that topic."""
        self.endpoint = bus.listen[0] if bus.listen else f"tcp/127.0.0.1:{free_port()}"
        args = [sys.executable, "-m", "teleop.cli", "robot", "--hand", str(hand_config), "--listen", self.endpoint,
                "--session", bus.session, "--timeout-ms", str(timeout_ms), "--exit-with-parent"]
        if ros2_topic:
            args += ["--ros2-topic", ros2_topic, "--ros2-domain", str(ros2_domain)]
        args += list(extra_args or [])
        self.proc = subprocess.Popen(args, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)

    def client_bus(self, bus: BusConfig) -> BusConfig:
        return BusConfig(mode="peer", connect=[self.endpoint], prefix=bus.prefix, session=bus.session,
                         realtime_queue=bus.realtime_queue, drop_wait_us=bus.drop_wait_us)

    def alive(self) -> bool:
        return self.proc.poll() is None

    def stop(self) -> None:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.wait(timeout=5)
            except subprocess.TimeoutExpired:
                self.proc.kill()


def wait_for_robot(sender: CommandSender, bridge: "BridgeProcess | None" = None, timeout: float = 30.0,
                   stop=None) -> bool:
    """Until the robot bridge is alive and subscribed to our commands (True), or ``stop`` is set
    (False: Ctrl-C while starting); an InputError when the bridge process died or nothing answered
    within ``timeout`` s."""
    from tracker.errors import InputError

    t0 = time.monotonic()
    while not (stop is not None and stop.is_set()) and not sender.robot_ready():
        if bridge is not None and not bridge.alive():
            raise InputError(f"the robot bridge did not start: {bridge.proc.stderr.read()[-500:]}")
        if time.monotonic() - t0 > timeout:
            raise InputError(f"no robot bridge answered within {timeout:.0f} s")
        time.sleep(0.05)
    return not (stop is not None and stop.is_set())


def commands_received(info: dict) -> int:
    return int(info.get("accepted", 0)) + int(sum(info.get("rejected", {}).values()))


def delivery(sent: int, info: dict) -> dict:
    """The commands' fate by the robot bridge's info: sent, received, rejected by reason, missed
    (gaps in the sequence numbers)."""
    return {"commands_sent": sent, "commands_received": commands_received(info),
            "commands_rejected": info.get("rejected", {}), "commands_missed": info.get("missed", 0)}


def await_delivery(sender, sent: int, timeout_s: float = 3.0, samples: bool = False) -> dict:
    """The robot's info once it has seen every command sent (or after ``timeout_s``: a lost command
    is then reported as such, not waited for forever)."""
    deadline = time.monotonic() + timeout_s
    info: dict = {}
    while time.monotonic() < deadline:
        info = sender.robot_info(samples=samples) or info
        if commands_received(info) >= sent:
            break
        time.sleep(0.05)
    return info


@dataclass
class PipelineStats:
    frames: int = 0
    tracking: int = 0
    visible: int = 0
    commands_sent: int = 0
    stage_ms: dict = field(default_factory=lambda: {"track": [], "retarget": [], "publish": [], "total": []})
    #: the capture time the commands carry: "camera" (a sensor's clock mapped to this host),
    #: "host_receive" (its arrival on this host) or "release" (when the frame was released to the
    #: pipeline: a synthetic camera or a replay, whose pacing is the camera)
    capture_clock: str = ""
    skipped: int = 0  # frames of a live camera the pipeline never saw (it was behind; the newest won)
    t_first: float | None = None
    t_last: float | None = None
    gc: dict = field(default_factory=dict)  # the garbage collections between frames (FrameGc.summary)
    t_avail_ns: list = field(default_factory=list)  # per frame: when it became available (wall clock, ns)

    def tracking_fraction(self) -> float:
        """Frames tracked over frames with the hand in view (all frames without ground truth)."""
        return round(self.tracking / max(self.visible, 1), 4)

    def fps(self) -> float:
        if self.t_first is None or self.t_last is None or self.frames < 2:
            return 0.0
        return (self.frames - 1) / max(self.t_last - self.t_first, 1e-9)

    def stages(self) -> dict:
        return {k: summary(v, ("p50", "p99")) for k, v in self.stage_ms.items() if v}


#: seconds the pipeline lets go of the GIL right after a command is put, before any other Python
#: work of the frame. Zenoh's threads in this process need the GIL for a moment to get the command
#: out: when the deferred whole-frame check ran at once instead, every tenth command reached the
#: robot 2.3 ms later (median; p90 4.8 ms); after a 1 ms pause, 0.2 ms like every other.
HANDOFF_PAUSE_S = 0.001


def run_pipeline(frames, tracker, retargeter, sender: CommandSender, pacer=None, seconds: float = 0.0,
                 on_frame=None, stop=None, recorder=None, handoff_pause_s: float | None = None) -> PipelineStats:
    """Frames through the tracker and retargeter, each result sent as a joint command; with a
    ``recorder`` (teleop.recorder.Recorder), the frame, results, command, robot status and stage
    times are handed to its queue after the command is out. After each command the loop pauses
    ``handoff_pause_s`` so that it leaves before the frame's other work; by default
    ``HANDOFF_PAUSE_S`` when a ``pacer`` sets a frame rate (real time) and none when the frames
    come as fast as possible (replays, where the pause would only cost throughput)."""
    st = PipelineStats()
    t0 = None
    pause = handoff_pause_s
    if pause is None:
        pause = HANDOFF_PAUSE_S if pacer is not None and getattr(pacer, "period", 0) > 0 else 0.0
    # Python's collector runs between frames, not inside one (teleop.realtime.FrameGc)
    collector = FrameGc().start()
    try:
        for fr in frames:
            if stop is not None and stop.is_set():
                break
            if pacer is not None:
                pacer.wait()
            t_avail = time.time_ns()  # the frame is available to the pipeline
            # end to end from capture: a sensor's capture time on this host's clock when it has one;
            # the time before the pipeline took the frame is its own stage ("queue")
            t_capture = fr.host_capture_ns if getattr(fr, "host_capture_ns", 0) else t_avail
            st.capture_clock = (fr.clock or "camera") if t_capture != t_avail else "release"
            if t_capture != t_avail:
                st.stage_ms.setdefault("queue", []).append((t_avail - t_capture) / 1e6)
            a = time.perf_counter()
            hs = tracker.step(fr)
            b = time.perf_counter()
            theta = hs.theta if drives_robot(hs.status) else None  # init and lost: the robot holds
            t_sample = time.time_ns()  # one clock for the retargeter's rate limit and the robot's check
            rr = retargeter.step(theta, hs.alpha, t=t_sample / 1e9)
            c = time.perf_counter()
            sender.send(rr.q, source_t_ns=t_capture, synergy=rr.alpha_r, tracking_status=hs.status,
                        sample_t_ns=t_sample)
            d = time.perf_counter()
            if pause:
                time.sleep(pause)  # the command's hand-off to Zenoh's threads (see HANDOFF_PAUSE_S)
            st.commands_sent += 1
            st.frames += 1
            st.tracking += hs.status == "tracking"
            st.visible += bool(fr.groundtruth is None or fr.groundtruth.visible)
            for k, v in (("track", b - a), ("retarget", c - b), ("publish", d - c), ("total", d - a)):
                st.stage_ms[k].append(v * 1000)
            st.t_avail_ns.append(t_avail)
            st.skipped = int(getattr(frames, "skipped", 0))
            if recorder is not None:
                recorder.frame(fr, hs, sender.last_payload,
                               {"source_t_ns": t_capture, "seq": sender.seq - 1, "track_ms": (b - a) * 1000,
                                "retarget_ms": (c - b) * 1000, "publish_ms": (d - c) * 1000, "total_ms": (d - a) * 1000},
                               getattr(tracker, "last_points", None), getattr(tracker, "model", None))
            status = sender.poll_status()  # the latest robot status stays in sender.status
            if status is not None and recorder is not None:
                recorder.status(status)
            now = time.monotonic()
            if t0 is None:
                # the session's clock starts once the first frame is through (start-up, first compiled
                # calls and the initial hand acquisition are not the session)
                t0 = now
            if st.t_first is None:
                st.t_first = now
            st.t_last = now
            if hasattr(tracker, "idle"):
                tracker.idle()  # deferred checks and search, after the command is out
                if getattr(tracker, "last_idle_ms", 0.0) > 0:
                    st.stage_ms.setdefault("idle", []).append(tracker.last_idle_ms)
            if on_frame is not None:
                on_frame(fr, hs, rr, st)
            collector.between_frames()  # the garbage collector's turn, after the frame's work
            if seconds and now - t0 >= seconds:
                break
    finally:
        collector.stop()
        st.gc = collector.summary()
    return st
