"""Real Zenoh sessions across two processes: the robot bridge as its own process, senders here
(and one in a process of its own, to be killed)."""
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from retarget.robot_hand import RobotHand, RobotHandConfig
from teleop.bus import BusConfig
from teleop.command_sender import CommandSender
from teleop.pipeline import commands_received
from tracker.paths import REPO_ROOT

HAND = REPO_ROOT / "configs" / "hands" / "default.yaml"


def _start_bridge(timeout_ms: int):
    from teleop.pipeline import BridgeProcess, wait_for_robot

    bp = BridgeProcess(HAND, BusConfig(session="test"), timeout_ms=timeout_ms)
    bus = BusConfig(connect=[bp.endpoint], session="test")
    hand = RobotHand(RobotHandConfig.load(HAND))
    # the tests' own sender holds no liveliness token, so that a killed child sender is the only one
    sender = CommandSender(bus, hand.name, hand.actuated, name="tests", liveliness=False)
    wait_for_robot(sender, bp)
    return bp, bus, hand, sender, bp.endpoint


def _stop_bridge(b) -> None:
    bp, _, _, sender, _ = b
    sender.close()
    bp.stop()


@pytest.fixture(scope="module")
def bridge():
    b = _start_bridge(200)
    yield b
    _stop_bridge(b)


def _wait_status(sender, pred, timeout=2.0):
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout:
        st = sender.latest_status()
        if st is not None and pred(st):
            return st, time.monotonic() - t0
        time.sleep(0.005)
    return None, timeout


def test_good_commands_arrive_in_order(bridge):
    from teleop.pipeline import await_delivery

    _, _, hand, sender, _ = bridge
    before = sender.robot_info()
    q = hand.safe.copy()
    sent = 0
    for k in range(20):
        q = hand.clamp(q + 0.005)
        sender.send(q)
        sent += 1
        time.sleep(0.01)
    # the simulated servo follows: the last posture, held (re-sent, as a live sender would, so that
    # a stall of this machine cannot let the watchdog's 200 ms run out), is reached
    deadline, st = time.monotonic() + 5.0, None
    while time.monotonic() < deadline:
        st = sender.latest_status()
        if st is not None and st.state == "ok" and st.last_seq == sender.seq - 1 and \
                np.abs(np.array([j.position for j in st.measured.joints]) - q).max() < 0.05:
            break
        sender.send(q)
        sent += 1
        time.sleep(0.02)
    else:
        pytest.fail(f"the servo did not reach the last command: {st}")
    info = await_delivery(sender, commands_received(before) + sent, timeout_s=5.0)
    assert info["accepted"] - before["accepted"] == sent  # all of them, none out of order
    assert info["rejected"] == before["rejected"] and info["missed"] == before["missed"]


def test_a_burst_of_commands_is_not_dropped(bridge):
    """After the tracker's first-frame initialisation the queued frames go out back to back. With
    Zenoh's defaults for REAL_TIME + DROP (one batch, 1 ms) a burst of 200 lost 55; the bus config's
    queue of 4 batches and 5 ms wait must carry a burst of 100 whole (conftest.assert_delivered)."""
    _, _, hand, sender, _ = bridge
    before = sender.robot_info()
    for _ in range(100):
        sender.send(hand.safe)  # the same posture: the velocity check has nothing to object to
    from teleop.pipeline import await_delivery

    from tests.conftest import assert_delivered

    info = await_delivery(sender, commands_received(before) + 100, timeout_s=5.0)
    # whole, but for one lost where this machine starved the link of CPU (see assert_delivered);
    # the defaults' queue lost 55 of 200
    assert_delivered(100, info["accepted"] - before["accepted"])
    assert info["rejected"] == before["rejected"]


def test_bad_commands_are_rejected_and_counted(bridge):
    _, _, hand, sender, _ = bridge
    before = sender.robot_info()
    q = hand.safe.copy()
    bad_nan = q.copy()
    bad_nan[3] = np.nan
    bad_lim = q.copy()
    bad_lim[5] = hand.upper[5] + 0.5
    for kind in range(5):
        sender.send(q)
        time.sleep(0.01)
        if kind == 0:
            sender.send(bad_nan)
        elif kind == 1:
            sender.send(bad_lim)
        elif kind == 2:
            sender.send(q, names=[n + "_x" for n in hand.actuated])
        elif kind == 3:
            sender.send(q[:-1], names=hand.actuated[:-1])
        else:
            sender.send_raw(b"\x07not a protobuf\xff\xff")
        time.sleep(0.01)
    sender.send(q)
    from teleop.pipeline import await_delivery

    after = await_delivery(sender, commands_received(before) + 11, timeout_s=5.0)  # 6 good, 5 bad
    assert after["accepted"] - before["accepted"] == 6  # the good ones keep flowing
    for reason in ("not_finite", "out_of_limits", "wrong_names", "wrong_length", "garbled"):
        assert after["rejected"].get(reason, 0) - before["rejected"].get(reason, 0) == 1, (reason, after)


def test_watchdog_fires_on_silence(bridge):
    """Commands stop → stale, for silence (its status reason says how long by the bridge's own
    clock), and the stale status reaches us; a good command resumes. The exact moment (the first
    servo tick past the timeout) is tested on a simulated clock in tests/test_bridge_safety.py;
    here, across processes, the bounds only rule out a watchdog that waits far too long (a stall of
    this 2-core machine delays the bridge's thread by tens, once 320, of ms)."""
    import re

    _, _, hand, sender, _ = bridge
    own, observed = [], []
    for k in range(3):
        sender.send(hand.clamp(hand.safe + 0.001 * k))
        t_last = time.monotonic()  # silence starts with the last command sent
        st, _ = _wait_status(sender, lambda s: s.state == "ok")
        assert st is not None
        st, _ = _wait_status(sender, lambda s: s.state == "stale", timeout=5.0)
        observed.append(time.monotonic() - t_last)
        assert st is not None and "no command" in st.reason, st
        own.append(float(re.search(r"no command for (\d+) ms", st.reason).group(1)) / 1000)
    assert all(t >= 0.2 for t in own + observed)
    assert np.median(own) < 0.2 + 0.3, own
    assert np.median(observed) < 0.2 + 0.8, observed
    sender.send(hand.clamp(hand.safe + 0.01))  # a good command resumes
    st, _ = _wait_status(sender, lambda s: s.state == "ok")
    assert st is not None


@pytest.fixture()
def patient_bridge():
    """A bridge whose silence timeout (5 s) cannot beat a lost liveliness token to the stale state."""
    b = _start_bridge(5000)
    yield b
    _stop_bridge(b)


def test_killed_sender_is_noticed_and_a_restarted_one_is_accepted(patient_bridge):
    _, bus, hand, sender, endpoint = patient_bridge
    code = (
        "import time, numpy as np\n"
        "from teleop.bus import BusConfig\n"
        "from teleop.command_sender import CommandSender\n"
        "from retarget.robot_hand import RobotHand, RobotHandConfig\n"
        f"h = RobotHand(RobotHandConfig.load({str(HAND)!r}))\n"
        f"s = CommandSender(BusConfig(connect=[{endpoint!r}], session='test'), h.name, h.actuated, name='child')\n"
        "print('ready', flush=True)\n"
        "while True:\n"
        "    s.send(h.safe); time.sleep(0.02)\n"
    )
    for attempt in range(2):  # the second run is the restarted sender
        child = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True, cwd=str(REPO_ROOT))
        assert child.stdout.readline().strip() == "ready"
        time.sleep(0.5)
        st, _ = _wait_status(sender, lambda s: s.state == "ok")
        assert st is not None, "the sender's commands were not accepted"
        os.kill(child.pid, signal.SIGKILL)
        child.wait()
        st, dt = _wait_status(sender, lambda s: s.state == "stale", timeout=4.0)
        assert st is not None and st.reason == "sender gone", st  # liveliness, not the silence timeout
        assert dt < 2.0  # well inside the 5 s silence timeout
    assert sender.robot_info()["state"] == "stale"


def test_bus_config_errors_name_the_file_and_field(tmp_path):
    from tracker.errors import InputError

    p = tmp_path / "bus.yaml"
    for text, match in (("mode: mesh\n", "field 'mode'"),
                        ("listen: tcp/127.0.0.1:7447\n", "field 'listen'"),
                        ("mode: peer\ncolour: red\n", r"unknown key\(s\) \['colour'\]"),
                        ("mode: peer\nrealtime_queue: four\n", "field 'realtime_queue' must be a positive integer"),
                        ("mode: peer\ndrop_wait_us: -5\n", "field 'drop_wait_us'")):
        p.write_text(text)
        with pytest.raises(InputError, match=match):
            BusConfig.load(p)
    p.write_text("mode: client\nconnect: [tcp/10.0.0.2:7447]\nsession: lab\n")
    cfg = BusConfig.load(p)
    assert cfg.command_key("h") == "teleop/lab/robot/h/command"
