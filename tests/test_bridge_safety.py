"""The robot bridge against careless and hostile senders, on a simulated clock: the bridge's own
judgement (``RobotBridge.handle`` for each command as it arrives, ``servo_tick`` at 100 Hz) with the
simulated hand, so each case is exact and repeatable. The same code runs behind Zenoh in
``teleop robot`` (tests/test_bridge.py)."""
from __future__ import annotations

import numpy as np
import pytest

from retarget.robot_hand import RobotHand, RobotHandConfig
from teleop.bridge_sim import Clock
from teleop.bridge_sim import SimulatedBridge as Rig
from teleop.drivers import DriverFault
from teleop.drivers.base import SimDriver
from teleop.robot_bridge import SafetyConfig
from tracker.paths import REPO_ROOT

HAND = REPO_ROOT / "configs" / "hands" / "default.yaml"


@pytest.fixture(scope="module")
def hand():
    return RobotHand(RobotHandConfig.load(HAND))


def _far(hand, q0, amount=1.9):
    """A posture up to ``amount`` rad away from q0 (as far as the limits allow, at least 1.5 rad for
    the jump cases) on the joint with the widest range."""
    j = int(np.argmax(hand.upper - hand.lower))
    q = q0.copy()
    up, down = hand.upper[j] - q0[j], q0[j] - hand.lower[j]
    q[j] = q0[j] + min(amount, up) if up >= down else q0[j] - min(amount, down)
    assert abs(q[j] - q0[j]) >= min(amount, 1.5)
    return q, j


def _near_lower(hand):
    j = int(np.argmax(hand.upper - hand.lower))
    q = hand.safe.copy()
    q[j] = hand.lower[j] + 0.05
    return q


def test_the_watchdog_goes_stale_at_the_first_tick_past_the_timeout(hand):
    rig = Rig(hand)
    q0 = hand.safe.copy()
    rig.run(0.5, lambda t: rig.cmd(q0))
    assert rig.bridge.state == "ok"
    t_last = rig.bridge.last_cmd_time
    timeout = rig.bridge.cfg.timeout_ms / 1000
    states = []
    while rig.clock.t < t_last + timeout + 0.1:
        rig.run(0.01)  # one servo tick (100 Hz)
        states.append((rig.clock.t, rig.bridge.state))
    first_stale = next(t for t, st in states if st == "stale")
    assert all(st == "ok" for t, st in states if t < first_stale)
    # the tick that saw the silence pass the timeout ran at first_stale - 0.01
    assert t_last + timeout <= first_stale - 0.01 + 1e-9 <= t_last + timeout + 0.01 + 1e-9, (first_stale, t_last)
    assert "no command for" in rig.bridge.reason


def test_a_jump_after_a_silence_moves_at_the_resume_speed(hand):
    rig = Rig(hand)
    q0 = _near_lower(hand)
    rig.run(1.5, lambda t: rig.cmd(q0))  # settle on q0
    assert rig.bridge.state == "ok" and np.abs(rig.driver.read() - q0).max() < 0.05
    rig.run(0.3)  # silence (the old check divided the jump by these 0.3 s of sender time)
    assert rig.bridge.state == "stale"
    q1, j = _far(hand, q0)
    t_resume = rig.clock.t
    assert rig.send(rig.cmd(q1)) == ""  # accepted: a resume, not a jump
    rig.run(0.5, lambda t: rig.cmd(q1))
    v = rig.applied_speeds(since=t_resume)
    assert v.max() <= rig.bridge.cfg.resume_speed + 1e-6, v.max()
    assert rig.bridge.guard.ticks_over_limit == 0
    # it moves: half a second at 1 rad/s is half a radian, not the whole 1.9 rad step
    moved = abs(rig.driver.read()[j] - q0[j])
    assert 0.3 < moved < 0.6, moved


def test_a_timestamp_forged_ten_seconds_ahead_earns_nothing(hand):
    for policy in ("ramp", "reject"):
        rig = Rig(hand, jump=policy)
        q0 = _near_lower(hand)
        rig.run(1.5, lambda t: rig.cmd(q0))
        q1, _ = _far(hand, q0)
        t_jump = rig.clock.t
        reason = rig.send(rig.cmd(q1, sample_t=rig.clock.t + 10.0))  # "10 s later": the old dt
        if policy == "reject":
            assert reason == "too_fast" and rig.bridge.rejected["too_fast"] == 1
        else:
            assert reason == "" and rig.bridge.ramped == 1
        rig.run(0.3, lambda t: rig.cmd(q1 if policy == "ramp" else q0))
        v = rig.applied_speeds(since=t_jump)
        assert v.max() <= rig.bridge.cfg.max_velocity + 1e-6, (policy, v.max())
        assert rig.bridge.guard.ticks_over_limit == 0


def test_a_smooth_stream_is_neither_ramped_nor_rejected(hand):
    rig = Rig(hand, jump="reject")
    q0 = _near_lower(hand)
    j = int(np.argmax(hand.upper - hand.lower))

    def stream(t):  # 2 rad/s of finger motion, well under the 8 rad/s limit
        q = q0.copy()
        q[j] = q0[j] + 0.4 * (1 - np.cos(5.0 * (t - 100.0)))
        return rig.cmd(q)

    rig.run(3.0, stream)
    assert rig.bridge.rejected == {} and rig.bridge.ramped == 0
    assert rig.bridge.accepted == pytest.approx(90, abs=2)


def test_the_first_command_of_a_new_sender_starts_where_the_hand_is(hand):
    rig = Rig(hand)
    q0 = _near_lower(hand)
    rig.run(1.0, lambda t: rig.cmd(q0, sender="a", epoch=1))
    rig.bridge.arbiter.gone.add(("a", 1))  # its liveliness token vanished (SIGKILL)
    rig.run(0.05)
    assert rig.bridge.state == "stale" and rig.bridge.reason == "sender gone"
    q1, _ = _far(hand, q0)
    t_new = rig.clock.t
    assert rig.send(rig.cmd(q1, sender="a", epoch=2)) == ""  # the restarted sender: a new epoch
    rig.run(0.4, lambda t: rig.cmd(q1, sender="a", epoch=2))
    first = next(q for t, q in rig.applied if t >= t_new)
    assert np.abs(first - q0).max() < 0.05  # from the measured position, no step
    assert rig.applied_speeds(since=t_new).max() <= rig.bridge.cfg.resume_speed + 1e-6
    assert rig.bridge.arbiter.handovers == 1


def test_safe_mode_parks_then_resumes_from_where_the_hand_is(hand):
    rig = Rig(hand, safe="safe", safe_speed=0.5)
    q0 = hand.safe.copy()
    q0, j = _far(hand, q0, 0.6)
    rig.run(2.0, lambda t: rig.cmd(q0))
    assert np.abs(rig.driver.read() - q0).max() < 0.05
    t_stale = rig.clock.t
    rig.run(2.0)  # silence: to the safe posture at 0.5 rad/s (0.6 rad: 1.2 s), then torque off
    assert rig.bridge.state == "stale"
    assert rig.applied_speeds(since=t_stale).max() <= 0.5 + 1e-6
    assert np.abs(rig.driver.read() - hand.safe).max() < 0.02
    assert rig.bridge.torque is False and rig.driver.enabled is False
    # the sender comes back with q0 again: measured from where the servo is (the safe posture),
    # not from the last command (q0, the old check's reference: no motion there, the step then)
    t_back = rig.clock.t
    rig.run(0.3, lambda t: rig.cmd(q0))
    assert rig.bridge.torque is True and rig.driver.enabled is True
    first = next(q for t, q in rig.applied if t >= t_back)
    assert np.abs(first - hand.safe).max() < 0.05
    assert rig.applied_speeds(since=t_back).max() <= rig.bridge.cfg.resume_speed + 1e-6


def test_a_forged_huge_sequence_number_locks_nobody_out(hand):
    rig = Rig(hand)
    q0 = _near_lower(hand)
    rig.run(0.5, lambda t: rig.cmd(q0))
    missed = rig.bridge.missed
    # the same identity and epoch as the real sender (no authentication on this bus)
    assert rig.send(rig.cmd(q0, seq=2 ** 63)) == "sequence_jump"
    rig.seq[("pipeline", 1)] = rig.bridge.arbiter.last_seq[("pipeline", 1)]  # the real sender goes on
    assert rig.send(rig.cmd(q0)) == ""  # recovered within one command
    assert rig.bridge.missed == missed  # nothing counted as missed for a command that was rejected
    # another identity with a huge number: not the active sender, touches nothing
    assert rig.send(rig.cmd(q0, sender="mallory", epoch=7, seq=2 ** 63)) == "not_active_sender"
    assert rig.send(rig.cmd(q0)) == ""


def test_old_sequence_numbers_are_rejected(hand):
    rig = Rig(hand)
    q0 = _near_lower(hand)
    rig.run(0.3, lambda t: rig.cmd(q0))
    last = rig.bridge.arbiter.last_seq[("pipeline", 1)]
    assert rig.send(rig.cmd(q0, seq=last)) == "old_sequence"
    assert rig.send(rig.cmd(q0, seq=last - 3)) == "old_sequence"
    assert rig.bridge.rejected["old_sequence"] == 2


def test_a_real_outage_longer_than_the_sequence_gap_is_taken_up_again(hand):
    rig = Rig(hand, max_sequence_gap=30)
    q0 = _near_lower(hand)
    rig.run(0.3, lambda t: rig.cmd(q0))
    last = rig.bridge.arbiter.last_seq[("pipeline", 1)]
    rig.run(1.0)  # 100 commands lost on the way: the bridge hears nothing for a second
    assert rig.send(rig.cmd(q0, seq=last + 100)) == ""  # after a silence, the leap is the stream
    assert rig.send(rig.cmd(q0, seq=last + 101)) == ""
    assert rig.bridge.missed == 99


def test_forged_numbers_in_a_row_or_inside_the_gap_lock_nobody_out(hand):
    rig = Rig(hand, max_sequence_gap=30)
    q0 = _near_lower(hand)
    rig.run(0.3, lambda t: rig.cmd(q0))
    key = ("pipeline", 1)
    # two forged numbers in a row beyond the gap, while the real stream is live: neither believed
    assert rig.send(rig.cmd(q0, seq=2 ** 63)) == "sequence_jump"
    assert rig.send(rig.cmd(q0, seq=2 ** 63 + 1)) == "sequence_jump"
    rig.seq[key] = rig.bridge.arbiter.last_seq[key]
    assert rig.send(rig.cmd(q0)) == ""
    # one forged number inside the gap is accepted, but the real stream goes on at once
    real = rig.bridge.arbiter.last_seq[key]
    assert rig.send(rig.cmd(q0, seq=real + 30)) == ""
    assert rig.send(rig.cmd(q0, seq=real + 1)) == ""  # recovered within one command
    assert rig.send(rig.cmd(q0, seq=real + 2)) == ""
    assert rig.bridge.arbiter.recovered == 1


def test_a_command_without_a_sender_name_is_refused(hand):
    rig = Rig(hand)
    assert rig.send(rig.cmd(_near_lower(hand), sender="", epoch=0)) == "no_sender"


def test_one_sender_at_a_time_and_an_explicit_takeover(hand):
    rig = Rig(hand)
    qa = _near_lower(hand)
    qb = qa.copy()
    qb[0] = min(qa[0] + 0.05, hand.upper[0])
    rig.run(0.5, lambda t: rig.cmd(qa, sender="a"))
    assert rig.send(rig.cmd(qb, sender="b", epoch=5)) == "not_active_sender"  # no interleaving
    assert rig.bridge.arbiter.active == ("a", 1)
    assert rig.send(rig.cmd(qb, sender="b", epoch=5, takeover=True)) == ""
    assert rig.bridge.arbiter.active == ("b", 5) and rig.bridge.arbiter.takeovers == 1
    assert rig.send(rig.cmd(qa, sender="a")) == "not_active_sender"  # now a is the one kept out
    # b goes silent beyond the watchdog: a may come back without a takeover (and resumes slowly)
    rig.run(0.3)
    assert rig.send(rig.cmd(qa, sender="a")) == ""
    assert rig.bridge.arbiter.active == ("a", 1) and rig.bridge.arbiter.handovers == 1


class _DyingDriver(SimDriver):
    """A simulated hand that stops answering after ``n`` reads."""

    def __init__(self, hand, clock, n: int) -> None:
        super().__init__(hand, clock=clock)
        self.left = n
        self.disabled = 0

    def read(self):
        self.left -= 1
        if self.left < 0:
            raise DriverFault("no status packet from id 3 (COMM_RX_TIMEOUT)")
        return super().read()

    def disable(self):
        self.disabled += 1
        super().disable()


def test_a_driver_that_stops_answering_faults_and_switches_torque_off(hand):
    clock = Clock()
    drv = _DyingDriver(hand, clock, n=20)
    rig = Rig(hand, driver=drv, clock=clock)
    q0 = _near_lower(hand)
    rig.run(0.5, lambda t: rig.cmd(q0))
    assert rig.bridge.state == "fault" and "COMM_RX_TIMEOUT" in rig.bridge.reason
    assert drv.disabled >= 1 and rig.bridge.torque is False
    assert rig.send(rig.cmd(q0)) == "fault"
    info = rig.bridge.info()
    assert info["state"] == "fault" and info["fault"] and info["rejected"]["fault"] >= 1


def test_bad_safety_settings_are_refused():
    for kw in ({"safe": "maybe"}, {"jump": "clip"}, {"max_velocity": 0}, {"resume_speed": -1},
               {"max_sequence_gap": 0}):
        with pytest.raises(ValueError):
            SafetyConfig(**kw)


def test_a_takeover_during_motion_does_not_step_the_target(hand):
    """A moves the hand fast; B takes over mid-motion: the target goes on from where it was, at
    the resume speed, instead of jumping back to the lagging measured position."""
    rig = Rig(hand)
    q0 = _near_lower(hand)
    j = int(np.argmax(hand.upper - hand.lower))

    def moving(t):  # 6 rad/s on one joint, under the 8 rad/s limit
        q = q0.copy()
        q[j] = q0[j] + 0.9 * (1 - np.cos(6.67 * (t - 100.0))) / 2
        return rig.cmd(q, sender="a")

    rig.run(1.0, moving)
    rig.run(0.2, moving)
    t_take = rig.clock.t
    reanchors = rig.bridge.guard.reanchors
    q1 = rig.bridge.guard.applied.copy()
    assert rig.send(rig.cmd(q1, sender="b", epoch=9, takeover=True)) == ""
    rig.run(0.5, lambda t: rig.cmd(q1, sender="b", epoch=9, takeover=True))
    assert rig.bridge.guard.reanchors == reanchors  # the hand was near the target: no re-anchoring
    pts = [(t, q) for t, q in rig.applied if t >= t_take - 0.02]
    v = [np.max(np.abs(b - a)) / (tb - ta) for (ta, a), (tb, b) in zip(pts, pts[1:])]
    assert max(v) <= rig.bridge.cfg.max_velocity + 1e-6


def test_two_senders_asking_for_takeovers_do_not_fight(hand):
    rig = Rig(hand)
    qa = _near_lower(hand)
    qb = qa.copy()
    qb[0] = min(qa[0] + 0.2, hand.upper[0])

    def both(t):
        rig.send(rig.cmd(qa, sender="a", takeover=True))
        rig.send(rig.cmd(qb, sender="b", epoch=2, takeover=True))
        return None

    rig.run(2.0, both)
    assert rig.bridge.arbiter.takeovers <= 2  # each run takes over once, then waits its turn
    assert rig.bridge.rejected["not_active_sender"] >= 55


def test_teleop_robot_names_a_bad_safety_setting(caplog):
    from teleop.cli import main

    assert main(["robot", "--max-velocity", "-1", "--seconds", "0.1"]) == 2
    assert "max_velocity must be > 0, got -1.0" in caplog.text
