"""A robot hand on Modbus (Inspire RH56 series and alike): positions as 16-bit holding registers.

pymodbus's synchronous client (``ModbusTcpClient``; ``ModbusSerialClient`` for RTU) from the bridge's
servo thread. Per servo tick: ``write`` is ONE "write multiple registers" (function 16) of the goal
block, ``read`` is ONE "read holding registers" (function 3) of the present block; every request is
tried once (no pymodbus retries: a late retry is worth less than the next tick's request), and
``retries`` consecutive failed requests raise ``DriverFault``. Only ``hand.actuated``, ``hand.lower``
and ``hand.upper`` (radians) are used from the hand.

Config (the hand YAML's ``driver`` mapping)::

    driver:
      type: modbus
      transport: tcp            # tcp (default) | rtu
      host: 192.168.11.210      # tcp: the hand's address (required)
      port: 6000                # tcp: port (default 502, the Modbus/TCP port; Inspire hands use 6000)
                                # rtu: the serial device (required), e.g. /dev/ttyUSB0, or a pyserial
                                #      URL such as socket://host:port (RTU frames over TCP)
      baudrate: 115200          # rtu only (default 115200)
      parity: N                 # rtu only: N (default) | E | O
      stopbits: 1               # rtu only: 1 (default) | 2
      unit: 1                   # Modbus unit / slave / device id, 0..255 (default 1)
      timeout_ms: 50            # per request (default 50): a silent hand costs the loop this much
      retries: 2                # consecutive failed requests (read or write) that raise DriverFault
                                # (default 2; 1 = the first failure)
      registers:
        goal: 1486              # first holding register of the goal positions (required)
        present: 1546           # first holding register of the measured positions (required)
        enable: null            # optional torque on/off, written 1/0: a holding register (an integer
                                # or {register: N}, function 6) or a coil ({coil: N}, function 5);
                                # null (default): none, disable() then stops the hand where it is
        error: 1606             # optional: first register of per-joint error codes (0 = no error)
      joints:                   # every actuated joint of the hand, exactly once
        # index: the joint's offset in the goal/present/error blocks (0..n-1, each once);
        # raw_min < raw_max: register range (0..65535); radians linear between
        # (raw_min, rad_at_min) and (raw_max, rad_at_max): rad_at_min > rad_at_max reverses it
        pinky_proximal_joint: {index: 0, raw_min: 0, raw_max: 1000, rad_at_min: 1.47, rad_at_max: 0.0}

Inspire RH56 (right hand, dex-urdf joint names; 1000 = open, 0 = closed)::

      joints:
        pinky_proximal_joint:       {index: 0, raw_min: 0, raw_max: 1000, rad_at_min: 1.47,  rad_at_max: 0.0}
        ring_proximal_joint:        {index: 1, raw_min: 0, raw_max: 1000, rad_at_min: 1.47,  rad_at_max: 0.0}
        middle_proximal_joint:      {index: 2, raw_min: 0, raw_max: 1000, rad_at_min: 1.47,  rad_at_max: 0.0}
        index_proximal_joint:       {index: 3, raw_min: 0, raw_max: 1000, rad_at_min: 1.47,  rad_at_max: 0.0}
        thumb_proximal_pitch_joint: {index: 4, raw_min: 0, raw_max: 1000, rad_at_min: 0.6,   rad_at_max: 0.0}
        thumb_proximal_yaw_joint:   {index: 5, raw_min: 0, raw_max: 1000, rad_at_min: 1.308, rad_at_max: 0.0}

(the thumb's directions are to be checked on the hand itself.)
"""
from __future__ import annotations

import inspect
import logging
import math
import socket
from dataclasses import dataclass

import numpy as np

from teleop.drivers.base import DriverConfigError, DriverFault, HandDriver, joint_specs

log = logging.getLogger(__name__)

KEYS = {"transport", "host", "port", "baudrate", "parity", "stopbits", "unit", "timeout_ms", "retries",
        "registers", "joints"}
RTU_ONLY = ("baudrate", "parity", "stopbits")
REGISTER_KEYS = {"goal", "present", "enable", "error"}
JOINT_KEYS = ("index", "raw_min", "raw_max", "rad_at_min", "rad_at_max")
MAX_BLOCK = 123  # registers one "write multiple registers" request can carry


@dataclass(frozen=True)
class JointMap:
    """Per actuated joint (``hand.actuated`` order): its offset in the register blocks and the linear
    map raw <-> radians."""

    index: np.ndarray  # (n,) int: offset in the goal / present / error blocks
    raw_min: np.ndarray  # (n,) float, register units
    raw_max: np.ndarray
    rad_at_min: np.ndarray  # (n,) float, radians (prismatic: metres)
    rad_at_max: np.ndarray

    def to_raw(self, q: np.ndarray) -> np.ndarray:
        """Radians -> register values, rounded and clipped to raw_min..raw_max (int64)."""
        raw = self.raw_min + (q - self.rad_at_min) * self._raw_per_rad()
        return np.clip(np.rint(raw), self.raw_min, self.raw_max).astype(np.int64)

    def to_rad(self, raw: np.ndarray) -> np.ndarray:
        """Register values -> radians (not clipped: the hand's word, as it is)."""
        return self.rad_at_min + (raw - self.raw_min) / self._raw_per_rad()

    def _raw_per_rad(self) -> np.ndarray:
        return (self.raw_max - self.raw_min) / (self.rad_at_max - self.rad_at_min)


@dataclass(frozen=True)
class ModbusConfig:
    """A validated ``driver`` mapping (see the module docstring); times in seconds."""

    transport: str  # "tcp" | "rtu"
    host: str | None  # tcp
    port: int | str  # tcp port, or the serial device / pyserial URL
    baudrate: int
    parity: str
    stopbits: int
    unit: int
    timeout: float  # seconds
    retries: int
    goal: int
    present: int
    enable: tuple[str, int] | None  # ("register" | "coil", address)
    error: int | None
    joints: JointMap

    @property
    def endpoint(self) -> str:
        return f"{self.host}:{self.port}" if self.transport == "tcp" else str(self.port)


def _is_int(v) -> bool:
    return isinstance(v, int) and not isinstance(v, bool)


def _is_num(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


def parse_config(hand, options: dict, source: str) -> ModbusConfig:
    """Validate the ``driver`` mapping (without ``type``); every error names ``source`` and the field."""
    names = list(hand.actuated)
    n = len(names)

    def bad(field: str, why: str, got=None) -> DriverConfigError:
        return DriverConfigError(f"{source}: driver.{field} {why}" + ("" if got is None else f", got {got!r}"))

    def opt(field: str, default, ok, why: str):
        """``options[field]`` (else ``default``), which must pass ``ok``."""
        v = options.get(field, default)
        if not ok(v):
            raise bad(field, why, v)
        return v

    unknown = sorted(set(options) - KEYS)
    if unknown:
        raise DriverConfigError(f"{source}: driver: unknown key(s) {unknown} for type modbus (known: {sorted(KEYS)})")
    transport = opt("transport", "tcp", lambda v: v in ("tcp", "rtu"), "must be 'tcp' or 'rtu'")
    if transport == "tcp":
        for k in RTU_ONLY:
            if k in options:
                raise bad(k, "is for transport rtu only (this driver's transport is tcp)")
        host = opt("host", None, lambda v: isinstance(v, str) and v != "",
                   "must be the hand's address (a host name or IP) for transport tcp")
        port = opt("port", 502, lambda v: _is_int(v) and 1 <= v <= 65535, "must be a TCP port 1..65535 for transport tcp")
    else:
        if "host" in options:
            raise bad("host", "is for transport tcp only (rtu: give the serial device as driver.port)")
        host = None
        port = opt("port", None, lambda v: isinstance(v, str) and v != "",
                   "must be the serial device (e.g. /dev/ttyUSB0) for transport rtu")
    baudrate = opt("baudrate", 115200, lambda v: _is_int(v) and 300 <= v <= 10_000_000,
                   "must be an integer number of bits per second (e.g. 115200)")
    parity = opt("parity", "N", lambda v: v in ("N", "E", "O"), "must be 'N', 'E' or 'O'")
    stopbits = opt("stopbits", 1, lambda v: v in (1, 2) and not isinstance(v, bool), "must be 1 or 2")
    unit = opt("unit", 1, lambda v: _is_int(v) and 0 <= v <= 255, "must be a Modbus unit id 0..255")
    timeout_ms = opt("timeout_ms", 50, lambda v: _is_num(v) and 0 < v <= 10_000,
                     "must be a number of milliseconds in (0, 10000]")
    retries = opt("retries", 2, lambda v: _is_int(v) and 1 <= v <= 1000,
                  "must be an integer 1..1000 (consecutive failed requests before a fault)")

    regs = options.get("registers")
    if not isinstance(regs, dict):
        raise bad("registers", "must be a mapping with goal and present (and optionally enable, error)", regs)
    unknown = sorted(set(regs) - REGISTER_KEYS)
    if unknown:
        raise DriverConfigError(f"{source}: driver.registers: unknown key(s) {unknown} "
                                f"(known: {sorted(REGISTER_KEYS)})")

    def address(field: str, v, span: int = 1) -> int:
        if not _is_int(v) or not 0 <= v <= 65535:
            raise bad(field, "must be an integer 0..65535", v)
        if v + span - 1 > 65535:
            raise bad(field, f"+ {span} registers runs past register 65535", v)
        return v

    blocks = {}
    for key in ("goal", "present"):
        if regs.get(key) is None:
            raise bad(f"registers.{key}", "is required: the first holding register of the block (integer 0..65535)")
        blocks[key] = address(f"registers.{key}", regs[key], n)
    if regs.get("error") is not None:
        blocks["error"] = address("registers.error", regs["error"], n)
    enable = regs.get("enable")
    if enable is not None:
        if _is_int(enable):
            enable = ("register", address("registers.enable", enable))
        elif isinstance(enable, dict) and len(enable) == 1 and next(iter(enable)) in ("register", "coil"):
            kind, v = next(iter(enable.items()))
            enable = (kind, address(f"registers.enable.{kind}", v))
        else:
            raise bad("registers.enable", "must be null, a register address, {register: N} or {coil: N}", enable)
    # the blocks (and a register enable) must not alias each other: a goal write would move "present"
    spans = [(k, a, a + n) for k, a in blocks.items()]
    if enable is not None and enable[0] == "register":
        spans.append(("enable", enable[1], enable[1] + 1))
    for i, (k1, a1, e1) in enumerate(spans):
        for k2, a2, e2 in spans[i + 1:]:
            if a1 < e2 and a2 < e1:
                raise DriverConfigError(f"{source}: driver.registers.{k2} ({a2}..{e2 - 1}) overlaps "
                                        f"driver.registers.{k1} ({a1}..{e1 - 1}) for {n} joints")
    if n > MAX_BLOCK:
        raise DriverConfigError(f"{source}: driver.joints: {n} actuated joints do not fit one Modbus request "
                                f"(at most {MAX_BLOCK})")

    joints = _parse_joints(options.get("joints"), names, source)
    return ModbusConfig(transport, host, port, baudrate, parity, stopbits, unit, float(timeout_ms) / 1000.0,
                        retries, blocks["goal"], blocks["present"], enable, blocks.get("error"), joints)


def _parse_joints(doc, names: list[str], source: str) -> JointMap:
    n = len(names)
    doc = joint_specs(doc, names, JOINT_KEYS, source, required=JOINT_KEYS)
    cols = {k: np.zeros(n) for k in JOINT_KEYS}
    by_index: dict[int, str] = {}
    for i, name in enumerate(names):
        spec, where = doc[name], f"{source}: driver.joints.{name}"
        idx = spec["index"]
        if not _is_int(idx) or not 0 <= idx < n:
            raise DriverConfigError(f"{where}.index must be an integer 0..{n - 1} (its offset in the register "
                                    f"blocks), got {idx!r}")
        if idx in by_index:
            raise DriverConfigError(f"{where}.index: register offset {idx} is used twice (also by "
                                    f"driver.joints.{by_index[idx]})")
        by_index[idx] = name
        for k in ("raw_min", "raw_max"):
            if not _is_int(spec[k]) or not 0 <= spec[k] <= 65535:
                raise DriverConfigError(f"{where}.{k} must be an integer 0..65535, got {spec[k]!r}")
        if not spec["raw_min"] < spec["raw_max"]:
            raise DriverConfigError(f"{where}: raw_min must be < raw_max, got {spec['raw_min']} and "
                                    f"{spec['raw_max']} (reverse the direction with rad_at_min/rad_at_max)")
        for k in ("rad_at_min", "rad_at_max"):
            if not _is_num(spec[k]):
                raise DriverConfigError(f"{where}.{k} must be a finite number of radians, got {spec[k]!r}")
        if spec["rad_at_min"] == spec["rad_at_max"]:
            raise DriverConfigError(f"{where}: rad_at_min and rad_at_max must differ, both are {spec['rad_at_min']}")
        for k in JOINT_KEYS:
            cols[k][i] = spec[k]
    return JointMap(cols["index"].astype(np.int64), cols["raw_min"], cols["raw_max"], cols["rad_at_min"],
                    cols["rad_at_max"])


def _unit_keyword() -> str:
    """pymodbus renamed the unit keyword within 3.x (``slave=`` in older releases, ``device_id=`` in newer
    ones, 3.16 included): use the one the installed client takes."""
    from pymodbus.client.mixin import ModbusClientMixin

    params = inspect.signature(ModbusClientMixin.read_holding_registers).parameters
    return "device_id" if "device_id" in params else "slave"


class ModbusDriver(HandDriver):
    """The hand's actuated joints through a Modbus register map (``ModbusConfig``)."""

    kind = "modbus"
    fault_poll_ticks = 50  # the error registers, every half second at 100 Hz (one more request then)

    def __init__(self, hand, config: ModbusConfig, source: str = "hand config") -> None:
        super().__init__(hand.actuated)
        self.cfg = config
        self.source = source
        self.lower = np.asarray(hand.lower, dtype=float)
        self.upper = np.asarray(hand.upper, dtype=float)
        jm = config.joints
        lo_map, hi_map = np.minimum(jm.rad_at_min, jm.rad_at_max), np.maximum(jm.rad_at_min, jm.rad_at_max)
        short = [f"{nm} [{lo:.3f}, {hi:.3f}]" for nm, lo, hi, a, b in
                 zip(self.names, self.lower, self.upper, lo_map, hi_map) if lo < a - 1e-9 or hi > b + 1e-9]
        if short:  # the hand's limits reach beyond the register range: those goals get clipped
            log.warning("%s: driver.joints: the raw range does not cover the hand's limits of %s", source,
                        ", ".join(short))
        self._client = None
        self._unit_kw = {_unit_keyword(): config.unit}
        self._enabled = False
        self._failures = 0  # consecutive failed requests
        self._last_error: str | None = None
        self._q = None  # last good reading, radians
        self._requests = 0

    # ------------------------------------------------------------------ transport
    def _make_client(self):
        c = self.cfg
        if c.transport == "tcp":
            from pymodbus.client import ModbusTcpClient

            return ModbusTcpClient(c.host, port=c.port, timeout=c.timeout, retries=0)
        from pymodbus.client import ModbusSerialClient

        return ModbusSerialClient(c.port, baudrate=c.baudrate, parity=c.parity, stopbits=c.stopbits,
                                  bytesize=8, timeout=c.timeout, retries=0)

    def _connect(self) -> None:
        if self._client is None:
            self._client = self._make_client()
        if not self._client.connect():
            self._client.close()
            raise DriverFault(f"{self.source}: modbus {self.cfg.transport} {self.cfg.endpoint} (unit "
                              f"{self.cfg.unit}): cannot connect (nothing answers there; see the pymodbus log)")
        sock = getattr(self._client, "socket", None)
        if isinstance(sock, socket.socket) and sock.family in (socket.AF_INET, socket.AF_INET6):
            # small request/reply frames: never let Nagle hold one back
            sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)

    def _call(self, what: str, fn, *args, strict: bool = False, **kw):
        """One request; its response, or None when it failed and fewer than ``retries`` consecutive
        requests failed (logged). ``strict``: any failure raises DriverFault."""
        from pymodbus.exceptions import ModbusException

        if self._client is None:
            raise DriverFault(f"{self.source}: modbus {self.cfg.endpoint}: {what} before enable()")
        self._requests += 1
        try:
            rr = fn(*args, **kw, **self._unit_kw)
            err = _response_error(rr)
        except (ModbusException, OSError, ValueError) as e:  # ValueError: a frame pymodbus cannot decode
            err = str(e)
        if err is None:
            self._failures = 0
            return rr
        self._failures += 1
        self._last_error = f"{what}: {err}"
        if strict or self._failures >= self.cfg.retries:
            n = "" if strict else f" ({self._failures} consecutive failed requests)"
            raise DriverFault(f"modbus {self.cfg.endpoint} (unit {self.cfg.unit}): {what} failed{n}: {err}")
        log.warning("modbus %s: %s failed (%d of %d before a fault): %s", self.cfg.endpoint, what,
                    self._failures, self.cfg.retries, err)
        return None

    def _read_block(self, addr: int, what: str, strict: bool = False) -> np.ndarray | None:
        rr = self._call(what, self._client.read_holding_registers, addr, count=self.n, strict=strict)
        if rr is None:
            return None
        regs = list(rr.registers)
        if len(regs) != self.n:  # a different register map, not a lost reply: no point retrying
            raise DriverFault(f"modbus {self.cfg.endpoint}: {what}: {len(regs)} registers in the reply, "
                              f"expected {self.n}")
        return np.asarray(regs, dtype=np.int64)[self.cfg.joints.index]  # block order -> actuated order

    def _write_goal(self, raw: np.ndarray, strict: bool = False) -> bool:
        block = np.empty(self.n, dtype=np.int64)
        block[self.cfg.joints.index] = raw  # actuated order -> block order
        return self._call(f"write goal {self.cfg.goal}", self._client.write_registers, self.cfg.goal,
                          [int(v) for v in block], strict=strict) is not None

    def _write_enable(self, on: bool, strict: bool = False) -> None:
        kind, addr = self.cfg.enable
        if kind == "coil":
            self._call(f"write enable coil {addr}", self._client.write_coil, addr, on, strict=strict)
        else:
            self._call(f"write enable register {addr}", self._client.write_register, addr, int(on), strict=strict)

    # ------------------------------------------------------------------ HandDriver
    def enable(self) -> None:
        """Connect, read where the hand is, write that as its goal (hold), torque on. Any failure:
        DriverFault (and the connection is dropped, so a later enable starts clean)."""
        self._connect()
        try:
            raw = self._read_block(self.cfg.present, f"read present {self.cfg.present}", strict=True)
            self._write_goal(raw, strict=True)
            if self.cfg.enable is not None:
                self._write_enable(True, strict=True)
        except DriverFault:
            self._client.close()
            raise
        self._q = self.cfg.joints.to_rad(raw.astype(float))
        self._failures = 0
        self._enabled = True
        log.info("modbus %s (unit %d): enabled, holding %s raw", self.cfg.endpoint, self.cfg.unit, raw.tolist())

    def read(self) -> np.ndarray:
        """Measured positions (n,), radians, ``hand.actuated`` order: one read of the present block.
        A failed request below ``retries``: the last good reading again."""
        raw = self._read_block(self.cfg.present, f"read present {self.cfg.present}")
        if raw is not None:
            self._q = self.cfg.joints.to_rad(raw.astype(float))
        if self._q is None:
            raise DriverFault(f"modbus {self.cfg.endpoint}: read() before enable()")
        return self._q.copy()

    def write(self, q: np.ndarray) -> None:
        """Goal positions (n,), radians: clipped to the hand's limits (widened to the last measured
        position: ``HandDriver.reach``) and the raw range, one write of
        the goal block. Refused (DriverFault) while disabled: without an enable register, a goal would
        move the hand."""
        q = np.asarray(q, dtype=float).reshape(-1)
        if q.shape != (self.n,):
            raise ValueError(f"modbus driver: expected {self.n} joint positions, got {q.shape[0]}")
        if not np.all(np.isfinite(q)):
            raise ValueError("modbus driver: joint positions must be finite")
        if not self._enabled:
            raise DriverFault(f"modbus {self.cfg.endpoint}: write() while disabled (call enable() first)")
        self._write_goal(self.cfg.joints.to_raw(np.clip(q, *self.reach(self.lower, self.upper, self._q))))

    def disable(self) -> None:
        """Torque off (the enable register 0), or without one: the present positions as goals (stop).
        Idempotent; never raises: a hand that is gone is logged."""
        if not self._enabled:
            return
        self._enabled = False
        try:
            if self.cfg.enable is not None:
                self._write_enable(False, strict=True)
            else:
                raw = self._read_block(self.cfg.present, f"read present {self.cfg.present}", strict=True)
                self._write_goal(raw, strict=True)
            log.info("modbus %s: disabled", self.cfg.endpoint)
        except Exception as e:  # noqa: BLE001 - disable runs on fault paths: report, never raise
            log.warning("modbus %s: disable could not reach the hand: %s", self.cfg.endpoint, e)

    def close(self) -> None:
        """Disable if still enabled, then release the connection / port; idempotent."""
        self.disable()
        if self._client is not None:
            try:
                self._client.close()
            except Exception as e:  # noqa: BLE001 - closing a dead port must not fail the caller
                log.warning("modbus %s: close: %s", self.cfg.endpoint, e)
            self._client = None

    def faults(self) -> list[str]:
        """The per-joint error registers' non-zero codes ("joint: error code 0x0004 (register R)"), or
        one line when they cannot be read; [] without an error block. Never raises, and does not count
        towards ``retries`` (it is not a servo tick)."""
        if self.cfg.error is None or self._client is None:
            return []
        from pymodbus.exceptions import ModbusException

        try:
            rr = self._client.read_holding_registers(self.cfg.error, count=self.n, **self._unit_kw)
            err = _response_error(rr)
        except (ModbusException, OSError, ValueError) as e:
            err = str(e)
        if err is not None:
            return [f"error registers {self.cfg.error}..{self.cfg.error + self.n - 1} unreadable: {err}"]
        regs = list(rr.registers)
        out = []
        for name, idx in zip(self.names, self.cfg.joints.index):
            code = regs[idx] if idx < len(regs) else None
            if code:
                out.append(f"{name}: error code {code:#06x} (register {self.cfg.error + idx})")
        return out

    def info(self) -> dict:
        return {"type": self.kind, "transport": self.cfg.transport, "endpoint": self.cfg.endpoint,
                "unit": self.cfg.unit, "joints": self.n, "enabled": self._enabled, "requests": self._requests,
                "failures": self._failures, "last_error": self._last_error}


def _response_error(rr) -> str | None:
    """None for a good response, else what went wrong (a Modbus exception response's code by name)."""
    if rr is None:
        return "no response"
    if rr.isError():
        code = getattr(rr, "exception_code", None)
        try:
            from pymodbus.constants import ExcCodes

            name = ExcCodes(code).name
        except (ImportError, ValueError, TypeError):
            name = "unknown"
        return f"exception response {code} ({name}) to function {rr.function_code & 0x7F}"
    return None


def from_config(hand, options: dict, source: str) -> HandDriver:
    """The ``type: modbus`` factory (``teleop.drivers.base.open_driver``)."""
    return ModbusDriver(hand, parse_config(hand, options, source), source)
