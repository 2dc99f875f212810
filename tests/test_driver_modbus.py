"""The Modbus hand driver (teleop.drivers.modbus) against a real Modbus TCP server: the simulated hand
of teleop.drivers.modbus_sim, which records every request it serves (the frames a hand would see)."""
from __future__ import annotations

import socket
import subprocess
import sys
import time

import numpy as np
import pytest

from retarget.robot_hand import RobotHand, RobotHandConfig
from teleop.drivers.base import DriverConfigError, DriverFault, open_driver
from teleop.drivers.modbus import ModbusDriver, from_config
from teleop.drivers.modbus_sim import ModbusHandSim
from tests.conftest import shared_or_skip
from tracker.paths import REPO_ROOT

GOAL, PRESENT, ERROR, ENABLE = 1486, 1546, 1606, 1000


@pytest.fixture(scope="module")
def hand():
    return RobotHand(RobotHandConfig.load(REPO_ROOT / "configs" / "hands" / "default.yaml"))


def joint_map(hand) -> dict:
    """Every actuated joint, registers in reverse order of ``hand.actuated`` (so a mix-up of the
    two orders shows), even joints reversed (raw_max at the lower limit), odd ones direct."""
    n = hand.n
    out = {}
    for i, name in enumerate(hand.actuated):
        lo, hi = float(hand.lower[i]), float(hand.upper[i])
        a, b = (hi, lo) if i % 2 == 0 else (lo, hi)
        out[name] = {"index": n - 1 - i, "raw_min": 0, "raw_max": 1000, "rad_at_min": a, "rad_at_max": b}
    return out


def options(hand, port: int, **over) -> dict:
    regs = {"goal": GOAL, "present": PRESENT, "error": ERROR}
    regs.update(over.pop("registers", {}))
    opts = {"transport": "tcp", "host": "127.0.0.1", "port": port, "unit": 1, "timeout_ms": 50, "retries": 2,
            "registers": regs, "joints": joint_map(hand)}
    opts.update(over)
    return opts


def expected_raw(hand, q) -> np.ndarray:
    """The goal registers for q, computed here from the map's definition (block order)."""
    n = hand.n
    block = np.zeros(n, dtype=int)
    for i, name in enumerate(hand.actuated):
        spec = joint_map(hand)[name]
        qi = min(max(q[i], hand.lower[i]), hand.upper[i])
        r = spec["raw_min"] + (qi - spec["rad_at_min"]) * (spec["raw_max"] - spec["raw_min"]) / (
            spec["rad_at_max"] - spec["rad_at_min"])
        block[spec["index"]] = int(np.clip(np.rint(r), 0, 1000))
    return block


def rad_of_block(hand, block) -> np.ndarray:
    m = joint_map(hand)
    q = np.zeros(hand.n)
    for i, name in enumerate(hand.actuated):
        s = m[name]
        q[i] = s["rad_at_min"] + (block[s["index"]] - s["raw_min"]) * (s["rad_at_max"] - s["rad_at_min"]) / (
            s["raw_max"] - s["raw_min"])
    return q


@pytest.fixture
def sim(hand):
    start = [(37 * k + 100) % 1000 for k in range(hand.n)]  # a posture that is not the middle
    s = ModbusHandSim(hand.n, start=start, tau=0.003).start()
    yield s
    s.stop()


@pytest.fixture
def driver(hand, sim):
    d = from_config(hand, options(hand, sim.port), "x.yaml")
    yield d
    d.close()


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


# ---------------------------------------------------------------------- servo ticks


def test_enable_holds_the_present_positions(hand):
    start = [(53 * k + 20) % 1000 for k in range(hand.n)]
    # torque off until enabled, and a stale goal elsewhere: without the hold, enable would move the hand
    with ModbusHandSim(hand.n, start=start, goal_start=999, enable=ENABLE, tau=0.003) as sim:
        d = from_config(hand, options(hand, sim.port, registers={"enable": ENABLE}), "x.yaml")
        d.enable()
        reqs = sim.requests
        assert [(r.function_code, r.address) for r in reqs] == [(3, PRESENT), (16, GOAL), (6, ENABLE)]
        assert reqs[0].count == hand.n
        assert list(reqs[1].values) == start  # the goal written is where the hand is
        assert reqs[2].values == (1,) and sim.enabled
        time.sleep(0.05)  # ~15 time constants: a wrong goal would show
        assert sim.present_raw() == start
        np.testing.assert_allclose(d.read(), rad_of_block(hand, start), atol=1e-12)
        d.close()


def test_one_write_is_one_function_16_of_the_goal_block(hand, sim, driver):
    driver.enable()
    q = hand.lower + np.linspace(0.1, 0.9, hand.n) * (hand.upper - hand.lower)
    sim.clear_requests()
    driver.write(q)
    reqs = sim.requests
    assert len(reqs) == 1
    r = reqs[0]
    assert (r.function_code, r.address, r.count, r.unit) == (16, GOAL, hand.n, 1)
    np.testing.assert_array_equal(r.values, expected_raw(hand, q))
    # the reversed joints: the lower limit is raw 1000, the upper raw 0 (and direct joints the other way)
    sim.clear_requests()
    driver.write(hand.lower.copy())
    vals = sim.requests[0].values
    for i in range(hand.n):
        assert vals[hand.n - 1 - i] == (1000 if i % 2 == 0 else 0), hand.actuated[i]


def test_one_read_is_one_function_3_and_round_trips(hand, sim, driver, rng):
    driver.enable()
    q = hand.lower + rng.uniform(0.05, 0.95, hand.n) * (hand.upper - hand.lower)
    driver.write(q)
    assert sim.wait_settled(2.0)
    sim.clear_requests()
    got = driver.read()
    reqs = sim.requests
    assert len(reqs) == 1
    assert (reqs[0].function_code, reqs[0].address, reqs[0].count, reqs[0].values) == (3, PRESENT, hand.n, None)
    step = (hand.upper - hand.lower) / 1000.0  # one raw unit, radians
    assert np.all(np.abs(got - q) <= step + 1e-12), np.abs(got - q) / step
    np.testing.assert_allclose(got, rad_of_block(hand, np.array(sim.present_raw()))[: hand.n], atol=1e-12)


def test_goals_are_clipped_to_the_limits_and_the_raw_range(hand):
    m = joint_map(hand)
    # joint 1 (direct): the raw range covers only the lower half of its limits
    j1 = hand.actuated[1]
    mid = float(0.5 * (hand.lower[1] + hand.upper[1]))
    m[j1] = dict(m[j1], rad_at_max=mid)
    # joint 3 (direct): the raw range is twice its limits' span, so the hand's limit is raw 500
    j3 = hand.actuated[3]
    m[j3] = dict(m[j3], rad_at_max=float(2 * hand.upper[3] - hand.lower[3]))
    with ModbusHandSim(hand.n, tau=0.003) as sim:
        d = from_config(hand, dict(options(hand, sim.port), joints=m), "x.yaml")
        d.enable()
        sim.clear_requests()
        d.write(hand.upper + 1.0)  # beyond every limit
        vals = sim.requests[0].values
        for i in range(hand.n):
            want = 500 if i == 3 else 1000 if i % 2 == 1 else 0  # upper limit: raw_max (direct) / raw_min (reversed)
            assert vals[hand.n - 1 - i] == want, hand.actuated[i]
        sim.clear_requests()
        d.write(hand.lower - 1.0)
        vals = sim.requests[0].values
        assert all(vals[hand.n - 1 - i] == (1000 if i % 2 == 0 else 0) for i in range(hand.n))
        d.close()


def test_disable_stops_where_the_hand_is_and_is_idempotent(hand):
    with ModbusHandSim(hand.n, tau=1.0) as sim:
        _disable_stops(hand, sim, from_config(hand, options(hand, sim.port), "x.yaml"))


def _disable_stops(hand, sim, driver):
    driver.enable()
    driver.write(hand.upper)  # moving (tau 1 s): the stop must use where it is, not the goal
    sim.clear_requests()
    driver.disable()
    reqs = sim.requests
    assert [(r.function_code, r.address) for r in reqs] == [(3, PRESENT), (16, GOAL)]
    assert list(reqs[1].values) != list(expected_raw(hand, hand.upper))
    assert list(reqs[1].values) == sim.goal_raw()
    sim.clear_requests()
    driver.disable()  # again: nothing more on the wire, no error
    assert sim.requests == []
    with pytest.raises(DriverFault, match="disabled"):
        driver.write(hand.safe)  # no enable register: a goal now would move the hand
    driver.close()
    driver.close()


def test_disable_with_an_enable_register_writes_zero(hand):
    with ModbusHandSim(hand.n, enable=ENABLE, tau=0.003) as sim:
        d = from_config(hand, options(hand, sim.port, registers={"enable": ENABLE}), "x.yaml")
        d.enable()
        assert sim.enabled
        sim.clear_requests()
        d.disable()
        assert [(r.function_code, r.address, r.values) for r in sim.requests] == [(6, ENABLE, (0,))]
        assert not sim.enabled
        d.enable()  # and back on
        assert sim.enabled
        d.close()
        assert not sim.enabled  # close disables first


def test_enable_coil(hand):
    with ModbusHandSim(hand.n, enable=ENABLE, enable_coil=True, tau=0.003) as sim:
        d = from_config(hand, options(hand, sim.port, registers={"enable": {"coil": ENABLE}}), "x.yaml")
        d.enable()
        assert (sim.requests[-1].function_code, sim.requests[-1].values) == (5, (True,)) and sim.enabled
        d.disable()
        assert (sim.requests[-1].function_code, sim.requests[-1].values) == (5, (False,)) and not sim.enabled
        d.close()


# ---------------------------------------------------------------------- a hand that stops answering


@pytest.mark.parametrize("retries", [1, 3])
def test_a_silent_hand_faults_after_retries_requests(hand, sim, retries):
    d = from_config(hand, options(hand, sim.port, retries=retries, timeout_ms=30), "x.yaml")
    d.enable()
    q_last = d.read()
    sim.stop_answering()
    t0 = time.monotonic()
    for k in range(retries - 1):  # tolerated: the last good reading / the goal dropped
        if k % 2:
            d.write(hand.safe)
        else:
            np.testing.assert_array_equal(d.read(), q_last)
    with pytest.raises(DriverFault, match="No response received") as e:
        d.read()
    assert f"127.0.0.1:{sim.port}" in str(e.value)
    # the configured 30 ms per request, not pymodbus's 3 s default: by the simulator's clock, each
    # unanswered request followed the last after that timeout (room left for a slow machine)
    assert time.monotonic() - t0 < 2.5
    t_dropped = [r.t for r in sim.requests if r.t >= t0]
    if len(t_dropped) > 1:
        gaps = np.diff(t_dropped)
        assert gaps.min() >= 0.025 and gaps.max() < 1.0, gaps
    t0 = time.monotonic()
    d.disable()  # the hand is gone: logged, not raised
    d.close()
    assert time.monotonic() - t0 < 2.5


def test_one_lost_reply_is_tolerated_and_the_count_restarts(hand, sim):
    # The answered read must come back within the timeout: the simulator's thread shares the
    # interpreter with the test, and late in a full run a garbage collection of its heap (80 ms
    # with the test modules alone imported, more with what earlier tests keep) once held the reply
    # past 30 ms and then past 200 ms (2 of 3 full runs). So 200 ms, collected first and no
    # automatic collection in the loop, as the pipeline does between frames (teleop.realtime.FrameGc).
    import gc

    d = from_config(hand, options(hand, sim.port, retries=2, timeout_ms=200), "x.yaml")
    d.enable()
    gc.collect()
    was = gc.isenabled()
    gc.disable()
    try:
        for _ in range(3):  # lose one, get one: never two in a row, never a fault
            sim.stop_answering()
            d.read()
            sim.resume_answering()
            d.read()
    finally:
        if was:
            gc.enable()
    assert d.info()["failures"] == 0
    d.close()


def test_a_closed_server_faults_and_disable_does_not_raise(hand, sim):
    d = from_config(hand, options(hand, sim.port, retries=2), "x.yaml")
    d.enable()
    sim.stop_answering(close=True)  # the hand powered off: connection closed, then refused
    d.write(hand.safe)
    with pytest.raises(DriverFault, match="Connection|connect"):
        d.read()
    d.disable()
    d.close()


def test_connection_refused_at_enable(hand):
    port = free_port()
    d = from_config(hand, options(hand, port), "x.yaml")
    t0 = time.monotonic()
    with pytest.raises(DriverFault, match=f"127.0.0.1:{port}"):
        d.enable()
    assert time.monotonic() - t0 < 2.5  # refused at once, not after pymodbus's 3 s timeout
    d.disable()
    d.close()


def test_a_hand_with_another_unit_id_does_not_answer(hand, sim):
    d = from_config(hand, options(hand, sim.port, unit=7, timeout_ms=30), "x.yaml")
    with pytest.raises(DriverFault, match="No response"):
        d.enable()
    deadline = time.monotonic() + 2  # the simulator's thread records what it dropped
    while not sim.requests and time.monotonic() < deadline:
        time.sleep(0.01)
    assert sim.requests[0].unit == 7
    d.close()


def test_a_wrong_register_map_faults_with_the_exception_code(hand, sim):
    d = from_config(hand, options(hand, sim.port, registers={"present": 3000}), "x.yaml")
    with pytest.raises(DriverFault, match="ILLEGAL_ADDRESS"):
        d.enable()
    d.close()


# ---------------------------------------------------------------------- faults(), RTU, config


def test_error_registers_are_faults(hand, sim, driver):
    driver.enable()
    assert driver.faults() == []
    sim.set_error(0, 0x04)  # register 0 = the last actuated joint (reverse order)
    sim.set_error(3, 0x10)
    f = driver.faults()
    assert len(f) == 2
    assert any(hand.actuated[-1] in s and "0x0004" in s and str(ERROR) in s for s in f), f
    assert any(hand.actuated[hand.n - 4] in s and "0x0010" in s for s in f), f
    sim.stop_answering()
    assert "unreadable" in driver.faults()[0]  # never raises
    no_err = from_config(hand, options(hand, sim.port, registers={"error": None}), "x.yaml")
    assert no_err.faults() == []


def test_rtu_frames_over_a_pyserial_socket_url(hand):
    pytest.importorskip("serial")
    with ModbusHandSim(hand.n, framer="rtu", tau=0.003) as sim:
        # pyserial's socket:// in_waiting says 1 (readable), not the byte count, so pymodbus's serial
        # client takes a reply about 1 ms a byte here (a real port reports the count): a long timeout
        opts = options(hand, f"socket://127.0.0.1:{sim.port}", transport="rtu", baudrate=115200, timeout_ms=1000)
        del opts["host"]
        d = from_config(hand, opts, "x.yaml")
        d.enable()
        q = hand.lower + 0.3 * (hand.upper - hand.lower)
        d.write(q)
        assert sim.wait_settled(2.0)
        step = (hand.upper - hand.lower) / 1000.0
        assert np.all(np.abs(d.read() - q) <= step + 1e-12)
        assert [r.function_code for r in sim.requests][-2:] == [16, 3]
        d.close()


def test_open_driver_picks_modbus(hand, sim):
    d = open_driver(hand, {"type": "modbus", **options(hand, sim.port)}, "x.yaml")
    assert isinstance(d, ModbusDriver)
    d.enable()
    assert d.read().shape == (hand.n,)
    info = d.info()
    assert info["type"] == "modbus" and info["endpoint"] == f"127.0.0.1:{sim.port}" and info["enabled"]
    d.close()


def _bad(hand, **changes):
    opts = options(hand, 6000)
    for path, value in changes.items():
        node, keys = opts, path.split("__")
        for k in keys[:-1]:
            node = node[k]
        if value is KeyError:
            node.pop(keys[-1], None)
        else:
            node[keys[-1]] = value
    return opts


CONFIG_ERRORS = [
    (dict(speed=3), r"driver: unknown key\(s\) \['speed'\]"),
    (dict(transport="can"), "driver.transport"),
    (dict(host=KeyError), "driver.host"),
    (dict(port=70000), "driver.port"),
    (dict(baudrate=115200), "driver.baudrate is for transport rtu"),
    (dict(unit=300), "driver.unit"),
    (dict(timeout_ms=0), "driver.timeout_ms"),
    (dict(retries=0), "driver.retries"),
    (dict(registers=[1, 2]), "driver.registers must be a mapping"),
    (dict(registers__goal="1486"), "driver.registers.goal must be an integer 0..65535"),
    (dict(registers__goal=-1), "driver.registers.goal must be an integer 0..65535"),
    (dict(registers__present=KeyError), "driver.registers.present is required"),
    (dict(registers__present=GOAL + 3), "driver.registers.present .* overlaps driver.registers.goal"),
    (dict(registers__enable="on"), "driver.registers.enable must be"),
    (dict(registers__torque=1), r"driver.registers: unknown key\(s\) \['torque'\]"),
    (dict(registers__error=65530), "driver.registers.error"),
]


@pytest.mark.parametrize("changes,message", CONFIG_ERRORS, ids=[m.split()[0] for _, m in CONFIG_ERRORS])
def test_config_errors_name_the_file_and_the_field(hand, changes, message):
    with pytest.raises(DriverConfigError, match="^x.yaml: " + message):
        from_config(hand, _bad(hand, **changes), "x.yaml")


def test_joint_config_errors(hand):
    j0, j1 = hand.actuated[0], hand.actuated[1]

    def err(joints) -> str:
        with pytest.raises(DriverConfigError) as e:
            from_config(hand, dict(options(hand, 6000), joints=joints), "x.yaml")
        assert str(e.value).startswith("x.yaml: driver.joints")
        return str(e.value)

    m = joint_map(hand)
    del m[j0]
    assert "missing actuated joint(s) ['%s']" % j0 in err(m)
    m = joint_map(hand)
    m["wrist"] = m[j0]
    assert "driver.joints.wrist: no such actuated joint" in err(m)
    m = joint_map(hand)
    m[j1] = dict(m[j1], index=m[j0]["index"])
    assert f"driver.joints.{j1}.index: register offset {m[j0]['index']} is used twice (also by driver.joints.{j0})" \
        in err(m)
    m = joint_map(hand)
    m[j0] = dict(m[j0], raw_min=1000, raw_max=0)
    assert f"driver.joints.{j0}: raw_min must be < raw_max" in err(m)
    m = joint_map(hand)
    m[j0] = dict(m[j0], rad_at_max=m[j0]["rad_at_min"])
    assert "must differ" in err(m)
    m = joint_map(hand)
    del m[j0]["rad_at_max"]
    assert f"driver.joints.{j0}: missing key 'rad_at_max'" in err(m)
    m = joint_map(hand)
    m[j0] = dict(m[j0], index=hand.n)
    assert f"driver.joints.{j0}.index must be an integer 0..{hand.n - 1}" in err(m)
    assert "driver.joints must map" in err([])


def test_rtu_config_needs_a_serial_port(hand):
    opts = _bad(hand, transport="rtu", host=KeyError, port=6000)
    with pytest.raises(DriverConfigError, match="^x.yaml: driver.port must be the serial device"):
        from_config(hand, opts, "x.yaml")
    opts = _bad(hand, transport="rtu", port="/dev/ttyUSB0")
    with pytest.raises(DriverConfigError, match="^x.yaml: driver.host is for transport tcp only"):
        from_config(hand, opts, "x.yaml")


# ---------------------------------------------------------------------- the real Inspire hand's model

INSPIRE_ORDER = ["pinky_proximal_joint", "ring_proximal_joint", "middle_proximal_joint", "index_proximal_joint",
                 "thumb_proximal_pitch_joint", "thumb_proximal_yaw_joint"]


def test_inspire_rh56_register_map():
    shared_or_skip("data", "urdf", "inspire_hand")
    ih = RobotHand(RobotHandConfig.load(REPO_ROOT / "configs" / "hands" / "inspire_right.yaml"))
    assert sorted(ih.actuated) == sorted(INSPIRE_ORDER)
    joints = {name: {"index": k, "raw_min": 0, "raw_max": 1000,
                     "rad_at_min": float(ih.upper[ih.actuated.index(name)]), "rad_at_max": 0.0}
              for k, name in enumerate(INSPIRE_ORDER)}
    with ModbusHandSim(6, tau=0.003) as sim:  # Inspire's map: goal 1486, present 1546, error 1606
        d = open_driver(ih, {"type": "modbus", "host": "127.0.0.1", "port": sim.port, "registers":
                             {"goal": 1486, "present": 1546, "error": 1606}, "joints": joints}, "inspire.yaml")
        d.enable()
        sim.clear_requests()
        d.write(ih.lower)  # all open: 1000 everywhere
        assert sim.requests[0].values == (1000,) * 6
        q = ih.lower.copy()
        q[ih.actuated.index("index_proximal_joint")] = ih.upper[ih.actuated.index("index_proximal_joint")]
        d.write(q)  # the index finger closed: raw 0 in register 1486 + 3
        assert sim.requests[1].values == (1000, 1000, 1000, 0, 1000, 1000)
        assert sim.wait_settled(2.0)
        np.testing.assert_allclose(d.read(), q, atol=1.5e-3)
        d.close()


# ---------------------------------------------------------------------- the simulator itself


def test_simulator_cli_help_and_listen():
    cmd = [sys.executable, "-m", "teleop.drivers.modbus_sim"]
    out = subprocess.run(cmd + ["--help"], capture_output=True, text=True, timeout=20, cwd=REPO_ROOT)
    assert out.returncode == 0 and "--joints" in out.stdout
    p = subprocess.Popen(cmd + ["--joints", "6", "--port", "0"], stdout=subprocess.PIPE, text=True, cwd=REPO_ROOT)
    try:
        import json

        line = json.loads(p.stdout.readline())
        assert line["modbus_sim"] == "listening" and line["joints"] == 6 and line["port"] > 0
        with socket.create_connection(("127.0.0.1", line["port"]), timeout=2):
            pass
    finally:
        p.terminate()
        assert p.wait(timeout=5) == 0


def test_simulator_restarts_quickly_and_servo_is_first_order():
    t0 = time.monotonic()
    for _ in range(5):
        with ModbusHandSim(6):
            pass
    assert time.monotonic() - t0 < 2.0
    with ModbusHandSim(1, start=0, tau=0.03) as sim:
        from pymodbus.client import ModbusTcpClient

        c = ModbusTcpClient("127.0.0.1", port=sim.port, timeout=1)
        assert c.connect()
        c.write_registers(GOAL, [1000], device_id=1)
        time.sleep(0.03)
        p = c.read_holding_registers(PRESENT, count=1, device_id=1).registers[0]
        write, read = sim.requests[-2:]
        assert (write.function_code, read.function_code) == (16, 3)
        dt = read.t - write.t  # by the simulator's own clock, as it served them (not this thread's)
        want = 1000 * (1 - np.exp(-dt / 0.03))
        assert abs(p - want) < 60, (p, want)  # about 632 after one time constant
        assert c.write_registers(PRESENT, [5], device_id=1).isError()  # present is read only
        c.close()
