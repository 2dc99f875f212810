"""Benchmark: the robot bridge against careless and hostile senders. One JSON line per attack with
the counts that matter: commands applied beyond the velocity limit (must be 0), the fastest the
applied target moved, how the bridge judged the commands, and whether the real sender got through.

The motion attacks run on a simulated clock (``teleop.bridge_sim``: exact and repeatable); the
access-control attack runs over real Zenoh sessions (TLS with client certificates and the bus
config's ACL, certificates from scripts/make-test-certs.sh; skipped without openssl).

Run: .venv/bin/python benchmarks/bad_senders.py
"""
from __future__ import annotations

import sys
from pathlib import Path

# benchmarks/retarget.py would shadow the `retarget` package: keep this folder off the path
sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != Path(__file__).resolve().parent]

import json  # noqa: E402
import shutil  # noqa: E402
import subprocess  # noqa: E402
import tempfile  # noqa: E402
import threading  # noqa: E402
import time  # noqa: E402

import numpy as np  # noqa: E402

from retarget.robot_hand import RobotHand, RobotHandConfig  # noqa: E402
from teleop.bridge_sim import SimulatedBridge  # noqa: E402
from tracker.paths import REPO_ROOT  # noqa: E402

HAND = REPO_ROOT / "configs" / "hands" / "default.yaml"


def _postures(hand):
    j = int(np.argmax(hand.upper - hand.lower))
    q0 = hand.safe.copy()
    q0[j] = hand.lower[j] + 0.05
    q1 = q0.copy()
    q1[j] = hand.upper[j] - 0.05  # a full-range jump (1.8 rad on the default hand)
    return q0, q1, j


def _mark(rig: SimulatedBridge) -> float:
    """The attack starts now: the fastest applied motion is measured from here (the guard's own
    figure, which leaves out re-anchoring the target on the measured position after a resume)."""
    rig.bridge.guard.max_velocity_seen = 0.0
    return rig.clock.t


def _line(name: str, rig: SimulatedBridge, t_from: float, extra: dict) -> dict:
    b = rig.bridge
    return {"bench": "bad_senders", "attack": name, "jump_policy": b.cfg.jump,
            "applied_over_limit": int(b.guard.ticks_over_limit),
            "applied_velocity_max_rad_s": round(b.guard.max_velocity_seen, 4),
            "velocity_limit_rad_s": b.cfg.max_velocity, "resume_speed_rad_s": b.cfg.resume_speed,
            "accepted": b.accepted, "ramped": b.ramped, "rejected": dict(b.rejected), **extra}


def motion_attacks(hand) -> list[dict]:
    out = []
    q0, q1, j = _postures(hand)
    for policy in ("ramp", "reject"):
        # 1. a full-range jump after a 0.3 s silence (the old check divided it by the sender's 0.3 s)
        rig = SimulatedBridge(hand, jump=policy)
        rig.run(1.5, lambda t: rig.cmd(q0))
        rig.run(0.3)
        t = _mark(rig)
        rig.run(1.0, lambda t: rig.cmd(q1))
        out.append(_line("jump_after_silence", rig, t, {"silence_s": 0.3, "jump_rad": round(float(q1[j] - q0[j]), 3)}))
        # 2. the same jump with a timestamp forged 10 s ahead, no silence
        rig = SimulatedBridge(hand, jump=policy)
        rig.run(1.5, lambda t: rig.cmd(q0))
        t = _mark(rig)
        rig.send(rig.cmd(q1, sample_t=rig.clock.t + 10.0))
        rig.run(1.0, lambda t: rig.cmd(q1))
        out.append(_line("forged_timestamp", rig, t, {"forged_ahead_s": 10.0}))
        # 3. a sender that restarts (new epoch) far from where the hand is
        rig = SimulatedBridge(hand, jump=policy)
        rig.run(1.0, lambda t: rig.cmd(q0, sender="a", epoch=1))
        rig.bridge.arbiter.gone.add(("a", 1))
        t = _mark(rig)
        rig.run(1.0, lambda t: rig.cmd(q1, sender="a", epoch=2))
        first = next(q for tt, q in rig.applied if tt >= t)
        out.append(_line("reconnect_far_away", rig, t, {"first_step_from_measured_rad": round(float(np.max(np.abs(first - q0))), 4)}))
        # 4. --safe safe: park, torque off, come back
        rig = SimulatedBridge(hand, jump=policy, safe="safe")
        rig.run(1.5, lambda t: rig.cmd(q1))
        t = _mark(rig)
        rig.run(4.0)
        parked = bool(not rig.bridge.torque)
        rig.run(1.0, lambda t: rig.cmd(q1))
        out.append(_line("safe_mode_resume", rig, t, {"parked_with_torque_off": parked}))
    # 5. forged sequence numbers (the real sender's identity and epoch): one huge, two huge in a
    # row, one inside the gap; after each, how many commands until the real sender is accepted again
    key = ("pipeline", 1)
    for label, forged_seqs in (("huge", [2 ** 63]), ("huge_twice", [2 ** 63, 2 ** 63 + 1]), ("inside_gap", [None])):
        rig = SimulatedBridge(hand)
        rig.run(0.5, lambda t: rig.cmd(q0))
        real = rig.bridge.arbiter.last_seq[key]
        verdicts = [rig.send(rig.cmd(q1, seq=s if s is not None else real + rig.bridge.cfg.max_sequence_gap))
                    for s in forged_seqs]
        rig.seq[key] = real
        recovered = next((k for k in range(1, 11) if rig.send(rig.cmd(q0)) == ""), None)
        out.append(_line(f"forged_sequence_{label}", rig, 0.0, {"forged_verdicts": verdicts,
                                                                  "real_sender_recovered_after_commands": recovered,
                                                                  "missed": rig.bridge.missed}))
    # 5b. a takeover while the hand moves fast: the target must go on, not jump back to the hand
    rig = SimulatedBridge(hand)

    def moving(t):
        q = q0.copy()
        q[j] = q0[j] + 0.9 * (1 - np.cos(6.67 * (t - 100.0))) / 2  # up to 6 rad/s
        return rig.cmd(q, sender="a")

    rig.run(1.2, moving)
    t = _mark(rig)
    here = rig.bridge.guard.applied.copy()
    reanchors = rig.bridge.guard.reanchors
    rig.run(0.5, lambda t: rig.cmd(here, sender="b", epoch=9, takeover=True))
    out.append(_line("takeover_during_motion", rig, t, {"reanchors": rig.bridge.guard.reanchors - reanchors,
                                                        "takeovers": rig.bridge.arbiter.takeovers}))
    # 6. a second pipeline interleaving with the first
    rig = SimulatedBridge(hand)
    got = {"a": 0, "b": 0}

    def both(t):
        for who, q in (("a", q0), ("b", q1)):
            got[who] += rig.send(rig.cmd(q, sender=who)) == ""
        return None

    rig.run(2.0, both)
    t = _mark(rig)
    taken = rig.send(rig.cmd(q1, sender="b", takeover=True))
    rig.run(1.0, lambda t: rig.cmd(q1, sender="b", takeover=True))
    out.append(_line("two_senders", rig, t, {"accepted_first": got["a"], "accepted_second": got["b"],
                                             "takeover": taken == "", "takeovers": rig.bridge.arbiter.takeovers}))
    return out


def access_attack() -> dict:
    """An unauthorised session (a certificate of the right authority, no role; and one of another
    authority) against a bridge with mTLS and the ACL: commands that reach the servo, and how far it moved."""
    import yaml

    from teleop.bus import BusConfig, free_port
    from teleop.command_sender import CommandSender
    from teleop.robot_bridge import RobotBridge, SafetyConfig

    if shutil.which("openssl") is None:
        return {"bench": "bad_senders", "attack": "unauthorised_session", "skipped": "openssl not found"}
    hand = RobotHand(RobotHandConfig.load(HAND))
    tmp = Path(tempfile.mkdtemp(prefix="bad-senders-"))
    script = REPO_ROOT / "scripts" / "make-test-certs.sh"
    subprocess.run(["bash", str(script), str(tmp / "ca"), "robot", "pipeline", "intruder"], check=True, capture_output=True)
    subprocess.run(["bash", str(script), str(tmp / "other"), "pipeline"], check=True, capture_output=True)
    endpoint = f"tls/127.0.0.1:{free_port()}"

    def bus(name, d, listen=False, acl=None):
        side = "listen" if listen else "connect"
        doc = {"mode": "peer", side: [endpoint], "session": "bad",
               "tls": {"root_ca_certificate": str(d / "ca.pem"), f"{side}_certificate": str(d / f"{name}.pem"),
                       f"{side}_private_key": str(d / f"{name}.key"), "enable_mtls": True,
                       **({} if listen else {"verify_name_on_connect": False})}}
        if acl:
            doc["acl"] = acl
        p = tmp / f"{name}-{d.name}.yaml"
        p.write_text(yaml.safe_dump(doc))
        return BusConfig.load(p)

    bridge = RobotBridge(HAND, bus("robot", tmp / "ca", listen=True, acl={"pipelines": ["pipeline"]}),
                         SafetyConfig(timeout_ms=200))
    stop = threading.Event()
    th = threading.Thread(target=bridge.run, args=(stop,), daemon=True)
    th.start()
    results = {}
    try:
        pipeline = CommandSender(bus("pipeline", tmp / "ca"), hand.name, hand.actuated, name="pipeline")
        t0 = time.monotonic()
        while not pipeline.robot_ready() and time.monotonic() - t0 < 20:
            time.sleep(0.05)
        for _ in range(10):
            pipeline.send(hand.safe)
            time.sleep(0.02)
        time.sleep(0.3)
        q0, q1, j = _postures(hand)
        for who, d in (("intruder", tmp / "ca"), ("pipeline", tmp / "other")):
            before = bridge.info()
            applied0 = bridge.guard.applied.copy()
            bad = CommandSender(bus(who, d), hand.name, hand.actuated, name=f"bad-{who}", takeover=True)
            time.sleep(1.0)
            for _ in range(30):
                bad.send(q1)
                time.sleep(1 / 30)
            time.sleep(0.3)
            after = bridge.info()
            results["other_authority" if d.name == "other" else "no_role"] = {
                "commands_sent": 30, "reached_the_bridge": after["accepted"] - before["accepted"] +
                sum(after["rejected"].values()) - sum(before["rejected"].values()),
                "moved_rad": round(float(np.max(np.abs(bridge.guard.applied - applied0))), 6)}
            bad.close()
        authorised = bridge.info()["accepted"]
        pipeline.close()
    finally:
        stop.set()
        th.join(timeout=5)
        shutil.rmtree(tmp, ignore_errors=True)
    return {"bench": "bad_senders", "attack": "unauthorised_session", "transport": "tls (mTLS) + acl",
            "authorised_accepted": authorised, **results}


def main() -> None:
    hand = RobotHand(RobotHandConfig.load(HAND))
    for line in motion_attacks(hand):
        print(json.dumps(line))
    print(json.dumps(access_attack()))


if __name__ == "__main__":
    main()
