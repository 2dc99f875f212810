"""The robot-side bridge (its own process): receives joint commands over Zenoh, validates every one,
drives the robot (a simulated first-order servo by default), and enforces the safety rules.

- **Validation**: decodes, then checks joint names (exactly the hand's actuated joints, in order),
  count, finite values, limits, joint velocity since the last accepted command, and a sequence
  number that only grows. A bad command is never applied; it is counted by reason.
- **Watchdog**: no command for ``timeout_ms`` (default 200), or the sender's liveliness token gone →
  state ``stale``: hold the last accepted posture (``safe: hold``) or move slowly to the configured
  safe posture (``safe: safe``). The next good command resumes.
- **Status** (``.../status``, 50 Hz): state, counters, measured joints, the last command's latency
  (source frame → received). A queryable (``.../info``) answers the configuration and status.
"""
from __future__ import annotations

import json
import logging
import os
import threading
import time
from collections import Counter

import numpy as np

from retarget.robot_hand import RobotHand, RobotHandConfig
from tracker.stats import summary

from .bus import BusConfig
from .messages import InvalidMessage, JointCommand, RobotStatus, decode, joint_states
from .realtime import FrameGc

log = logging.getLogger(__name__)


#: commands with a lower sequence number (the first second at 30 Hz: start-up, hand acquisition)
#: are left out of the steady-state latency figures
STEADY_AFTER = 30


def command_time(cmd, now: float) -> float:
    """The time (s, the sender's wall clock) that a command's posture refers to: its JointStates
    timestamp, else its send time, else ``now``."""
    ts = cmd.joints.timestamp
    if ts.seconds or ts.nanos:
        return ts.seconds + ts.nanos * 1e-9
    return cmd.sent_t_ns / 1e9 if cmd.sent_t_ns else now


class CommandValidator:
    def __init__(self, hand: RobotHand, max_velocity: float = 8.0, tolerance: float = 1e-6) -> None:
        self.hand = hand
        self.names = list(hand.actuated)
        self.max_velocity = max_velocity
        self.tolerance = tolerance
        self.last_q: np.ndarray | None = None
        self.last_t: float | None = None
        self.last_seq: int = -1

    def check(self, cmd, now: float) -> tuple[np.ndarray | None, str]:
        """(q, "") for a good command, (None, reason) for a bad one."""
        names = [j.name for j in cmd.joints.joints]
        if len(names) != len(self.names):
            return None, "wrong_length"
        if names != self.names:
            return None, "wrong_names"
        q = np.array([j.position for j in cmd.joints.joints])
        if not np.all(np.isfinite(q)):
            return None, "not_finite"
        if np.any(q < self.hand.lower - self.tolerance) or np.any(q > self.hand.upper + self.tolerance):
            return None, "out_of_limits"
        if cmd.seq <= self.last_seq:
            return None, "old_sequence"
        if self.last_q is not None and self.last_t is not None:
            # the sender's clock, not the arrival times: network jitter must not fail a smooth command
            t = command_time(cmd, now)
            dt = max(t - self.last_t, 1e-3)
            if np.max(np.abs(q - self.last_q)) / dt > self.max_velocity:
                return None, "too_fast"
        return q, ""

    def accept(self, q: np.ndarray, cmd, now: float) -> None:
        self.last_q, self.last_seq = q, cmd.seq
        self.last_t = command_time(cmd, now)


class SimDriver:
    """Applies targets to the robot model with first-order servo dynamics (time constant ``tau``)."""

    def __init__(self, hand: RobotHand, tau: float = 0.03) -> None:
        self.hand = hand
        self.tau = tau
        self.q = hand.safe.copy()

    def step(self, target: np.ndarray, dt: float) -> np.ndarray:
        k = 1.0 - np.exp(-dt / self.tau)
        self.q = self.hand.clamp(self.q + k * (target - self.q))
        return self.q


class RobotBridge:
    def __init__(self, hand_config, bus: BusConfig, timeout_ms: float = 200.0, safe: str = "hold",
                 status_hz: float = 50.0, max_velocity: float = 8.0, safe_speed: float = 0.5) -> None:
        if safe not in ("hold", "safe"):
            raise ValueError(f"safe must be hold or safe, got {safe!r}")
        cfg = hand_config if isinstance(hand_config, RobotHandConfig) else RobotHandConfig.load(hand_config)
        self.hand = RobotHand(cfg)
        self.bus = bus
        self.timeout = timeout_ms / 1000.0
        self.safe_mode = safe
        self.safe_speed = safe_speed
        self.status_period = 1.0 / status_hz
        self.validator = CommandValidator(self.hand, max_velocity)
        self.driver = SimDriver(self.hand)
        self.lock = threading.Lock()
        self.target = self.hand.safe.copy()
        self.rejected: Counter = Counter()
        self.accepted = 0
        self.missed = 0  # commands lost on the way, from gaps in the sequence numbers
        self.last_seen_seq = -1
        self.state = "idle"
        self.reason = "no command yet"
        self.last_cmd_time: float | None = None
        self.last_latency_ms = 0.0
        self.senders: set[str] = set()
        self.sender_gone = False
        from collections import deque

        self.latencies: deque = deque(maxlen=100000)  # ms, source frame → command received
        self.latencies_steady: deque = deque(maxlen=100000)  # the same after the first second
        self.transport: deque = deque(maxlen=100000)  # ms, command sent → received (Zenoh alone)

    # ------------------------------------------------------------------ callbacks (Zenoh threads)
    def _on_command(self, sample) -> None:
        now = time.monotonic()
        recv_ns = time.time_ns()
        try:
            cmd = decode(JointCommand, sample.payload.to_bytes())
        except InvalidMessage:
            with self.lock:
                self.rejected["garbled"] += 1
            return
        with self.lock:
            if cmd.seq > self.last_seen_seq:
                # sequence gaps: commands the sender sent that never arrived (dropped on the way)
                self.missed += cmd.seq - self.last_seen_seq - 1
                self.last_seen_seq = cmd.seq
            q, reason = self.validator.check(cmd, now)
            if q is None:
                self.rejected[reason] += 1
                return
            self.validator.accept(q, cmd, now)
            self.target = q
            self.accepted += 1
            self.last_cmd_time = now
            self.sender_gone = False
            if cmd.source_t_ns:
                self.last_latency_ms = (recv_ns - cmd.source_t_ns) / 1e6
                self.latencies.append(self.last_latency_ms)
                if cmd.seq >= STEADY_AFTER:
                    self.latencies_steady.append(self.last_latency_ms)
            if cmd.sent_t_ns:
                self.transport.append((recv_ns - cmd.sent_t_ns) / 1e6)

    def _on_liveliness(self, sample) -> None:
        key = str(sample.key_expr)
        with self.lock:
            if str(sample.kind).endswith("PUT"):
                if key not in self.senders or self.sender_gone:
                    # a (re)started sender numbers its commands afresh
                    if self.sender_gone:  # not on a first token that came after its first commands
                        self.last_seen_seq = -1
                    self.validator.last_seq = -1
                    self.validator.last_q = None
                self.senders.add(key)
            else:
                self.senders.discard(key)
                if not self.senders:
                    self.sender_gone = True
                    log.info("sender %s is gone", key)

    def _on_query(self, query) -> None:
        # ``?samples``: every latency sample too (latency tests plot them)
        info = self.info(samples="samples" in str(query.parameters))
        query.reply(self.bus.info_key(self.hand.name), json.dumps(info).encode())

    # ------------------------------------------------------------------ loop
    def info(self, samples: bool = False) -> dict:
        with self.lock:
            extra = {"latency_samples_ms": [round(x, 4) for x in self.latencies]} if samples else {}
            return {"hand": self.hand.name, "joints": self.hand.actuated,
                    "lower": self.hand.lower.tolist(), "upper": self.hand.upper.tolist(),
                    "state": self.state, "reason": self.reason, "accepted": self.accepted, "missed": self.missed,
                    "rejected": dict(self.rejected), "timeout_ms": self.timeout * 1000, "safe": self.safe_mode,
                    "latency_ms": summary(self.latencies),
                    "latency_steady_ms": summary(self.latencies_steady),
                    "transport_ms": summary(self.transport), **extra}

    def _status(self) -> bytes:
        with self.lock:
            st = RobotStatus(t_ns=time.time_ns(), hand=self.hand.name, state=self.state, reason=self.reason,
                             last_seq=max(self.validator.last_seq, 0), accepted=self.accepted,
                             rejected=sum(self.rejected.values()), last_latency_ms=self.last_latency_ms)
            st.rejected_reasons.extend(f"{k}={v}" for k, v in sorted(self.rejected.items()))
            st.measured.CopyFrom(joint_states(self.hand.actuated, self.driver.q, st.t_ns))
        return st.SerializeToString()

    def run(self, stop: threading.Event | None = None, seconds: float = 0.0, parent_pid: int | None = None) -> None:
        import zenoh

        stop = stop or threading.Event()
        session = self.bus.open()
        name = self.hand.name
        collector = None
        try:
            session.declare_subscriber(self.bus.command_key(name), self._on_command)
            session.liveliness().declare_subscriber(self.bus.alive_key("pipeline/**"), self._on_liveliness, history=True)
            session.declare_queryable(self.bus.info_key(name), self._on_query)
            token = session.liveliness().declare_token(self.bus.alive_key(f"robot/{name}"))
            pub = session.declare_publisher(self.bus.status_key(name), priority=zenoh.Priority.INTERACTIVE_HIGH,
                                            congestion_control=zenoh.CongestionControl.DROP)
            log.info("robot bridge for %s on %s (timeout %.0f ms, %s)", name, self.bus.command_key(name),
                     self.timeout * 1000, self.safe_mode)
            t_start = last = last_status = time.monotonic()
            last_state = None
            # the garbage collector runs in the servo loop's sleep, not inside a command's callback
            collector = FrameGc().start()
            while not stop.is_set():
                now = time.monotonic()
                if seconds and now - t_start > seconds:
                    break
                if parent_pid is not None and os.getppid() != parent_pid:
                    log.warning("the process that started the bridge is gone: stopping")
                    break
                dt = now - last
                last = now
                with self.lock:
                    silent = self.last_cmd_time is not None and now - self.last_cmd_time > self.timeout
                    if self.last_cmd_time is None:
                        self.state, self.reason = "idle", "no command yet"
                    elif self.sender_gone or silent:
                        self.state = "stale"
                        self.reason = "sender gone" if self.sender_gone else \
                            f"no command for {1000 * (now - self.last_cmd_time):.0f} ms"
                        if self.safe_mode == "safe":  # move slowly to the safe posture
                            step = np.clip(self.hand.safe - self.target, -self.safe_speed * dt, self.safe_speed * dt)
                            self.target = self.target + step
                    else:
                        self.state, self.reason = "ok", ""
                    target = self.target.copy()
                    changed = self.state != last_state
                    last_state = self.state
                self.driver.step(target, dt)
                if changed or now - last_status >= self.status_period:  # a state change goes out at once
                    pub.put(self._status())
                    last_status = now
                collector.between_frames()
                time.sleep(0.01)  # a 100 Hz servo loop; commands are taken in the Zenoh callback
            token.undeclare()
        finally:
            if collector is not None:
                collector.stop()
            session.close()


def serve(bridge: RobotBridge, seconds: float = 0.0, exit_with_parent: bool = False) -> dict:
    """Run the bridge until SIGINT/SIGTERM, ``seconds`` or (``exit_with_parent``) the death of the
    process that started it; returns its final info (counts, latency, state)."""
    import signal

    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    bridge.run(stop, seconds=seconds, parent_pid=os.getppid() if exit_with_parent else None)
    return bridge.info()
