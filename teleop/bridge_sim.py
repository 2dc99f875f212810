"""The robot bridge on a simulated clock: ``RobotBridge.handle`` for each command as it arrives and
``servo_tick`` at 100 Hz, with the simulated hand, so that each sender behaviour (silences, jumps,
forged numbers, rival senders) plays out exactly and repeatably. Used by tests/test_bridge_safety.py
and benchmarks/bad_senders.py; the same code runs behind Zenoh in ``teleop robot``."""
from __future__ import annotations

import numpy as np

from teleop.bus import BusConfig
from teleop.drivers import HandDriver
from teleop.drivers.base import SimDriver
from teleop.messages import JointCommand, joint_states
from teleop.robot_bridge import RobotBridge, SafetyConfig

TICK = 0.01  # s, the servo period


class Clock:
    """Simulated monotonic seconds (``t``), advanced by ``SimulatedBridge.run``."""

    def __init__(self) -> None:
        self.t = 100.0

    def __call__(self) -> float:
        return self.t


class SimulatedBridge:
    """A bridge, its simulated hand and clock; ``run`` advances time tick by tick and keeps the
    applied targets."""

    def __init__(self, hand, driver: HandDriver | None = None, clock: "Clock | None" = None, **safety) -> None:
        """``hand``: a RobotHand; ``driver``: default the simulated hand on this clock."""
        self.hand = hand
        self.clock = clock or Clock()
        self.driver = driver or SimDriver(hand, clock=self.clock)
        self.bridge = RobotBridge(hand.config, BusConfig(), SafetyConfig(**safety), driver=self.driver)
        self.driver.enable()
        self.bridge.torque = True
        self.applied: list[tuple[float, np.ndarray]] = []
        self.seq = {}

    def cmd(self, q, sender="pipeline", epoch=1, seq=None, takeover=False, sample_t=None):
        key = (sender, epoch)
        if seq is None:
            seq = self.seq.get(key, -1) + 1
        self.seq[key] = max(seq, self.seq.get(key, -1))
        c = JointCommand(seq=seq, sender=sender, epoch=epoch, takeover=takeover, hand=self.hand.name)
        t = self.clock.t if sample_t is None else sample_t
        c.joints.CopyFrom(joint_states(self.hand.actuated, np.asarray(q, float), int(t * 1e9)))
        return c

    def send(self, c) -> str:
        return self.bridge.handle(c, self.clock.t)

    def run(self, seconds: float, stream=None, rate_hz: float = 30.0) -> None:
        """Advance ``seconds``; ``stream(t)`` → a command to send every 1/rate_hz (None: silence)."""
        next_cmd = self.clock.t
        end = self.clock.t + seconds
        while self.clock.t < end - 1e-9:
            if stream is not None and self.clock.t >= next_cmd - 1e-9:
                c = stream(self.clock.t)
                if c is not None:
                    self.send(c)
                next_cmd += 1.0 / rate_hz
            out = self.bridge.servo_tick(self.clock.t)
            if out is not None:
                self.applied.append((self.clock.t, out.copy()))
            self.clock.t += TICK

    def applied_speeds(self, since: float = -np.inf) -> np.ndarray:
        """rad/s of the applied target between consecutive ticks (after ``since``)."""
        pts = [(t, q) for t, q in self.applied if t >= since]
        return np.array([np.max(np.abs(b - a)) / (tb - ta) for (ta, a), (tb, b) in zip(pts, pts[1:])])
