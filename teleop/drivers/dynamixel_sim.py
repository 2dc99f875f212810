"""A Dynamixel protocol 2.0 bus on a pseudo-terminal: X-series servos at the byte level, for driver
tests and for trying a hand config without the hand.

``DynamixelSim(ids).start()`` opens a pty (``os.openpty()``); the driver opens ``sim.path`` (the
slave's device path) exactly as it would open ``/dev/ttyUSB0``. A thread reads the master side,
parses instruction packets (header FF FF FD 00, id, length, instruction, params, CRC-16 with byte
stuffing FF FF FD -> FF FF FD FD) and answers with status packets (0x55) as a set of X-series servos
would: PING, READ, WRITE, REBOOT, SYNC_READ (each listed servo answers in the order of the id list)
and SYNC_WRITE (no answer). Every packet is recorded (``received``), and every servo keeps its write
history with timestamps, so tests can check the bytes a real hand would see.

Servo model (units: ticks, 4096 per revolution; seconds): Present Position follows Goal Position
with a first-order lag (time constant ``tau``) while Torque Enable is 1, and stays put otherwise.
Failure injection: ``stop_answering(ids)`` (a servo off the bus: it neither hears nor answers),
``set_hardware_error(id, bits)`` (Hardware Error Status, the alert bit 0x80 in every status packet,
and torque off when a bit is in the Shutdown mask, as the firmware does).

Not modelled (what a real bus adds): wire time at the baud rate, the USB adapter's latency timer,
Return Delay Time, noise and partial packets, changes of ID / baud rate, operating modes other than
position control, velocity / current limits and profiles, load.

Run ``python -m teleop.drivers.dynamixel_sim --ids 0 1 2``: logs the pty path (first line on stdout)
and serves until Ctrl-C.
"""
from __future__ import annotations

import argparse
import logging
import math
import os
import select
import signal
import sys
import threading
import time
import tty
from collections import deque
from dataclasses import dataclass, field
from typing import Callable, Iterable, NamedTuple

log = logging.getLogger(__name__)

HEADER = b"\xff\xff\xfd\x00"
BROADCAST_ID = 0xFE
MAX_ID = 252
MAX_LENGTH = 1024  # the SDK's packet buffer; a longer length field is garbage

# instructions
PING, READ, WRITE, REBOOT, STATUS, SYNC_READ, SYNC_WRITE = 0x01, 0x02, 0x03, 0x08, 0x55, 0x82, 0x83

# status packet error byte: the alert bit, and the error number in the low 7 bits
ERR_ALERT = 0x80
ERR_RESULT_FAIL, ERR_INSTRUCTION, ERR_CRC, ERR_DATA_RANGE, ERR_DATA_LENGTH, ERR_DATA_LIMIT, ERR_ACCESS = range(1, 8)

# X-series control table (protocol 2.0), the addresses the simulator gives meaning to
ADDR_MODEL_NUMBER = 0  # 2 bytes
ADDR_FIRMWARE = 6
ADDR_ID = 7
ADDR_BAUD_RATE = 8
ADDR_RETURN_DELAY = 9
ADDR_OPERATING_MODE = 11
ADDR_SHUTDOWN = 63
ADDR_TORQUE_ENABLE = 64
ADDR_STATUS_RETURN_LEVEL = 68
ADDR_HARDWARE_ERROR = 70
ADDR_GOAL_POSITION = 116  # 4 bytes, signed
ADDR_MOVING = 122
ADDR_PRESENT_POSITION = 132  # 4 bytes, signed
TABLE_SIZE = 147  # up to Present Temperature (146)
EEPROM_END = 64  # addresses below: writable only while torque is off
READ_ONLY = set(range(0, 7)) | {ADDR_HARDWARE_ERROR, 69} | set(range(120, TABLE_SIZE))
NOT_MODELLED = {ADDR_ID, ADDR_BAUD_RATE}  # the simulator cannot re-address or re-clock a servo

XL330_M288 = 1200  # model number answered to PING
DEFAULT_SHUTDOWN = 0x34  # overheating | electrical shock | overload: the firmware's default


# ---------------------------------------------------------------------------------------------- CRC
def _crc_table() -> list[int]:
    """CRC-16 (polynomial 0x8005, no reflection, initial value 0), the table of the Dynamixel
    protocol 2.0 spec and of the SDK's ``updateCRC``."""
    table = []
    for i in range(256):
        crc = i << 8
        for _ in range(8):
            crc = (crc << 1) ^ 0x8005 if crc & 0x8000 else crc << 1
        table.append(crc & 0xFFFF)
    return table


CRC_TABLE = _crc_table()


def crc16(data: bytes | Iterable[int], crc: int = 0) -> int:
    """The protocol 2.0 CRC of ``data`` (header to last parameter, as on the wire: stuffed)."""
    for b in data:
        crc = ((crc << 8) ^ CRC_TABLE[((crc >> 8) ^ b) & 0xFF]) & 0xFFFF
    return crc


# ------------------------------------------------------------------------------------ byte stuffing
def stuff(body: bytes) -> bytes:
    """Instruction + parameters as sent: FD added after every FF FF FD (so no header appears inside)."""
    out = bytearray()
    for i, b in enumerate(body):
        out.append(b)
        if b == 0xFD and i >= 2 and body[i - 2] == 0xFF and body[i - 1] == 0xFF:
            out.append(0xFD)
    return bytes(out)


def unstuff(body: bytes) -> bytes:
    """The inverse of ``stuff``: FF FF FD FD -> FF FF FD."""
    out = bytearray()
    i, n = 0, len(body)
    while i < n:
        b = body[i]
        out.append(b)
        if b == 0xFD and i >= 2 and body[i - 2] == 0xFF and body[i - 1] == 0xFF and i + 1 < n and body[i + 1] == 0xFD:
            i += 1  # the stuffed FD
        i += 1
    return bytes(out)


def packet(dxl_id: int, body: bytes) -> bytes:
    """A whole packet on the wire: header, id, length (of the stuffed body + CRC), body, CRC."""
    s = stuff(body)
    length = len(s) + 2
    head = HEADER + bytes((dxl_id, length & 0xFF, length >> 8)) + s
    crc = crc16(head)
    return head + bytes((crc & 0xFF, crc >> 8))


def instruction_packet(dxl_id: int, instruction: int, params: bytes = b"") -> bytes:
    return packet(dxl_id, bytes((instruction,)) + bytes(params))


def status_packet(dxl_id: int, error: int, params: bytes = b"") -> bytes:
    return packet(dxl_id, bytes((STATUS, error)) + bytes(params))


class Packet(NamedTuple):
    """A packet as received: ``params`` unstuffed, ``raw`` the bytes on the wire, ``t`` monotonic s."""

    t: float
    id: int
    instruction: int
    params: bytes
    raw: bytes
    crc_ok: bool


class PacketParser:
    """Splits a byte stream into packets, whatever the chunks (one byte at a time included); skips
    garbage up to the next header, and drops a partial packet left alone for ``stale_s`` (a real
    servo's receive timeout) so that one lost byte cannot swallow the packets after it."""

    def __init__(self, stale_s: float = 0.1) -> None:
        self._buf = bytearray()
        self._last = 0.0
        self.stale_s = stale_s

    def feed(self, data: bytes, now: float | None = None) -> list[Packet]:
        now = time.monotonic() if now is None else now
        if self._buf and now - self._last > self.stale_s:
            self._buf.clear()
        self._last = now
        self._buf += data
        out = []
        buf = self._buf
        while True:
            start = buf.find(HEADER)
            if start < 0:
                del buf[:max(0, len(buf) - 3)]  # keep what may be the start of a header
                break
            del buf[:start]
            if len(buf) < 7:
                break
            length = buf[5] | buf[6] << 8
            if not 3 <= length <= MAX_LENGTH:
                del buf[0]  # not a packet: look for the next header
                continue
            total = 7 + length
            if len(buf) < total:
                break
            raw = bytes(buf[:total])
            del buf[:total]
            ok = crc16(raw[:-2]) == (raw[-2] | raw[-1] << 8)
            body = unstuff(raw[7:-2])
            out.append(Packet(now, raw[4], body[0], body[1:], raw, ok))
        return out


def decode_sync_write(params: bytes) -> tuple[int, int, dict[int, bytes]]:
    """SYNC_WRITE parameters -> (address, length, {id: data})."""
    addr, n = params[0] | params[1] << 8, params[2] | params[3] << 8
    rest = params[4:]
    return addr, n, {rest[i]: bytes(rest[i + 1:i + 1 + n]) for i in range(0, len(rest) - n, n + 1)}


def decode_sync_read(params: bytes) -> tuple[int, int, list[int]]:
    """SYNC_READ parameters -> (address, length, [ids in answer order])."""
    return params[0] | params[1] << 8, params[2] | params[3] << 8, list(params[4:])


# ------------------------------------------------------------------------------------------- servo
@dataclass
class SimServo:
    """One X-series servo: its control table (bytes), and its position as a float in ticks."""

    id: int
    tau: float
    present: float
    model_number: int = XL330_M288
    answering: bool = True
    table: bytearray = field(default_factory=lambda: bytearray(TABLE_SIZE))
    writes: deque = field(default_factory=deque)  # (t, address, data bytes), every WRITE / SYNC_WRITE
    _t: float | None = None

    def __post_init__(self) -> None:
        t = self.table
        t[ADDR_MODEL_NUMBER:ADDR_MODEL_NUMBER + 2] = self.model_number.to_bytes(2, "little")
        t[ADDR_FIRMWARE] = 52
        t[ADDR_ID] = self.id
        t[ADDR_BAUD_RATE] = 1
        t[ADDR_OPERATING_MODE] = 3  # position control
        t[ADDR_SHUTDOWN] = DEFAULT_SHUTDOWN
        t[ADDR_STATUS_RETURN_LEVEL] = 2
        self._set4(ADDR_GOAL_POSITION, round(self.present))  # at power-up the goal is where it stands
        self._set4(ADDR_PRESENT_POSITION, round(self.present))

    def _get4(self, addr: int) -> int:
        return int.from_bytes(self.table[addr:addr + 4], "little", signed=True)

    def _set4(self, addr: int, value: int) -> None:
        self.table[addr:addr + 4] = int(value).to_bytes(4, "little", signed=True)

    @property
    def torque(self) -> bool:
        return bool(self.table[ADDR_TORQUE_ENABLE])

    @property
    def goal(self) -> int:
        return self._get4(ADDR_GOAL_POSITION)

    @property
    def hardware_error(self) -> int:
        return self.table[ADDR_HARDWARE_ERROR]

    def advance(self, now: float) -> None:
        """First-order motion towards the goal since the last call, while torque is on."""
        if self._t is not None and self.torque:
            k = 1.0 - math.exp(-(now - self._t) / self.tau)
            self.present += k * (self.goal - self.present)
        self._t = now
        self._set4(ADDR_PRESENT_POSITION, round(self.present))
        self.table[ADDR_MOVING] = int(abs(self.goal - self.present) > 1.0)

    def error_byte(self, number: int = 0) -> int:
        return number | (ERR_ALERT if self.hardware_error else 0)

    def read(self, addr: int, n: int) -> tuple[int, bytes]:
        if n < 1 or addr + n > TABLE_SIZE:
            return ERR_ACCESS, b""
        return 0, bytes(self.table[addr:addr + n])

    def write(self, addr: int, data: bytes, now: float) -> int:
        """Apply a write as the firmware would: all or nothing; the error number (0: done)."""
        span = range(addr, addr + len(data))
        if not data or addr + len(data) > TABLE_SIZE or any(a in READ_ONLY or a in NOT_MODELLED for a in span):
            return ERR_ACCESS
        if self.torque and addr < EEPROM_END:
            return ERR_ACCESS  # EEPROM is locked while torque is on
        self.writes.append((now, addr, bytes(data)))
        self.table[addr:addr + len(data)] = data
        if self.hardware_error & self.table[ADDR_SHUTDOWN]:
            self.table[ADDR_TORQUE_ENABLE] = 0  # a latched shutdown error: torque stays off until reboot
        return 0


# ----------------------------------------------------------------------------------------- the bus
class DynamixelSim:
    """X-series servos ``ids`` behind a pseudo-terminal. ``start()`` opens it; the driver opens
    ``path``. ``start`` (ticks, one value or {id: ticks}) is where the servos stand at power-up;
    ``tau`` (s) their first-order time constant; ``keep``: how many packets (and writes per servo)
    the records hold (None: all; a long-running simulator needs a bound)."""

    def __init__(self, ids: Iterable[int], tau: float = 0.03, start: int | dict = 2048,
                 model_number: int = XL330_M288, keep: int | None = None) -> None:
        ids = list(ids)
        if not ids or len(set(ids)) != len(ids) or not all(0 <= i <= MAX_ID for i in ids):
            raise ValueError(f"servo ids must be distinct integers 0..{MAX_ID}, got {ids}")
        self.servos = {i: SimServo(i, tau, float(start[i] if isinstance(start, dict) else start), model_number,
                                   writes=deque(maxlen=keep)) for i in ids}
        self.received: deque[Packet] = deque(maxlen=keep)
        self.path: str | None = None
        self._lock = threading.RLock()
        self._parser = PacketParser()
        self._thread: threading.Thread | None = None
        self._fds: tuple[int, ...] = ()

    # -- life cycle
    def start(self) -> "DynamixelSim":
        master, slave = os.openpty()
        tty.setraw(slave)  # no echo, no line editing: the bytes pass as they are
        os.set_blocking(master, False)  # a reply nobody reads is dropped, never blocks the bus
        wake_r, wake_w = os.pipe()
        self._master, self._slave, self._wake_w = master, slave, wake_w
        self._fds = (master, slave, wake_r, wake_w)
        # the slave stays open here so that the driver closing and reopening the port is harmless
        self.path = os.ttyname(slave)
        self._thread = threading.Thread(target=self._run, args=(wake_r,), name="dynamixel-sim", daemon=True)
        self._thread.start()
        log.debug("dynamixel sim: servos %s on %s", sorted(self.servos), self.path)
        return self

    def close(self) -> None:
        """Stop serving and close the pty: the driver's port is then gone (EIO), as when the USB
        adapter is pulled. Idempotent."""
        if self._thread is None:
            return
        os.write(self._wake_w, b"x")
        self._thread.join(2.0)
        self._thread = None
        for fd in self._fds:
            try:
                os.close(fd)
            except OSError:
                pass
        self._fds = ()

    def __enter__(self) -> "DynamixelSim":
        return self.start() if self._thread is None else self

    def __exit__(self, *exc) -> None:
        self.close()

    # -- what tests look at
    def servo(self, dxl_id: int) -> SimServo:
        return self.servos[dxl_id]

    def packets(self, instruction: int | None = None) -> list[Packet]:
        with self._lock:
            return [p for p in self.received if instruction is None or p.instruction == instruction]

    def clear(self) -> None:
        """Forget what was received (packets and write histories)."""
        with self._lock:
            self.received.clear()
            for s in self.servos.values():
                s.writes.clear()

    def present_ticks(self, dxl_id: int) -> int:
        with self._lock:
            s = self.servos[dxl_id]
            s.advance(time.monotonic())
            return round(s.present)

    def wait_until(self, predicate: Callable[["DynamixelSim"], bool], timeout: float = 1.0) -> bool:
        """Poll ``predicate(self)`` until true or ``timeout`` s (writes without status packets reach
        the simulator a little after the driver returns)."""
        t_end = time.monotonic() + timeout
        while True:
            with self._lock:
                if predicate(self):
                    return True
            if time.monotonic() > t_end:
                return False
            time.sleep(0.001)

    # -- failure injection
    def stop_answering(self, ids: Iterable[int] | None = None) -> None:
        """The servos (all: None) go off the bus: they neither execute nor answer anything."""
        self._set_answering(ids, False)

    def resume_answering(self, ids: Iterable[int] | None = None) -> None:
        self._set_answering(ids, True)

    def _set_answering(self, ids, value: bool) -> None:
        with self._lock:
            for i in (self.servos if ids is None else ids):
                self.servos[i].answering = value

    def set_hardware_error(self, dxl_id: int, bits: int) -> None:
        """Hardware Error Status bits (0x01 input voltage, 0x04 overheating, 0x08 motor encoder,
        0x10 electrical shock, 0x20 overload); a bit in the Shutdown mask turns torque off."""
        with self._lock:
            s = self.servos[dxl_id]
            s.advance(time.monotonic())
            s.table[ADDR_HARDWARE_ERROR] = bits & 0xFF
            if bits & s.table[ADDR_SHUTDOWN]:
                s.table[ADDR_TORQUE_ENABLE] = 0

    def set_present(self, dxl_id: int, ticks: float) -> None:
        """Move a servo by hand (torque off: someone turns the joint)."""
        with self._lock:
            s = self.servos[dxl_id]
            s.advance(time.monotonic())
            s.present = float(ticks)
            s.advance(time.monotonic())

    # -- the serving thread
    def _run(self, wake_r: int) -> None:
        while True:
            try:
                ready, _, _ = select.select([self._master, wake_r], [], [], 0.5)
            except (OSError, ValueError):
                return
            if wake_r in ready:
                return
            if not ready:
                continue
            try:
                data = os.read(self._master, 4096)
            except BlockingIOError:
                continue
            except OSError:  # EIO: no slave open (cannot happen while we hold it) -> wait
                time.sleep(0.01)
                continue
            now = time.monotonic()
            with self._lock:
                replies = b"".join(self._handle(p, now) for p in self._parser.feed(data, now))
            if replies:
                self._send(replies)

    def _send(self, data: bytes) -> None:
        view = memoryview(data)
        while view:
            try:
                view = view[os.write(self._master, view):]
            except BlockingIOError:
                log.debug("dynamixel sim: %d reply bytes dropped (nobody reads the port)", len(view))
                return
            except OSError:
                return

    def _handle(self, p: Packet, now: float) -> bytes:
        self.received.append(p)
        for s in self.servos.values():
            s.advance(now)
        targets = [s for s in self.servos.values() if s.answering and (p.id == BROADCAST_ID or s.id == p.id)]
        if not p.crc_ok:
            # a unicast packet with a bad CRC gets a CRC error; a broadcast one is dropped
            return b"".join(status_packet(s.id, s.error_byte(ERR_CRC)) for s in targets if p.id != BROADCAST_ID)
        inst, prm = p.instruction, p.params
        if inst == PING:
            return b"".join(status_packet(s.id, s.error_byte(), s.table[0:2] + s.table[ADDR_FIRMWARE:ADDR_FIRMWARE + 1])
                            for s in sorted(targets, key=lambda s: s.id))
        if inst == SYNC_WRITE:
            if p.id != BROADCAST_ID or len(prm) < 4:
                return b""
            addr, n, items = decode_sync_write(prm)
            for i, data in items.items():
                s = self.servos.get(i)
                if s is not None and s.answering and len(data) == n:
                    s.write(addr, data, now)
            return b""
        if inst == SYNC_READ:
            if p.id != BROADCAST_ID or len(prm) < 4:
                return b""
            addr, n, ids = decode_sync_read(prm)
            out = []
            for i in ids:  # answers in the order of the id list, as each servo waits for the one before
                s = self.servos.get(i)
                if s is not None and s.answering:
                    err, data = s.read(addr, n)
                    out.append(status_packet(i, s.error_byte(err), data))
            return b"".join(out)
        if not targets:
            return b""
        if inst == READ:
            if len(prm) != 4 or p.id == BROADCAST_ID:
                return b"".join(status_packet(s.id, s.error_byte(ERR_DATA_LENGTH)) for s in targets)
            s = targets[0]
            err, data = s.read(prm[0] | prm[1] << 8, prm[2] | prm[3] << 8)
            return status_packet(s.id, s.error_byte(err), data) if s.table[ADDR_STATUS_RETURN_LEVEL] >= 1 else b""
        if inst == WRITE:
            out = []
            for s in targets:
                err = s.write(prm[0] | prm[1] << 8, prm[2:], now) if len(prm) > 2 else ERR_DATA_LENGTH
                if p.id != BROADCAST_ID and s.table[ADDR_STATUS_RETURN_LEVEL] >= 2:
                    out.append(status_packet(s.id, s.error_byte(err)))
            return b"".join(out)
        if inst == REBOOT:
            for s in targets:
                s.table[ADDR_HARDWARE_ERROR] = 0
                s.table[ADDR_TORQUE_ENABLE] = 0
            return b"".join(status_packet(s.id, 0) for s in targets if p.id != BROADCAST_ID)
        return b"".join(status_packet(s.id, s.error_byte(ERR_INSTRUCTION)) for s in targets if p.id != BROADCAST_ID)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m teleop.drivers.dynamixel_sim",
                                 description="Simulated Dynamixel X-series servos (protocol 2.0) on a pseudo-terminal. "
                                             "Logs the pty path on the first line of stdout; point a hand config's "
                                             "driver.port at it. Ctrl-C stops.")
    ap.add_argument("--ids", type=int, nargs="+", required=True, help="servo ids (0..252)")
    ap.add_argument("--tau", type=float, default=0.03, help="first-order time constant of the servos, s (default 0.03)")
    ap.add_argument("--start", type=int, default=2048, help="present position at power-up, ticks (default 2048)")
    ap.add_argument("-v", "--verbose", action="store_true", help="log every packet")
    args = ap.parse_args(argv)
    # the path alone on stdout's first line, so a script can read it; the rest is diagnostics
    logging.basicConfig(level=logging.DEBUG if args.verbose else logging.INFO, format="%(message)s", stream=sys.stdout)
    try:
        sim = DynamixelSim(args.ids, tau=args.tau, start=args.start, keep=10000).start()
    except ValueError as e:
        ap.error(str(e))
    log.info("%s", sim.path)
    log.info("serving servos %s (protocol 2.0, X-series control table) until Ctrl-C", args.ids)
    sys.stdout.flush()
    done = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: done.set())
    try:
        while not done.wait(1.0):
            if args.verbose:
                for p in sim.packets():
                    log.debug("id %d inst 0x%02x params %s", p.id, p.instruction, p.params.hex(" "))
                sim.clear()
    except KeyboardInterrupt:
        pass
    sim.close()
    log.info("stopped")
    return 0


if __name__ == "__main__":
    sys.exit(main())
