"""The pipeline's side of the robot link: publishes joint commands, holds a liveliness token, and
keeps the latest robot status (latest-value semantics: a ring channel of one).

Every command carries the sender's identity (``name``) and epoch (this run of it: the start time
in ns), and so does its liveliness token (``.../alive/pipeline/NAME/EPOCH``): the robot bridge
counts sequence numbers per (name, epoch) and lets one sender command at a time
(``teleop.robot_bridge``). ``takeover=True`` asks the bridge to make this sender the active one
while another is still live."""
from __future__ import annotations

import json
import os
import time

import numpy as np

from .bus import BusConfig
from .messages import InvalidMessage, JointCommand, RobotStatus, decode, joint_states


class CommandSender:
    def __init__(self, bus: BusConfig, hand: str, joint_names: list[str], session=None, name: str | None = None,
                 liveliness: bool = True, takeover: bool = False, epoch: int | None = None) -> None:
        import zenoh

        self.bus = bus
        self.hand = hand
        self.joint_names = list(joint_names)
        self.session = session or bus.open()
        self._own = session is None
        self.name = name or f"pid{os.getpid()}"
        if "/" in self.name or not self.name:
            raise ValueError(f"sender name must be non-empty and hold no '/': {self.name!r}")
        self.epoch = int(epoch if epoch is not None else time.time_ns())
        self.takeover = bool(takeover)
        # the robot watches this token: when it vanishes (the pipeline died), the robot goes stale
        self.token = self.session.liveliness().declare_token(bus.alive_key(f"pipeline/{self.name}/{self.epoch}")) \
            if liveliness else None
        self.pub = self.session.declare_publisher(bus.command_key(hand), priority=zenoh.Priority.REAL_TIME,
                                                  congestion_control=zenoh.CongestionControl.DROP, express=True)
        self.status_sub = self.session.declare_subscriber(bus.status_key(hand), zenoh.handlers.RingChannel(1))
        self.seq = 0
        self.status = None
        self.last_payload: bytes | None = None  # the last command as sent (for the recorder)

    def send(self, q, source_t_ns: int = 0, synergy=None, tracking_status: str = "tracking",
             names: list[str] | None = None, sample_t_ns: int = 0) -> int:
        """Publish one command; returns its sequence number.

        ``sample_t_ns``: the time the posture ``q`` refers to (the retargeter's clock, wall time in ns),
        written as the JointStates timestamp, for latency figures and logs; the robot judges speed on its
        own clock and never trusts it.
        """
        now = time.time_ns()
        cmd = JointCommand(seq=self.seq, source_t_ns=int(source_t_ns or now), sent_t_ns=now, hand=self.hand,
                           tracking_status=tracking_status, sender=self.name, epoch=self.epoch,
                           takeover=self.takeover)
        cmd.joints.CopyFrom(joint_states(names or self.joint_names, np.asarray(q, dtype=float),
                                         int(sample_t_ns or now)))
        if synergy is not None:
            cmd.synergy.extend(float(x) for x in synergy)
        self.last_payload = cmd.SerializeToString()
        self.pub.put(self.last_payload)
        self.seq += 1
        return self.seq - 1

    def send_raw(self, payload: bytes) -> None:
        self.pub.put(payload)

    def poll_status(self) -> bytes | None:
        """The robot status that arrived since the last poll (serialized), or None; the decoded
        latest one stays in ``status``."""
        s = self.status_sub.try_recv()
        if s is None:
            return None
        payload = s.payload.to_bytes()
        try:
            self.status = decode(RobotStatus, payload)
        except InvalidMessage:
            return None
        return payload

    def latest_status(self):
        """The latest robot status received (decoded), or None before the first."""
        self.poll_status()
        return self.status

    def robot_info(self, timeout: float = 2.0, samples: bool = False) -> dict | None:
        """The robot bridge's configuration and status (``samples``: with every latency sample)."""
        key = self.bus.info_key(self.hand) + ("?samples" if samples else "")
        for reply in self.session.get(key, timeout=timeout):
            if reply.ok is not None:
                return json.loads(reply.ok.payload.to_bytes())
        return None

    def robot_ready(self) -> bool:
        """The robot is alive and this publisher's commands reach its subscriber. (A liveliness
        reply can arrive before the robot's subscriber is declared to this session: commands put in
        between would go nowhere.)"""
        return self.pub.matching_status.matching and self.robot_alive()

    def robot_alive(self) -> bool:
        replies = self.session.liveliness().get(self.bus.alive_key(f"robot/{self.hand}"), timeout=1.0)
        return any(r.ok is not None for r in replies)

    def close(self) -> None:
        if self.token is not None:
            self.token.undeclare()
        if self._own:
            self.session.close()
