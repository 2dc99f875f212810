"""The robot-side bridge (its own process): receives joint commands over Zenoh, validates every one,
arbitrates between senders, and moves the hand through its driver at a safe speed, judged on the
bridge's own clock and the driver's measured positions (never on the sender's timestamps, which
serve latency figures alone).

- **Form** (``CommandValidator``): decodes, then checks joint names (exactly the hand's actuated
  joints, in order), count, finite values and limits. A bad command is never applied; it is
  counted by reason.
- **Senders** (``SenderArbiter``): each command carries its sender's identity and epoch (one run of
  a sender); one sender is active at a time. Another is rejected (``not_active_sender``) until the
  active one goes silent (the watchdog's timeout) or its liveliness token vanishes, or it asks for
  a takeover (``teleop run --takeover``, honoured once per sender run). Sequence numbers are checked
  per (sender, epoch): an old one is ``old_sequence``; one that leaps more than ``max_sequence_gap``
  ahead is ``sequence_jump`` and moves no count unless the sender's stream has been silent for the
  watchdog's timeout (a real outage); a smaller leap is accepted, but the stream it left may go on
  (``sequence_recovered``). So a forged number locks nobody out. (Name and epoch are what the sender
  claims: on an open bus anyone can claim them; access control, ``teleop.access``, decides who may
  send at all.)
- **Motion** (``MotionGuard``): the target written to the driver moves at most ``max_velocity``
  rad/s by the bridge's clock, each servo tick. After a start, a silence, a new sender or a
  takeover it moves at ``resume_speed``, from the applied target, or from where the hand *is* (the
  driver's measured position) after a start, after torque was off, or when the hand is far from the
  applied target (``reanchors``: the target is set to the measured position, which commands no
  motion); it never steps. A command further from the applied target than the speed
  allows since the last one (plus ``jitter_s`` of arrival jitter) is a jump: by ``jump: ramp``
  accepted and ramped (counted ``ramped``), by ``jump: reject`` rejected (``too_fast``).
- **Watchdog**: no command for ``timeout_ms`` (default 200), or the active sender's liveliness
  token gone → state ``stale``: hold (``safe: hold``) or move at ``safe_speed`` to the safe
  posture and switch torque off there (``safe: safe``). The next good command resumes.
- **Driver faults** (``teleop.drivers``): a device that stops answering or reports an error → state
  ``fault`` (latched), torque off, every further command rejected (``fault``).
- **Status** (``.../status``, 50 Hz): state, counters, measured and applied joints, the active
  sender, the last command's latency. A queryable (``.../info``) answers configuration and counts.
- **ROS 2 mirror** (``ros2_topic``): what the bridge *applied* (validated, ramped), each servo tick,
  as ``sensor_msgs/JointState`` the way rmw_zenoh publishes it, so a ROS 2 driver never sees an
  unchecked command.
"""
from __future__ import annotations

import json
import logging
import os
import threading
import time
from collections import Counter, deque
from dataclasses import asdict, dataclass

import numpy as np

from retarget.robot_hand import RobotHand, RobotHandConfig
from tracker.errors import InputError
from tracker.stats import summary

from .bus import BusConfig
from .drivers import DriverFault, HandDriver, open_driver
from .messages import InvalidMessage, JointCommand, RobotStatus, decode, joint_states
from .realtime import FrameGc

log = logging.getLogger(__name__)


#: commands with a lower sequence number (the first second at 30 Hz: start-up, hand acquisition)
#: are left out of the steady-state latency figures
STEADY_AFTER = 30


@dataclass
class SafetyConfig:
    """The bridge's rules (docs/configuration.md). Speeds in rad/s (prismatic joints: m/s)."""

    timeout_ms: float = 200.0  # silence → stale
    safe: str = "hold"  # stale: hold | safe (move to the safe posture, then torque off)
    max_velocity: float = 8.0  # the applied target never moves faster
    resume_speed: float = 1.0  # after a start, a silence, a new sender or a takeover, from the measured position
    safe_speed: float = 0.5  # towards the safe posture
    jump: str = "ramp"  # a command beyond the speed limit: ramp (accept, move at the limit) | reject
    jitter_s: float = 0.05  # arrival jitter a command may carry before it counts as a jump
    max_sequence_gap: int = 30  # sequence numbers leaping further ahead are not believed (1 s at 30 Hz)
    servo_hz: float = 100.0
    status_hz: float = 50.0

    def __post_init__(self) -> None:
        # InputError (a ValueError): `teleop robot` turns it into a clear message, not a traceback
        if self.safe not in ("hold", "safe"):
            raise InputError(f"robot bridge: safe must be hold or safe, got {self.safe!r}")
        if self.jump not in ("ramp", "reject"):
            raise InputError(f"robot bridge: jump must be ramp or reject, got {self.jump!r}")
        for k in ("timeout_ms", "max_velocity", "resume_speed", "safe_speed", "servo_hz", "status_hz"):
            if not getattr(self, k) > 0:
                raise InputError(f"robot bridge: {k} must be > 0, got {getattr(self, k)!r}")
        if self.jitter_s < 0 or self.max_sequence_gap < 1:
            raise InputError("robot bridge: jitter_s must be >= 0 and max_sequence_gap >= 1")


class CommandValidator:
    """A command's form: names, count, finite values, limits."""

    def __init__(self, hand: RobotHand, tolerance: float = 1e-6) -> None:
        self.hand = hand
        self.names = list(hand.actuated)
        self.tolerance = tolerance

    def check(self, cmd) -> tuple[np.ndarray | None, str]:
        """(q, "") for a well-formed command, (None, reason) for a bad one."""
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
        return q, ""


SenderKey = tuple  # (sender name, epoch)


class SenderArbiter:
    """Which sender may command the hand, and the sequence numbers of each sender's run."""

    def __init__(self, timeout_s: float, max_gap: int) -> None:
        self.timeout = timeout_s
        self.max_gap = max_gap
        self.active: SenderKey | None = None
        self.last_time: float | None = None  # the active sender's last accepted command (bridge clock)
        self.last_seq: dict = {}  # (sender, epoch) -> last accepted sequence number
        self.gone: set = set()  # senders whose liveliness token vanished
        self.prev_seq: dict = {}  # (sender, epoch) -> the count before its last forward leap (> 1)
        self.seq_time: dict = {}  # (sender, epoch) -> when its count last moved (bridge clock)
        self.took_over: set = set()  # sender runs that used their one takeover
        self.takeovers = 0
        self.handovers = 0  # a new active sender after the last one went silent or gone
        self.recovered = 0  # commands that went on from before a leap (a forged number, or reordering)

    def active_lapsed(self, now: float) -> bool:
        """The active sender is silent beyond the timeout, or gone."""
        return self.active is None or self.active in self.gone or \
            self.last_time is None or now - self.last_time > self.timeout

    def admit(self, key: SenderKey, seq: int, takeover: bool, now: float) -> tuple[str, bool]:
        """("", switched) when ``key``'s command may go on to the motion check (``switched``: it
        makes ``key`` the active sender), else (reason, False). Changes nothing: see ``commit``."""
        if not key[0]:
            return "no_sender", False
        switched = key != self.active
        if switched and not (self.active_lapsed(now) or (takeover and key not in self.took_over)):
            return "not_active_sender", False
        last = self.last_seq.get(key, -1)
        if seq <= last:
            prev = self.prev_seq.get(key)
            if prev is not None and prev < seq <= prev + self.max_gap:
                return "", switched  # the stream from before the last leap goes on: believed
            return "old_sequence", False
        if last >= 0 and seq > last + self.max_gap:
            silent = now - self.seq_time.get(key, now) > self.timeout
            if not silent:  # the stream is live: a leap beyond the gap is not believed
                return "sequence_jump", False
        return "", switched

    def commit(self, key: SenderKey, seq: int, takeover: bool, now: float, switched: bool) -> None:
        if switched:
            if takeover and not self.active_lapsed(now):
                self.takeovers += 1
                self.took_over.add(key)
                log.warning("sender %s/%s takes over from %s", key[0], key[1], self.active)
            elif self.active is not None:
                self.handovers += 1
            self.active = key
            self._forget_old_runs(keep=key)
        last = self.last_seq.get(key, -1)
        if seq <= last:  # went on from before a leap
            self.recovered += 1
            self.prev_seq.pop(key, None)
        elif last >= 0 and seq > last + 1:
            self.prev_seq[key] = last
        self.gone.discard(key)
        self.last_seq[key] = seq
        self.seq_time[key] = now
        self.last_time = now

    def _forget_old_runs(self, keep: SenderKey, most: int = 64) -> None:
        """Bound the per-run tables (a bridge runs for days; every restart of a sender is a run)."""
        if len(self.last_seq) <= most:
            return
        old = sorted((k for k in self.last_seq if k != keep), key=lambda k: self.seq_time.get(k, 0.0))
        for k in old[:len(self.last_seq) - most]:
            for table in (self.last_seq, self.prev_seq, self.seq_time):
                table.pop(k, None)
            self.gone.discard(k)
            self.took_over.discard(k)


class MotionGuard:
    """The target the driver gets: moves towards the last accepted command (the goal) at the speed
    the state allows, by the bridge's clock; starts from the measured position after a resume."""

    def __init__(self, hand: RobotHand, cfg: SafetyConfig) -> None:
        self.hand = hand
        self.cfg = cfg
        self.goal: np.ndarray | None = None
        self.applied: np.ndarray | None = None
        self.resuming = True  # at the resume speed until caught up
        self.resume_from_measured = True  # the next tick starts from the measured position
        self.reanchors = 0  # times the target was set to the measured position
        self.last_goal_t: float | None = None
        self.last_tick: float | None = None
        self.max_velocity_seen = 0.0  # rad/s of the applied target, over all ticks
        self.ticks_over_limit = 0

    def is_jump(self, q: np.ndarray, now: float) -> bool:
        """Further from the applied target than the speed limit allows since the last command."""
        if self.applied is None or self.resuming or self.last_goal_t is None:
            return False  # a resume ramps from the measured position anyway
        dt = min(max(now - self.last_goal_t, 0.0), 0.1) + self.cfg.jitter_s
        return float(np.max(np.abs(q - self.applied))) > self.cfg.max_velocity * dt + 1e-9

    #: a hand further than this (rad) from the applied target at a resume is not where the target
    #: says (it was moved, blocked, or sagged): the ramp starts from where it is
    REANCHOR_RAD = 0.15

    def set_goal(self, q: np.ndarray, now: float, resume: bool) -> None:
        self.goal = q
        self.last_goal_t = now
        if resume:
            self.resuming = True

    def hold(self) -> None:
        """Stop where the applied target is (stale, ``safe: hold``)."""
        if self.applied is not None:
            self.goal = self.applied.copy()

    def tick(self, now: float, measured: np.ndarray, toward_safe: bool) -> np.ndarray | None:
        """The next applied target (None: nothing to apply yet)."""
        dt = 0.0 if self.last_tick is None else now - self.last_tick
        self.last_tick = now
        goal = self.hand.safe if toward_safe else self.goal
        if goal is None:
            return None
        measured = np.asarray(measured, dtype=float)
        far = self.applied is not None and self.resuming and \
            float(np.max(np.abs(measured - self.applied))) > self.REANCHOR_RAD
        if self.applied is None or self.resume_from_measured or far:
            # a target on the measured position commands no motion; from there the ramp starts
            self.applied = measured.copy()
            self.resume_from_measured = False
            self.reanchors += 1
            dt = 0.0  # the first step of a ramp starts next tick
        if toward_safe:
            speed = self.cfg.safe_speed
        elif self.resuming:
            speed = self.cfg.resume_speed
        else:
            speed = self.cfg.max_velocity
        # a stalled loop does not earn a longer step: at most two nominal servo periods
        step_dt = min(dt, 2.0 / self.cfg.servo_hz)
        delta = np.clip(goal - self.applied, -speed * step_dt, speed * step_dt)
        if dt > 0:
            v = float(np.max(np.abs(delta))) / dt
            self.max_velocity_seen = max(self.max_velocity_seen, v)
            self.ticks_over_limit += v > self.cfg.max_velocity + 1e-6
        # no clamp: the goal lies within the limits and the target moves straight towards it, so a
        # hand that starts outside them (a narrowed override) is brought in at the speed, not stepped
        self.applied = self.applied + delta
        if self.resuming and float(np.max(np.abs(goal - self.applied))) < 0.02:
            self.resuming = False  # caught up: the normal speed limit from here
        return self.applied


class RobotBridge:
    def __init__(self, hand_config, bus: BusConfig, safety: SafetyConfig | None = None,
                 driver: HandDriver | None = None, ros2_topic: str | None = None, ros2_domain: int = 0,
                 **legacy) -> None:
        """``legacy`` keywords (``timeout_ms``, ``safe``, ``max_velocity``, ...) fill ``safety``."""
        cfg = hand_config if isinstance(hand_config, RobotHandConfig) else RobotHandConfig.load(hand_config)
        self.hand = RobotHand(cfg)
        self.bus = bus
        self.cfg = safety or SafetyConfig(**legacy)
        self.timeout = self.cfg.timeout_ms / 1000.0
        self.status_period = 1.0 / self.cfg.status_hz
        self.validator = CommandValidator(self.hand)
        self.arbiter = SenderArbiter(self.timeout, self.cfg.max_sequence_gap)
        self.guard = MotionGuard(self.hand, self.cfg)
        self.driver = driver or open_driver(self.hand)
        self.ros2_topic, self.ros2_domain = ros2_topic, ros2_domain
        self.lock = threading.Lock()
        self.measured = self.hand.safe.copy()
        self.rejected: Counter = Counter()
        self.accepted = 0
        self.ramped = 0  # accepted jumps, moved at the speed limit
        self.resumes = 0
        self.missed = 0  # commands of the active sender lost on the way (gaps in accepted sequence numbers)
        self.state = "idle"
        self.reason = "no command yet"
        self.fault: str | None = None
        self.torque = False
        self._ticks = 0
        self.last_cmd_time: float | None = None
        self.last_latency_ms = 0.0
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
        self.handle(cmd, now, recv_ns)

    def handle(self, cmd, now: float, recv_ns: int | None = None) -> str:
        """Judge one decoded command received at ``now`` (bridge clock); returns "" when accepted,
        else the reason it was rejected (counted either way)."""
        with self.lock:
            if self.fault is not None:
                self.rejected["fault"] += 1
                return "fault"
            q, reason = self.validator.check(cmd)
            key = (cmd.sender, int(cmd.epoch))
            if q is None:
                self.rejected[reason] += 1
                return reason
            reason, switched = self.arbiter.admit(key, int(cmd.seq), bool(cmd.takeover), now)
            if reason:
                self.rejected[reason] += 1
                return reason
            resume = switched or self.state != "ok" or self.last_cmd_time is None or \
                now - self.last_cmd_time > self.timeout
            jump = not resume and self.guard.is_jump(q, now)
            if jump and self.cfg.jump == "reject":
                self.rejected["too_fast"] += 1
                return "too_fast"
            last = self.arbiter.last_seq.get(key, -1)
            if not switched and last >= 0:
                self.missed += max(int(cmd.seq) - last - 1, 0)
            self.arbiter.commit(key, int(cmd.seq), bool(cmd.takeover), now, switched)
            self.guard.set_goal(q, now, resume)
            self.ramped += jump
            self.resumes += resume
            self.accepted += 1
            self.last_cmd_time = now
            if recv_ns is not None:
                if cmd.source_t_ns:
                    self.last_latency_ms = (recv_ns - cmd.source_t_ns) / 1e6
                    self.latencies.append(self.last_latency_ms)
                    if cmd.seq >= STEADY_AFTER:
                        self.latencies_steady.append(self.last_latency_ms)
                if cmd.sent_t_ns:
                    self.transport.append((recv_ns - cmd.sent_t_ns) / 1e6)
            return ""

    def _on_liveliness(self, sample) -> None:
        # keys: PREFIX/SESSION/alive/pipeline/NAME/EPOCH (the sender's token)
        parts = str(sample.key_expr).split("/")
        name, epoch = (parts[-2], parts[-1]) if len(parts) >= 2 else (parts[-1], "0")
        try:
            key = (name, int(epoch))
        except ValueError:
            key = (parts[-1], 0)
        with self.lock:
            if str(sample.kind).endswith("PUT"):
                self.arbiter.gone.discard(key)
            else:
                self.arbiter.gone.add(key)
                if key == self.arbiter.active:
                    log.info("sender %s/%s is gone", *key)

    def _on_query(self, query) -> None:
        # ``?samples``: every latency sample too (latency tests plot them)
        info = self.info(samples="samples" in str(query.parameters))
        query.reply(self.bus.info_key(self.hand.name), json.dumps(info).encode())

    # ------------------------------------------------------------------ state
    def info(self, samples: bool = False) -> dict:
        with self.lock:  # copies only: the servo loop and the command callback wait on this lock
            lat, steady, transport = list(self.latencies), list(self.latencies_steady), list(self.transport)
            counts = self._counts()
        extra = {"latency_samples_ms": [round(x, 4) for x in lat]} if samples else {}
        return {**counts, "latency_ms": summary(lat), "latency_steady_ms": summary(steady),
                # the least transport time: one-way latency plus the sender's clock offset (across hosts)
                "transport_ms": summary(transport, ("n", "min", "p50", "p95", "p99", "max")), **extra}

    def _counts(self) -> dict:
        """Configuration, state and counters (called with the lock held)."""
        active = self.arbiter.active
        return {"hand": self.hand.name, "joints": self.hand.actuated,
                "lower": self.hand.lower.tolist(), "upper": self.hand.upper.tolist(),
                "state": self.state, "reason": self.reason, "accepted": self.accepted, "missed": self.missed,
                "rejected": dict(self.rejected), "ramped": self.ramped, "resumes": self.resumes,
                "takeovers": self.arbiter.takeovers, "handovers": self.arbiter.handovers,
                "sequence_recovered": self.arbiter.recovered, "reanchors": self.guard.reanchors,
                "active_sender": None if active is None else {"name": active[0], "epoch": active[1]},
                "timeout_ms": self.cfg.timeout_ms, "safe": self.cfg.safe, "safety": asdict(self.cfg),
                "applied_velocity_max": round(self.guard.max_velocity_seen, 4),
                "applied_ticks_over_limit": self.guard.ticks_over_limit,
                "driver": self.driver.info(), "fault": self.fault, "torque": self.torque}

    def _status(self) -> bytes:
        with self.lock:
            active = self.arbiter.active
            st = RobotStatus(t_ns=time.time_ns(), hand=self.hand.name, state=self.state, reason=self.reason,
                             last_seq=max(self.arbiter.last_seq.get(active, 0), 0) if active else 0,
                             accepted=self.accepted, rejected=sum(self.rejected.values()),
                             last_latency_ms=self.last_latency_ms, sender=active[0] if active else "")
            st.rejected_reasons.extend(f"{k}={v}" for k, v in sorted(self.rejected.items()))
            st.measured.CopyFrom(joint_states(self.hand.actuated, self.measured, st.t_ns))
            if self.guard.applied is not None:
                st.applied.CopyFrom(joint_states(self.hand.actuated, self.guard.applied, st.t_ns))
        return st.SerializeToString()

    def _update_state(self, now: float) -> bool:
        """The watchdog: the state from the commands' timing; True when the hand should move
        towards the safe posture. Called with the lock held."""
        if self.fault is not None:
            self.state, self.reason = "fault", self.fault
            return False
        if self.last_cmd_time is None:
            self.state, self.reason = "idle", "no command yet"
            return False
        active = self.arbiter.active
        gone = active is not None and active in self.arbiter.gone
        silent = now - self.last_cmd_time > self.timeout
        if gone or silent:
            if self.state == "ok":
                self.guard.hold()
            self.state = "stale"
            self.reason = "sender gone" if gone else f"no command for {1000 * (now - self.last_cmd_time):.0f} ms"
            return self.cfg.safe == "safe"
        self.state, self.reason = "ok", ""
        return False

    def _go_fault(self, reason: str) -> None:
        log.error("driver fault: %s: torque off", reason)
        with self.lock:
            self.fault = reason
            self.state, self.reason = "fault", reason
        self._torque_off()

    def _torque_off(self) -> None:
        self.torque = False  # no target goes out from here on, whether the device confirms or not
        try:
            self.driver.disable()
        except Exception as e:  # noqa: BLE001 - a dead device must not stop the shutdown
            log.warning("driver disable failed: %s", e)

    def servo_tick(self, now: float) -> np.ndarray | None:
        """One servo period: read the hand, apply the watchdog, move the target, write it."""
        if self.fault is not None:
            return None
        self._ticks += 1
        try:
            measured = self.driver.read()
        except DriverFault as e:
            self._go_fault(str(e))
            return None
        poll = self.driver.fault_poll_ticks
        if poll and self._ticks % poll == 0:
            faults = self.driver.faults()  # the device's own error reports (e.g. Modbus error registers)
            if faults:
                self._go_fault("; ".join(faults))
                return None
        with self.lock:
            self.measured = measured
            toward_safe = self._update_state(now)
            at_rest = toward_safe and self.guard.applied is not None and \
                float(np.max(np.abs(self.guard.applied - self.hand.safe))) < 1e-3
            target = None if at_rest else self.guard.tick(now, measured, toward_safe)
            if target is not None:
                target = target.copy()
        try:
            if at_rest and self.torque:
                self._torque_off()  # ``safe``: at the safe posture, torque off until commands resume
            elif target is not None:
                if not self.torque:
                    self.driver.enable()
                    self.torque = True
                    with self.lock:  # torque back on: start again from where the hand is now
                        self.guard.resume_from_measured = self.guard.resuming = True
                    return None
                self.driver.write(target)
        except DriverFault as e:
            self._go_fault(str(e))
            return None
        return target

    # ------------------------------------------------------------------ loop
    def run(self, stop: threading.Event | None = None, seconds: float = 0.0, parent_pid: int | None = None) -> None:
        import zenoh

        stop = stop or threading.Event()
        try:
            self.driver.enable()
            self.torque = True
            self.measured = self.driver.read()
        except DriverFault as e:
            self._go_fault(str(e))
        session = self.bus.open()
        name = self.hand.name
        collector = None
        ros2 = None
        try:
            session.declare_subscriber(self.bus.command_key(name), self._on_command)
            session.liveliness().declare_subscriber(self.bus.alive_key("pipeline/**"), self._on_liveliness, history=True)
            session.declare_queryable(self.bus.info_key(name), self._on_query)
            token = session.liveliness().declare_token(self.bus.alive_key(f"robot/{name}"))
            pub = session.declare_publisher(self.bus.status_key(name), priority=zenoh.Priority.INTERACTIVE_HIGH,
                                            congestion_control=zenoh.CongestionControl.DROP)
            if self.ros2_topic:
                from .ros2 import Ros2JointStatePublisher

                ros2 = Ros2JointStatePublisher(session, self.ros2_topic, self.ros2_domain, node=f"teleop_robot_{name}")
            log.info("robot bridge for %s on %s (timeout %.0f ms, %s, driver %s)", name, self.bus.command_key(name),
                     self.cfg.timeout_ms, self.cfg.safe, self.driver.kind)
            t_start = last_status = time.monotonic()
            last_state = None
            period = 1.0 / self.cfg.servo_hz
            # the mirror's stamps are the servo tick's own time on the wall clock: the applied target's
            # speed reads on the clock the motion guard limits it on, not on publish-time jitter
            wall_minus_mono_ns = time.time_ns() - time.monotonic_ns()
            # the garbage collector runs in the servo loop's sleep, not inside a command's callback
            collector = FrameGc().start()
            while not stop.is_set():
                now = time.monotonic()
                if seconds and now - t_start > seconds:
                    break
                if parent_pid is not None and os.getppid() != parent_pid:
                    log.warning("the process that started the bridge is gone: stopping")
                    break
                target = self.servo_tick(now)
                if ros2 is not None and target is not None:
                    ros2.publish(self.hand.actuated, target, stamp_ns=wall_minus_mono_ns + int(now * 1e9))
                changed = self.state != last_state
                last_state = self.state
                if changed or now - last_status >= self.status_period:  # a state change goes out at once
                    pub.put(self._status())
                    last_status = now
                collector.between_frames()
                time.sleep(max(period - (time.monotonic() - now), 0.001))
            token.undeclare()
        finally:
            if collector is not None:
                collector.stop()
            if ros2 is not None:
                ros2.close()
            self._torque_off()
            try:
                self.driver.close()
            except Exception as e:  # noqa: BLE001
                log.warning("driver close failed: %s", e)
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
