"""The robot bridge driving real hand drivers against their protocol-level simulators, commanded
over a real Zenoh session: the hand follows the commands at the bridge's speed limit, and a device
that stops answering takes the bridge to ``fault`` with torque off."""
from __future__ import annotations

import threading
import time

import numpy as np
import pytest

from retarget.robot_hand import RobotHand, RobotHandConfig
from teleop.bus import BusConfig, free_port
from teleop.command_sender import CommandSender
from teleop.robot_bridge import RobotBridge, SafetyConfig
from tracker.paths import REPO_ROOT

HAND = REPO_ROOT / "configs" / "hands" / "default.yaml"


@pytest.fixture(scope="module")
def hand():
    return RobotHand(RobotHandConfig.load(HAND))


def _dynamixel(hand):
    pytest.importorskip("dynamixel_sdk")
    from teleop.drivers import dynamixel_sim as ds
    from teleop.drivers.dynamixel import from_config

    from .test_driver_dynamixel import joint_map

    jm = joint_map(hand)
    sim = ds.DynamixelSim([v["id"] for v in jm.values()], tau=0.02, start=2048, keep=5000).start()
    drv = from_config(hand, {"port": sim.path, "baudrate": 3000000, "timeout_ms": 50, "retries": 2, "joints": jm},
                      "dxl.yaml")

    def torque_on():
        return all(sim.servo(v["id"]).torque for v in jm.values())

    ids = [v["id"] for v in jm.values()]

    def one_servo_goes_silent():  # the others still hear the torque-off
        sim.stop_answering([ids[2]])

    def torque_off_heard():
        return not any(sim.servo(i).torque for i in ids if i != ids[2])

    return sim, drv, one_servo_goes_silent, torque_on, sim.close, torque_off_heard


def _modbus(hand):
    pytest.importorskip("pymodbus")
    from teleop.drivers.modbus import from_config
    from teleop.drivers.modbus_sim import ModbusHandSim

    from .test_driver_modbus import ENABLE, options

    sim = ModbusHandSim(hand.n, enable=ENABLE, tau=0.02).start()
    drv = from_config(hand, options(hand, sim.port, registers={"enable": ENABLE}), "modbus.yaml")
    def torque_off_heard():
        return True  # the device answers nothing any more: only the bridge's side can be checked

    return sim, drv, sim.stop_answering, lambda: sim.enabled, sim.stop, torque_off_heard


@pytest.mark.parametrize("make", [_dynamixel, _modbus], ids=["dynamixel", "modbus"])
def test_the_bridge_drives_the_hand_and_faults_when_it_goes_silent(hand, make):
    sim, drv, silence, torque_on, close_sim, torque_off_heard = make(hand)
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    bus = BusConfig(listen=[endpoint], session="drv")
    # a long silence timeout: a stall of this machine must not make the bridge stale mid-ramp
    bridge = RobotBridge(HAND, bus, SafetyConfig(max_velocity=2.0, resume_speed=1.0, timeout_ms=5000), driver=drv)
    stop = threading.Event()
    th = threading.Thread(target=bridge.run, args=(stop,), daemon=True)
    th.start()
    sender = CommandSender(BusConfig(connect=[endpoint], session="drv"), hand.name, hand.actuated, name="t")
    try:
        t0 = time.monotonic()
        while not sender.robot_ready():
            assert time.monotonic() - t0 < 20 and th.is_alive(), bridge.info()
            time.sleep(0.05)
        assert torque_on()  # the bridge enabled the hand at start
        j = 1
        target = hand.safe.copy()
        target[j] = hand.safe[j] + 0.4
        start = bridge.measured.copy()  # where the device stood at power-up
        ramp_s = float(np.max(np.abs(target - start))) / 1.0  # the resume speed
        t_start = time.monotonic()
        # the ramp from where it stands, then settle (commands keep coming, as from a live sender)
        while time.monotonic() - t_start < ramp_s + 10:
            sender.send(target)
            time.sleep(1 / 30)
            if time.monotonic() - t_start > ramp_s and abs(bridge.measured[j] - target[j]) < 0.03:
                break
        info = bridge.info()
        assert info["state"] == "ok", info
        measured = bridge.measured.copy()
        assert abs(measured[j] - target[j]) < 0.03, (measured[j], target[j])  # the device followed
        assert info["applied_velocity_max"] <= 2.0 + 1e-6 and info["applied_ticks_over_limit"] == 0
        silence()  # the device stops answering
        t_silent, ticks0 = time.monotonic(), bridge._ticks
        while bridge.info()["state"] != "fault" and time.monotonic() - t_silent < 5:
            sender.send(target)
            time.sleep(0.02)
        assert bridge.info()["state"] == "fault"
        assert bridge._ticks - ticks0 <= 3  # the first servo tick that met the silence
        assert time.monotonic() - t_silent < 2.5  # its timeouts (50 ms), not a driver library's 3 s default
        # the bridge drops its torque flag before it writes the torque-off (no target goes out from
        # then on), and the servos hear that write a moment later over the serial line
        while (bridge.info()["torque"] or not torque_off_heard()) and time.monotonic() - t_silent < 3:
            time.sleep(0.02)
        info = bridge.info()
        assert info["state"] == "fault" and info["fault"], info
        assert info["torque"] is False and torque_off_heard()
        sender.send(target)
        deadline = time.monotonic() + 5
        while bridge.info()["rejected"].get("fault", 0) < 1 and time.monotonic() < deadline:
            time.sleep(0.02)
        assert bridge.info()["rejected"].get("fault", 0) >= 1
    finally:
        sender.close()
        stop.set()
        th.join(timeout=5)
        close_sim()
    assert not th.is_alive()


def test_a_modbus_hand_reporting_an_error_takes_the_bridge_to_fault(hand):
    """The hand answers, but its error registers report a fault: the bridge polls them (every half
    second) and goes to ``fault`` with torque off."""
    sim, drv, _, torque_on, close_sim, _ = _modbus(hand)
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    bridge = RobotBridge(HAND, BusConfig(listen=[endpoint], session="err"), SafetyConfig(), driver=drv)
    stop = threading.Event()
    th = threading.Thread(target=bridge.run, args=(stop,), daemon=True)
    th.start()
    try:
        t0 = time.monotonic()
        while not bridge.torque and time.monotonic() - t0 < 10:
            time.sleep(0.02)
        assert torque_on()
        sim.set_error(2, 0x08)
        t_err, ticks0 = time.monotonic(), bridge._ticks
        while bridge.info()["state"] != "fault" and time.monotonic() - t_err < 5:
            time.sleep(0.02)
        info = bridge.info()
        assert info["state"] == "fault" and "error code 0x0008" in info["fault"], info
        # at the next poll of the error registers (every fault_poll_ticks servo ticks)
        assert bridge._ticks - ticks0 <= drv.fault_poll_ticks + 2, (bridge._ticks - ticks0, drv.fault_poll_ticks)
        while torque_on() and time.monotonic() - t_err < 3:  # the torque-off follows the fault state
            time.sleep(0.02)
        assert not torque_on()  # the hand heard the torque-off (it still answers)
    finally:
        stop.set()
        th.join(timeout=5)
        close_sim()


def test_the_reach_of_a_goal_widens_to_where_the_hand_is():
    from teleop.drivers import HandDriver

    lo, hi = HandDriver.reach(np.array([0.0, 0.0]), np.array([1.0, 1.0]), np.array([-0.5, 1.4]))
    assert lo.tolist() == [-0.5, 0.0] and hi.tolist() == [1.0, 1.4]
    lo, hi = HandDriver.reach(np.array([0.0]), np.array([1.0]), None)
    assert lo.tolist() == [0.0] and hi.tolist() == [1.0]
