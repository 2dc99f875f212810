"""A robot hand of Dynamixel X-series servos (XL330, XC330, XM430 ...; the LEAP hand and many research
hands), protocol 2.0, through the vendor SDK (``dynamixel_sdk``).

Config (in the hand YAML)::

    driver:
      type: dynamixel
      port: /dev/ttyUSB0          # required: the serial device (U2D2 / USB adapter)
      baudrate: 3000000           # default 3000000 (LEAP hand); one the SDK supports
      timeout_ms: 20              # optional: status packet timeout per read / confirmed write, ms
                                  #   (default: the SDK's estimate, 2 x 16 ms USB latency timer + wire
                                  #   time; pings at enable always use it)
      retries: 2                  # optional: consecutive failed reads before DriverFault (default 2)
      joints:                     # every actuated joint of the hand, exactly once
        joint_0.0: {id: 0, offset: 3.14159, direction: 1}

Units and frames: joint positions are radians in the URDF joint's own frame, in ``hand.actuated``
order; a servo's position is in ticks (4096 per revolution; Goal Position 0..4095 in position
control mode): ``position_rad = direction * (ticks * 2π/4096 - offset)`` with ``offset`` in radians
and ``direction`` +1 or -1.

On the bus, per servo tick: ``write`` is ONE sync write of Goal Position (no status packets),
``read`` is ONE sync read of Present Position (one status packet per servo). The status packets'
error bytes are kept (the SDK's GroupSyncRead drops them): the alert bit means a hardware error
(the servo has switched its torque off), and ``read`` raises ``DriverFault`` naming it.

On a real hand, set the USB adapter's latency timer to 1 ms (Linux FTDI default: 16 ms, i.e.
``echo 1 > /sys/bus/usb-serial/devices/ttyUSB0/latency_timer``) and the servos' Return Delay Time
to 0; then a ``timeout_ms`` of a few ms lets a silent servo fault within a tick or two.
"""
from __future__ import annotations

import logging
import math
import threading
from dataclasses import dataclass

import numpy as np

from teleop.drivers.base import DriverConfigError, DriverFault, HandDriver, joint_specs

try:
    import dynamixel_sdk as sdk
except ImportError:  # reported by from_config, which is the only way in
    sdk = None

try:
    import termios  # pyserial's flush on a port whose device is gone raises termios.error (POSIX)

    PORT_ERRORS: tuple = (OSError, termios.error)
except ImportError:
    PORT_ERRORS = (OSError,)

log = logging.getLogger(__name__)

PROTOCOL = 2.0
TICKS_PER_REV = 4096
RAD_PER_TICK = 2.0 * math.pi / TICKS_PER_REV
POSITION_TICKS = (0, TICKS_PER_REV - 1)  # Goal Position range in position control mode
MAX_ID = 252

# X-series control table (protocol 2.0): address, size in bytes
ADDR_TORQUE_ENABLE, LEN_TORQUE_ENABLE = 64, 1
ADDR_HARDWARE_ERROR, LEN_HARDWARE_ERROR = 70, 1
ADDR_GOAL_POSITION, LEN_GOAL_POSITION = 116, 4
ADDR_PRESENT_POSITION, LEN_PRESENT_POSITION = 132, 4

ERR_ALERT = 0x80  # status packet error byte: a hardware error is latched
HARDWARE_ERRORS = {0: "input voltage", 2: "overheating", 3: "motor encoder", 4: "electrical shock", 5: "overload"}

DEFAULT_BAUDRATE = 3000000
DEFAULT_RETRIES = 2
OPTION_KEYS = ("port", "baudrate", "timeout_ms", "retries", "joints")
JOINT_KEYS = ("id", "offset", "direction")


@dataclass(frozen=True)
class JointServo:
    """One actuated joint's servo: bus id, offset (rad) and direction (+1 / -1)."""

    name: str
    id: int
    offset: float
    direction: int


@dataclass(frozen=True)
class DynamixelConfig:
    port: str
    baudrate: int
    timeout_ms: float | None  # None: the SDK's own estimate
    retries: int
    joints: tuple[JointServo, ...]  # in hand.actuated order


def to_ticks(q: np.ndarray, offset: np.ndarray, direction: np.ndarray) -> np.ndarray:
    """Joint positions (rad) -> servo ticks (int64), nearest tick."""
    return np.rint((direction * q + offset) / RAD_PER_TICK).astype(np.int64)


def to_radians(ticks: np.ndarray, offset: np.ndarray, direction: np.ndarray) -> np.ndarray:
    """Servo ticks -> joint positions (rad)."""
    return direction * (np.asarray(ticks, dtype=float) * RAD_PER_TICK - offset)


def describe_hardware_error(bits: int) -> str:
    """Hardware Error Status bits -> "overload, overheating" (unknown bits by number)."""
    names = [HARDWARE_ERRORS.get(b, f"bit {b}") for b in range(8) if bits >> b & 1]
    return ", ".join(names)


# ------------------------------------------------------------------------------------------ config
def _number(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


def parse_options(hand, options: dict, source: str) -> DynamixelConfig:
    """The ``driver`` mapping (less ``type``) checked against the hand; every error names
    ``source`` and the field."""
    bad = sorted(set(options) - set(OPTION_KEYS))
    if bad:
        raise DriverConfigError(f"{source}: driver: unknown key(s) {bad} for type dynamixel "
                                f"(known: {list(OPTION_KEYS)})")
    port = options.get("port")
    if not isinstance(port, str) or not port.strip():
        raise DriverConfigError(f"{source}: driver.port must be a serial device path (e.g. /dev/ttyUSB0), got {port!r}")
    baud = options.get("baudrate", DEFAULT_BAUDRATE)
    if isinstance(baud, bool) or not isinstance(baud, int) or sdk.PortHandler(port).getCFlagBaud(baud) <= 0:
        raise DriverConfigError(f"{source}: driver.baudrate must be a baud rate the Dynamixel SDK supports "
                                f"(e.g. 57600, 1000000, 3000000, 4000000), got {baud!r}")
    timeout = options.get("timeout_ms")
    if timeout is not None and not (_number(timeout) and 0 < timeout <= 1000):
        raise DriverConfigError(f"{source}: driver.timeout_ms must be a number of milliseconds in (0, 1000], "
                                f"got {timeout!r}")
    retries = options.get("retries", DEFAULT_RETRIES)
    if isinstance(retries, bool) or not isinstance(retries, int) or not 1 <= retries <= 100:
        raise DriverConfigError(f"{source}: driver.retries must be an integer 1..100, got {retries!r}")
    actuated = list(hand.actuated)
    joints_doc = joint_specs(options.get("joints"), actuated, JOINT_KEYS, source)
    joints, by_id = [], {}
    for k, name in enumerate(actuated):
        spec, field = joints_doc[name], f"driver.joints.{name}"
        dxl_id = spec.get("id")
        if isinstance(dxl_id, bool) or not isinstance(dxl_id, int) or not 0 <= dxl_id <= MAX_ID:
            raise DriverConfigError(f"{source}: {field}.id must be an integer 0..{MAX_ID}, got {dxl_id!r}")
        if dxl_id in by_id:
            raise DriverConfigError(f"{source}: {field}.id: id {dxl_id} is also driver.joints.{by_id[dxl_id]}.id")
        by_id[dxl_id] = name
        offset = spec.get("offset", 0.0)
        if not _number(offset):
            raise DriverConfigError(f"{source}: {field}.offset must be a number of radians, got {offset!r}")
        direction = spec.get("direction", 1)
        if isinstance(direction, bool) or direction not in (1, -1):
            raise DriverConfigError(f"{source}: {field}.direction must be 1 or -1, got {direction!r}")
        # the joint's whole range must land inside one servo turn, or goals would wrap or be refused
        ends = to_ticks(np.array([hand.lower[k], hand.upper[k]]), float(offset), direction)
        lo, hi = int(ends.min()), int(ends.max())
        if lo < POSITION_TICKS[0] or hi > POSITION_TICKS[1]:
            raise DriverConfigError(
                f"{source}: {field}.offset: the joint's range [{hand.lower[k]:.4g}, {hand.upper[k]:.4g}] rad maps to "
                f"ticks [{lo}, {hi}], outside the servo's {POSITION_TICKS[0]}..{POSITION_TICKS[1]} (position control "
                f"mode); check offset and direction")
        joints.append(JointServo(name, dxl_id, float(offset), int(direction)))
    return DynamixelConfig(port, baud, None if timeout is None else float(timeout), retries, tuple(joints))


# ------------------------------------------------------------------------------------------ driver
class DynamixelDriver(HandDriver):
    """The hand's servos on one protocol 2.0 bus. Called from one thread (the servo loop); a lock
    still guards the port so that ``faults()`` from elsewhere cannot interleave packets."""

    kind = "dynamixel"

    def __init__(self, hand, config: DynamixelConfig) -> None:
        super().__init__(hand.actuated)
        self.config = config
        self.lower = np.asarray(hand.lower, dtype=float).copy()
        self.upper = np.asarray(hand.upper, dtype=float).copy()
        js = config.joints
        self.ids = [j.id for j in js]
        self._offset = np.array([j.offset for j in js])
        self._direction = np.array([j.direction for j in js], dtype=float)
        self._port = sdk.PortHandler(config.port)
        self._ph = sdk.PacketHandler(PROTOCOL)
        self._goal = sdk.GroupSyncWrite(self._port, self._ph, ADDR_GOAL_POSITION, LEN_GOAL_POSITION)
        self._torque = sdk.GroupSyncWrite(self._port, self._ph, ADDR_TORQUE_ENABLE, LEN_TORQUE_ENABLE)
        self._present = sdk.GroupSyncRead(self._port, self._ph, ADDR_PRESENT_POSITION, LEN_PRESENT_POSITION)
        for i in self.ids:  # insertion order = hand.actuated order = the sync read's answer order
            self._goal.addParam(i, [0] * LEN_GOAL_POSITION)
            self._torque.addParam(i, [0])
            self._present.addParam(i)
        self._lock = threading.RLock()
        self._open = False
        self._enabled = False
        self._misses = 0  # consecutive failed reads
        self._q = None  # the last good reading (rad)
        self._comm_fault: str | None = None
        self.models: dict[int, int] = {}

    # -- helpers
    def _where(self) -> str:
        return f"{self.config.port} at {self.config.baudrate} baud"

    def _label(self, k: int) -> str:
        j = self.config.joints[k]
        return f"joint {j.name} (id {j.id})"

    def _arm_timeout(self, status_bytes: int) -> None:
        """Start the wait for status packets: the configured timeout, else the SDK's estimate."""
        if self.config.timeout_ms is not None:
            self._port.setPacketTimeoutMillis(self.config.timeout_ms)
        else:
            self._port.setPacketTimeout(status_bytes)

    def _write_confirmed(self, dxl_id: int, addr: int, data: list[int]) -> tuple[int, int]:
        """WRITE to one servo and wait for its status packet: (SDK result, error byte)."""
        rc = self._ph.writeTxOnly(self._port, dxl_id, addr, len(data), data)
        if rc != sdk.COMM_SUCCESS:
            return rc, 0
        self._arm_timeout(11)
        _, rc, err = self._ph.readRx(self._port, dxl_id, 0)
        return rc, err

    def _read_one(self, dxl_id: int, addr: int, n: int) -> tuple[bytes | None, int, int]:
        """READ from one servo: (data or None, SDK result, error byte)."""
        rc = self._ph.readTx(self._port, dxl_id, addr, n)
        if rc != sdk.COMM_SUCCESS:
            return None, rc, 0
        self._arm_timeout(11 + n)
        data, rc, err = self._ph.readRx(self._port, dxl_id, n)
        if rc != sdk.COMM_SUCCESS or len(data) != n:
            return None, rc, err
        return bytes(data), rc, err

    def _sync_read_ticks(self) -> tuple[np.ndarray | None, str | None, list[int]]:
        """ONE sync read of Present Position: (ticks or None, what failed, indices of servos whose
        status carries an error)."""
        rc = self._present.txPacket()
        if rc != sdk.COMM_SUCCESS:
            return None, f"sync read not sent: {self._ph.getTxRxResult(rc)}", []
        if self.config.timeout_ms is not None:
            self._port.setPacketTimeoutMillis(self.config.timeout_ms)  # replaces the SDK's estimate
        ticks = np.zeros(self.n, dtype=np.int64)
        silent, flagged, first_rc = [], [], sdk.COMM_SUCCESS
        for k, dxl_id in enumerate(self.ids):
            # readRx per id, as GroupSyncRead.rxPacket does, but keeping each status's error byte
            data, rc, err = self._ph.readRx(self._port, dxl_id, LEN_PRESENT_POSITION)
            if rc != sdk.COMM_SUCCESS or len(data) != LEN_PRESENT_POSITION:
                silent.append(k)
                first_rc = rc if first_rc == sdk.COMM_SUCCESS else first_rc
                continue
            if err:
                flagged.append(k)
            ticks[k] = int.from_bytes(bytes(data), "little", signed=True)
        self._port.is_using = False
        if silent:
            # after one missing status the SDK also misses the rest (it discards them while it
            # waits for the missing one): name the first; faults() tells each servo apart
            after = f" and the {len(silent) - 1} servo(s) after it" if len(silent) > 1 else ""
            text = self._ph.getTxRxResult(first_rc) or f"SDK result {first_rc}"
            return None, f"no status from {self._label(silent[0])}{after}: {text}", flagged
        return ticks, None, flagged

    def _require_open(self) -> None:
        if not self._open:
            raise DriverFault(f"dynamixel on {self._where()}: port not open (call enable() first)")

    def _port_error(self, e: Exception) -> DriverFault:
        self._port.is_using = False  # an exception mid-transaction leaves the SDK's busy flag set
        self._comm_fault = f"dynamixel on {self._where()}: port error: {e}"
        return DriverFault(self._comm_fault)

    # -- life cycle
    def enable(self) -> None:
        """Open the port, ping every servo, hold the present positions (goal := present), torque on."""
        with self._lock:
            if self._enabled:
                return
            try:
                self._open_port()
                self._ping_all()
                ticks, problem, flagged = self._sync_read_ticks()
                if problem:
                    raise DriverFault(f"dynamixel on {self._where()}: {problem}")
                if flagged:
                    raise DriverFault(self._flagged_text(flagged))
                self._q = to_radians(ticks, self._offset, self._direction)
                # goals first: torque on must hold where the hand is, never jump to a stale goal
                self._send_goal_ticks(ticks)
                for k, dxl_id in enumerate(self.ids):
                    rc, err = self._write_confirmed(dxl_id, ADDR_TORQUE_ENABLE, [1])
                    if rc != sdk.COMM_SUCCESS or err:
                        why = self._ph.getTxRxResult(rc) if rc != sdk.COMM_SUCCESS else self._ph.getRxPacketError(err)
                        raise DriverFault(f"dynamixel on {self._where()}: torque on failed for {self._label(k)}: {why}")
            except PORT_ERRORS as e:
                self._torque_off_quietly()
                self._close_port()
                raise self._port_error(e) from e
            except DriverFault:
                self._torque_off_quietly()  # some servos may already hold torque
                self._close_port()
                raise
            self._enabled = True
            self._misses = 0
            self._comm_fault = None
            log.info("dynamixel: %d servos enabled on %s (models %s)", self.n, self._where(),
                     sorted(set(self.models.values())))

    def _open_port(self) -> None:
        if self._open:
            return
        try:
            ok = self._port.openPort() and self._port.setBaudRate(self.config.baudrate)
        except PORT_ERRORS as e:  # serial.SerialException: no such device, permission, busy
            raise DriverFault(f"dynamixel: cannot open {self._where()}: {e}") from e
        if not ok:
            raise DriverFault(f"dynamixel: cannot open {self._where()}")
        self._open = True

    def _ping_all(self) -> None:
        missing, result = [], ""
        for k, dxl_id in enumerate(self.ids):
            model, rc, err = self._ph.ping(self._port, dxl_id)
            if rc != sdk.COMM_SUCCESS:
                missing.append(self._label(k))
                result = result or self._ph.getTxRxResult(rc)
            else:
                self.models[dxl_id] = model
        if missing:
            raise DriverFault(f"dynamixel on {self._where()}: no answer to ping from {', '.join(missing)}: {result} "
                              f"(check power, cabling, id and baud rate)")

    def _send_goal_ticks(self, ticks: np.ndarray) -> None:
        for dxl_id, t in zip(self.ids, ticks):
            self._goal.changeParam(dxl_id, list(int(t).to_bytes(LEN_GOAL_POSITION, "little", signed=True)))
        rc = self._goal.txPacket()
        self._port.is_using = False
        if rc != sdk.COMM_SUCCESS:
            raise DriverFault(f"dynamixel on {self._where()}: sync write of goal position failed: "
                              f"{self._ph.getTxRxResult(rc)}")

    def read(self) -> np.ndarray:
        """Present positions (rad, hand.actuated order) from ONE sync read. A failed read returns
        the last good reading until ``retries`` consecutive failures, then raises DriverFault; a
        servo reporting a hardware error raises at once."""
        with self._lock:
            self._require_open()
            try:
                ticks, problem, flagged = self._sync_read_ticks()
            except PORT_ERRORS as e:
                raise self._port_error(e) from e
            if problem is None:
                self._misses = 0
                if flagged:
                    raise DriverFault(self._flagged_text(flagged))
                self._q = to_radians(ticks, self._offset, self._direction)
                return self._q.copy()
            self._misses += 1
            msg = f"dynamixel on {self._where()}: {problem}"
            if self._misses >= self.config.retries:
                self._comm_fault = f"{msg} ({self._misses} reads in a row)"
                raise DriverFault(self._comm_fault)
            log.warning("%s (read %d of %d allowed to fail)", msg, self._misses, self.config.retries - 1)
            return self._q.copy()

    def write(self, q: np.ndarray) -> None:
        """Goal positions (rad, hand.actuated order), clipped to the hand's limits (widened to the last
        measured position: ``HandDriver.reach``), as ONE sync write. Refused (DriverFault) while
        disabled."""
        q = np.asarray(q, dtype=float)
        if q.shape != (self.n,) or not np.all(np.isfinite(q)):
            raise ValueError(f"dynamixel: write needs {self.n} finite joint positions, got shape {q.shape}")
        ticks = to_ticks(np.clip(q, *self.reach(self.lower, self.upper, self._q)), self._offset, self._direction)
        # the config check keeps the limits inside one turn; this only guards the rounding at the ends
        ticks = np.clip(ticks, *POSITION_TICKS)
        with self._lock:
            self._require_open()
            if not self._enabled:
                # a servo that missed the torque-off would still follow a goal (as the Modbus driver)
                raise DriverFault(f"dynamixel on {self._where()}: write() while disabled (call enable() first)")
            try:
                self._send_goal_ticks(ticks)
            except PORT_ERRORS as e:
                raise self._port_error(e) from e

    def disable(self) -> None:
        """Torque off for every servo: one sync write (every servo that hears it stops at once),
        then a confirmed write per servo. Never raises: a port already gone is logged."""
        with self._lock:
            self._enabled = False
            if self._open:
                self._torque_off_quietly(confirm=True)

    def _torque_off_quietly(self, confirm: bool = False) -> None:
        if not self._open:
            return
        try:
            rc = self._torque.txPacket()  # params stay [0]: torque off
            self._port.is_using = False
            if rc != sdk.COMM_SUCCESS:
                log.warning("dynamixel on %s: torque-off sync write failed: %s", self._where(),
                            self._ph.getTxRxResult(rc))
            if not confirm:
                return
            silent = []
            for k, dxl_id in enumerate(self.ids):
                rc, _ = self._write_confirmed(dxl_id, ADDR_TORQUE_ENABLE, [0])
                if rc != sdk.COMM_SUCCESS:
                    silent.append(self._label(k))
            if silent:
                log.warning("dynamixel on %s: torque off not confirmed by %s", self._where(), ", ".join(silent))
        except PORT_ERRORS as e:
            self._port.is_using = False
            log.warning("dynamixel on %s: cannot send torque off (port gone?): %s", self._where(), e)

    def close(self) -> None:
        """Torque off if enabled, then release the port. Idempotent."""
        with self._lock:
            if self._enabled:
                self.disable()
            self._close_port()

    def _close_port(self) -> None:
        if not self._open:
            return
        self._open = False
        try:
            self._port.closePort()
        except PORT_ERRORS as e:
            log.warning("dynamixel on %s: closing the port: %s", self._where(), e)

    # -- reports
    def _flagged_text(self, flagged: list[int]) -> str:
        reports = self.faults()
        detail = "; ".join(reports) if reports else ", ".join(self._label(k) for k in flagged) + ": error in status"
        return f"dynamixel on {self._where()}: hardware error: {detail}"

    def faults(self) -> list[str]:
        """Each servo's Hardware Error Status (one READ per servo), as "joint X (id N): overload";
        a servo that does not answer, and the last communication fault, are listed too. Never raises."""
        with self._lock:
            out = [self._comm_fault] if self._comm_fault else []
            if not self._open:
                return out
            try:
                for k, dxl_id in enumerate(self.ids):
                    data, rc, _ = self._read_one(dxl_id, ADDR_HARDWARE_ERROR, LEN_HARDWARE_ERROR)
                    if data is None:
                        out.append(f"{self._label(k)}: no answer ({self._ph.getTxRxResult(rc)})")
                    elif data[0]:
                        out.append(f"{self._label(k)}: {describe_hardware_error(data[0])}")
            except PORT_ERRORS as e:
                self._port.is_using = False
                msg = f"dynamixel on {self._where()}: port error: {e}"
                if msg != self._comm_fault:
                    out.append(msg)
            return out

    def info(self) -> dict:
        return {"type": self.kind, "port": self.config.port, "baudrate": self.config.baudrate, "protocol": PROTOCOL,
                "ids": {j.name: j.id for j in self.config.joints}, "enabled": self._enabled,
                "models": dict(self.models)}


def from_config(hand, options: dict, source: str) -> HandDriver:
    """The factory ``open_driver`` calls for ``type: dynamixel`` (see teleop/drivers/base.py)."""
    if sdk is None:
        raise DriverConfigError(f"{source}: driver.type dynamixel needs the Dynamixel SDK: pip install dynamixel-sdk")
    return DynamixelDriver(hand, parse_options(hand, dict(options), source))
