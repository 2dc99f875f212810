"""The Dynamixel driver against the protocol-level simulator, through the vendor SDK over a pty:
the packets a real hand would see (pings, torque, one sync write / one sync read per tick, ticks
with offset and direction), faults (silence, a gone port, hardware errors), and config errors."""
from __future__ import annotations

import math
import os
import random
import subprocess
import sys

import numpy as np
import pytest

dxl = pytest.importorskip("dynamixel_sdk")

from retarget.robot_hand import RobotHand, RobotHandConfig  # noqa: E402
from teleop.drivers import dynamixel_sim as ds  # noqa: E402
from teleop.drivers.base import DriverConfigError, DriverFault, open_driver  # noqa: E402
from teleop.drivers.dynamixel import DynamixelDriver, from_config  # noqa: E402
from tracker.paths import REPO_ROOT  # noqa: E402

TICK = 2 * math.pi / 4096  # rad per tick, written out here rather than taken from the driver


@pytest.fixture(scope="module")
def hand():
    return RobotHand(RobotHandConfig.load(REPO_ROOT / "configs" / "hands" / "default.yaml"))


def joint_map(hand, skip=()):
    """Non-contiguous ids, a different offset per joint, alternating directions: a wrong mapping
    or a sign error shows up in the ticks."""
    return {name: {"id": 10 + 2 * k, "offset": 2.0 + 0.11 * k, "direction": 1 if k % 2 == 0 else -1}
            for k, name in enumerate(hand.actuated) if name not in skip}


def expected_ticks(hand, q):
    jm = joint_map(hand)
    return {jm[n]["id"]: round((jm[n]["direction"] * q[k] + jm[n]["offset"]) / TICK)
            for k, n in enumerate(hand.actuated)}


def options(hand, port, **kw):
    return {"port": port, "baudrate": 3000000, "timeout_ms": 50, "retries": 2, "joints": joint_map(hand), **kw}


@pytest.fixture
def sim(hand):
    # tau tiny: a servo reaches its goal by the next packet, so reads can be checked exactly
    with ds.DynamixelSim([v["id"] for v in joint_map(hand).values()], tau=1e-4, start=2048) as s:
        yield s


@pytest.fixture
def drv(hand, sim):
    d = from_config(hand, options(hand, sim.path), "x.yaml")
    yield d
    d.close()


def torque_writes(servo):
    return [data for _, addr, data in servo.writes if addr == ds.ADDR_TORQUE_ENABLE]


# ------------------------------------------------------------------------------------- protocol
def test_crc_matches_the_sdk_and_the_spec_example():
    ph = dxl.PacketHandler(2.0)
    rng = random.Random(1)
    for n in (0, 1, 2, 7, 33, 200):
        data = [rng.randrange(256) for _ in range(n)]
        assert ds.crc16(bytes(data)) == ph.updateCRC(0, data, n)
    # the e-manual's PING example: FF FF FD 00 01 03 00 01, CRC 0x4E19
    assert ds.instruction_packet(1, ds.PING) == bytes.fromhex("FFFFFD0001030001194E")


def test_stuffing_round_trip_and_parser_byte_by_byte():
    body = bytes([ds.WRITE, 0x70, 0x00, 0xFF, 0xFF, 0xFD, 0x00, 0xFF, 0xFF, 0xFD, 0xFD])
    stuffed = ds.stuff(body)
    assert b"\xff\xff\xfd\xfd" in stuffed and ds.HEADER[:3] + b"\x00" not in stuffed
    assert len(stuffed) == len(body) + 2 and ds.unstuff(stuffed) == body
    pkt = ds.packet(3, body)
    parser, got = ds.PacketParser(), []
    for b in b"\x00\xff\x13" + pkt:  # garbage first, then one byte at a time
        got += parser.feed(bytes([b]))
    assert [(p.id, p.instruction, p.params, p.crc_ok) for p in got] == [(3, ds.WRITE, body[1:], True)]
    bad = bytearray(pkt)
    bad[-1] ^= 0x01
    assert [p.crc_ok for p in parser.feed(bytes(bad))] == [False]


def test_stuffed_bytes_both_ways_through_the_sdk(sim):
    """FF FF FD inside parameters: a stuffed instruction packet is unstuffed by the simulator, its
    stuffed status packet is unstuffed by the SDK. (dynamixel-sdk 4.1.0's txPacket drops the result
    of its own addStuffing and sends such bytes unstuffed; a servo still reads them right, since an
    FD not followed by FD is data, and so does the simulator.)"""
    port = dxl.PortHandler(sim.path)
    assert port.openPort() and port.setBaudRate(3000000)
    ph = dxl.PacketHandler(2.0)
    try:
        value = 0x00FDFFFF  # little endian FF FF FD 00
        data = value.to_bytes(4, "little")
        assert ph.write4ByteTxRx(port, 10, 112, value) == (dxl.COMM_SUCCESS, 0)  # Profile Velocity, SDK's bytes
        assert sim.packets(ds.WRITE)[-1].params == bytes([112, 0]) + data
        ours = ds.instruction_packet(12, ds.WRITE, bytes([112, 0]) + data)
        assert b"\xff\xff\xfd\xfd" in ours
        port.clearPort()
        port.writePort(ours)
        port.setPacketTimeoutMillis(200)
        assert ph.readRx(port, 12, 0)[1:] == (dxl.COMM_SUCCESS, 0)
        assert sim.packets(ds.WRITE)[-1].raw == ours and sim.servo(12).table[112:116] == data
        port.is_using = False
        for i in (10, 12):  # the status packet carries FF FF FD 00: the simulator stuffs it
            assert ph.read4ByteTxRx(port, i, 112) == (value, dxl.COMM_SUCCESS, 0)
    finally:
        port.closePort()


def test_servo_moves_only_with_torque_on():
    with ds.DynamixelSim([1], tau=0.01, start=1000) as sim:
        port = dxl.PortHandler(sim.path)
        assert port.openPort()
        ph = dxl.PacketHandler(2.0)
        try:
            assert ph.write4ByteTxRx(port, 1, ds.ADDR_GOAL_POSITION, 3000)[0] == dxl.COMM_SUCCESS
            sim.wait_until(lambda s: False, 0.1)
            assert ph.read4ByteTxRx(port, 1, ds.ADDR_PRESENT_POSITION)[0] == 1000  # torque off: stays
            assert ph.write1ByteTxRx(port, 1, ds.ADDR_TORQUE_ENABLE, 1)[0] == dxl.COMM_SUCCESS
            assert sim.wait_until(lambda s: abs(s.present_ticks(1) - 3000) <= 1, 1.0)
            assert ph.read4ByteTxRx(port, 1, ds.ADDR_PRESENT_POSITION)[0] == pytest.approx(3000, abs=1)
        finally:
            port.closePort()


# --------------------------------------------------------------------------------------- driver
def test_enable_pings_holds_and_enables_torque_on_every_id(hand, sim, drv):
    ids = sorted(sim.servos)
    sim.set_present(10, 1500)
    drv.enable()
    assert sorted(p.id for p in sim.packets(ds.PING)) == ids
    for i in ids:
        s = sim.servo(i)
        assert s.torque and torque_writes(s) == [b"\x01"]
        # the goal was set to where the servo stood, before its torque came on
        goal_t = [t for t, addr, _ in s.writes if addr == ds.ADDR_GOAL_POSITION]
        torque_t = [t for t, addr, _ in s.writes if addr == ds.ADDR_TORQUE_ENABLE]
        assert goal_t and goal_t[0] <= torque_t[0]
        assert s.goal == (1500 if i == 10 else 2048)
    assert drv.info()["enabled"] and drv.info()["models"][10] == ds.XL330_M288


def test_write_sends_one_sync_write_with_offset_and_direction(hand, sim, drv):
    drv.enable()
    q = 0.5 * (hand.lower + hand.upper) + 0.1 * np.sin(np.arange(hand.n))
    sim.clear()
    drv.write(q)
    assert sim.wait_until(lambda s: len(s.packets()) >= 1)
    [p] = sim.packets()  # one packet on the bus, nothing else
    assert p.instruction == ds.SYNC_WRITE and p.id == ds.BROADCAST_ID
    addr, n, items = ds.decode_sync_write(p.params)
    assert (addr, n) == (116, 4)
    assert list(items) == [joint_map(hand)[j]["id"] for j in hand.actuated]  # hand.actuated order
    assert {i: int.from_bytes(v, "little", signed=True) for i, v in items.items()} == expected_ticks(hand, q)
    drv.write(q)
    assert sim.wait_until(lambda s: len(s.packets()) >= 2)
    assert [p.instruction for p in sim.packets()] == [ds.SYNC_WRITE, ds.SYNC_WRITE]


def test_read_is_one_sync_read_and_round_trips_within_a_tick(hand, sim, drv):
    drv.enable()
    rng = np.random.default_rng(3)
    q = hand.lower + rng.random(hand.n) * (hand.upper - hand.lower)
    drv.write(q)
    want = expected_ticks(hand, q)
    assert sim.wait_until(lambda s: all(s.present_ticks(i) == t for i, t in want.items()))
    sim.clear()
    got = drv.read()
    [p] = sim.packets()
    assert p.instruction == ds.SYNC_READ
    assert ds.decode_sync_read(p.params) == (132, 4, [joint_map(hand)[j]["id"] for j in hand.actuated])
    assert got.shape == (hand.n,) and np.all(np.abs(got - q) <= TICK)


def test_read_converts_ticks_by_joint(hand, sim, drv):
    jm = joint_map(hand)
    ticks = {v["id"]: 1700 + 37 * k for k, v in enumerate(jm.values())}
    for i, t in ticks.items():
        sim.set_present(i, t)
    drv.enable()  # torque on holds these positions
    q = drv.read()
    for k, name in enumerate(hand.actuated):
        j = jm[name]
        assert q[k] == pytest.approx(j["direction"] * (ticks[j["id"]] * TICK - j["offset"]), abs=1e-12)


def test_limits_are_clipped_before_the_bytes_go_out(hand, sim, drv):
    drv.enable()
    q = hand.safe.copy()
    q[0], q[1] = hand.upper[0] + 1.0, hand.lower[1] - 2.0  # joint 1 has direction -1
    measured = drv.read()
    sim.clear()
    drv.write(q)
    assert sim.wait_until(lambda s: len(s.packets(ds.SYNC_WRITE)) == 1)
    _, _, items = ds.decode_sync_write(sim.packets(ds.SYNC_WRITE)[0].params)
    sent = {i: int.from_bytes(v, "little", signed=True) for i, v in items.items()}
    # the limits, widened to where the hand was last measured (a hand outside them is not stepped)
    lo, hi = np.minimum(hand.lower, measured), np.maximum(hand.upper, measured)
    assert sent == expected_ticks(hand, np.clip(q, lo, hi))
    assert sent != expected_ticks(hand, q)
    for bad in (np.zeros(hand.n - 1), np.full(hand.n, np.nan)):
        with pytest.raises(ValueError):
            drv.write(bad)
    assert not sim.wait_until(lambda s: len(s.packets(ds.SYNC_WRITE)) > 1, 0.05)  # nothing went out


def test_disable_sends_torque_off_to_every_id(hand, sim, drv):
    drv.enable()
    drv.disable()
    for s in sim.servos.values():
        assert not s.torque and torque_writes(s)[-1] == b"\x00"
    drv.disable()  # idempotent
    assert not drv.info()["enabled"]
    sync_writes = len(sim.packets(ds.SYNC_WRITE))
    with pytest.raises(DriverFault, match="while disabled"):  # a servo that missed the torque-off would follow
        drv.write(hand.safe)
    assert not sim.wait_until(lambda s: len(s.packets(ds.SYNC_WRITE)) > sync_writes, 0.05)  # nothing went out
    drv.close()
    drv.close()


def test_silent_servo_faults_within_retries_and_disable_does_not_raise(hand, sim):
    d = from_config(hand, options(hand, sim.path, retries=3, timeout_ms=20), "x.yaml")
    try:
        d.enable()
        q0 = d.read()
        sim.stop_answering([14])
        for _ in range(2):  # within the retry budget: the last good reading
            assert np.array_equal(d.read(), q0)
        with pytest.raises(DriverFault, match=r"id 14\).*There is no status packet"):
            d.read()
        d.disable()
        assert not any(s.torque for i, s in sim.servos.items() if i != 14)
        f = d.faults()
        assert any("no answer" in x and "(id 14)" in x for x in f)
        assert not any("(id 12)" in x for x in f)
    finally:
        d.close()


def test_port_gone_faults_and_disable_logs(hand, sim, drv, caplog):
    drv.enable()
    sim.close()  # the USB adapter is pulled
    with pytest.raises(DriverFault, match="port error"):
        drv.read()
    with pytest.raises(DriverFault):
        drv.write(hand.safe)
    drv.disable()
    drv.close()
    assert any("torque off" in r.getMessage() for r in caplog.records)


def test_missing_id_at_enable_names_it(hand):
    ids = [v["id"] for v in joint_map(hand).values() if v["id"] != 16]
    name = hand.actuated[3]
    assert joint_map(hand)[name]["id"] == 16
    with ds.DynamixelSim(ids, tau=1e-4) as sim:
        d = from_config(hand, options(hand, sim.path), "x.yaml")
        with pytest.raises(DriverFault, match=rf"joint {name} \(id 16\)"):
            d.enable()
        assert not any(s.torque for s in sim.servos.values())
        with pytest.raises(DriverFault, match="not open"):
            d.read()
        d.close()


def test_enable_on_a_missing_port():
    h = type("H", (), {"actuated": ["a"], "lower": np.array([-1.0]), "upper": np.array([1.0])})()
    d = from_config(h, {"port": "/nonexistent/ttyUSB9", "joints": {"a": {"id": 1, "offset": math.pi}}}, "x.yaml")
    with pytest.raises(DriverFault, match="cannot open /nonexistent/ttyUSB9"):
        d.enable()
    d.close()


def test_hardware_error_bits_in_faults_and_read(hand, sim, drv):
    drv.enable()
    assert drv.faults() == []
    sim.set_hardware_error(20, 0x20)
    sim.set_hardware_error(22, 0x24)
    name20, name22 = hand.actuated[5], hand.actuated[6]
    assert drv.faults() == [f"joint {name20} (id 20): overload", f"joint {name22} (id 22): overheating, overload"]
    assert not sim.servo(20).torque  # the firmware's shutdown
    with pytest.raises(DriverFault, match=rf"hardware error: joint {name20} \(id 20\): overload"):
        drv.read()


def test_hardware_error_before_enable_keeps_torque_off(hand, sim, drv):
    sim.set_hardware_error(30, 0x01)  # input voltage: not in the shutdown mask, the servo would obey
    with pytest.raises(DriverFault, match=rf"joint {hand.actuated[10]} \(id 30\): input voltage"):
        drv.enable()
    assert not any(s.torque for s in sim.servos.values())


# --------------------------------------------------------------------------------------- config
BAD = [
    ({"port": None}, "driver.port"),
    ({"baudrate": 123456}, "driver.baudrate"),
    ({"baudrate": True}, "driver.baudrate"),
    ({"timeout_ms": -1}, "driver.timeout_ms"),
    ({"retries": 0}, "driver.retries"),
    ({"retries": 1.5}, "driver.retries"),
    ({"speed": 3}, "unknown key(s) ['speed']"),
    ({"joints": []}, "driver.joints must map"),
]


@pytest.mark.parametrize("change,field", BAD)
def test_config_errors_name_file_and_field(hand, change, field):
    with pytest.raises(DriverConfigError) as e:
        from_config(hand, {**options(hand, "/dev/ttyUSB0"), **change}, "x.yaml")
    assert str(e.value).startswith("x.yaml: ") and field in str(e.value)


def test_joint_config_errors(hand):
    j3 = hand.actuated[3]

    def err(joints) -> str:
        with pytest.raises(DriverConfigError) as e:
            from_config(hand, options(hand, "/dev/ttyUSB0", joints=joints), "x.yaml")
        return str(e.value)

    jm = joint_map(hand)
    assert err({**jm, j3: {**jm[j3], "id": 253}}) == f"x.yaml: driver.joints.{j3}.id must be an integer 0..252, got 253"
    assert f"driver.joints.{j3}.id must be an integer" in err({**jm, j3: {**jm[j3], "id": "3"}})
    assert "missing actuated joint(s) ['" + j3 + "']" in err(joint_map(hand, skip=[j3]))
    assert "driver.joints.nope: no such actuated joint" in err({**jm, "nope": {"id": 99}})
    first = hand.actuated[0]
    assert f"driver.joints.{j3}.id: id 10 is also driver.joints.{first}.id" in err({**jm, j3: {**jm[j3], "id": 10}})
    assert f"driver.joints.{j3}.direction must be 1 or -1" in err({**jm, j3: {**jm[j3], "direction": 2}})
    assert f"driver.joints.{j3}: unknown key(s) ['gain']" in err({**jm, j3: {**jm[j3], "gain": 1}})
    assert f"driver.joints.{j3}.offset must be a number" in err({**jm, j3: {**jm[j3], "offset": "pi"}})
    # offset 0: the joint's negative range would need negative ticks
    assert f"driver.joints.{first}.offset: the joint's range" in err({**jm, first: {"id": 10, "offset": 0.0}})


def test_open_driver_builds_it(hand):
    d = open_driver(hand, {"type": "dynamixel", **options(hand, "/dev/ttyUSB0")}, "x.yaml")
    assert isinstance(d, DynamixelDriver) and d.names == hand.actuated
    assert d.info()["type"] == "dynamixel" and d.info()["port"] == "/dev/ttyUSB0" and not d.info()["enabled"]
    with pytest.raises(DriverConfigError, match="x.yaml: driver.port"):
        open_driver(hand, {"type": "dynamixel", "joints": joint_map(hand)}, "x.yaml")


# ------------------------------------------------------------------------------------------ CLI
def test_simulator_command_line(hand):
    env = {**os.environ, "PYTHONPATH": str(REPO_ROOT)}
    cmd = [sys.executable, "-m", "teleop.drivers.dynamixel_sim"]
    r = subprocess.run(cmd + ["--help"], capture_output=True, text=True, timeout=30, env=env)
    assert r.returncode == 0 and "--ids" in r.stdout
    p = subprocess.Popen(cmd + ["--ids", "0", "1", "2"], stdout=subprocess.PIPE, text=True, env=env)
    try:
        path = p.stdout.readline().strip()
        assert path.startswith("/dev/")
        h = type("H", (), {"actuated": ["a", "b", "c"], "lower": np.full(3, -1.0), "upper": np.full(3, 1.0)})()
        joints = {n: {"id": i, "offset": math.pi} for i, n in enumerate("abc")}
        d = from_config(h, {"port": path, "joints": joints}, "x.yaml")
        d.enable()
        d.write(np.array([0.3, -0.3, 0.0]))
        d.close()
    finally:
        p.terminate()
        p.wait(10)
