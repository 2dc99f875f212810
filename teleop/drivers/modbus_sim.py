"""A Modbus robot hand (Inspire RH56-like) as a real Modbus TCP server, for tests and benchmarks.

pymodbus's own server (``ModbusTcpServer``) runs on a background thread with its own event loop, on
127.0.0.1 and a free port. Its holding registers are laid out as ``teleop.drivers.modbus`` expects
(one register per joint, consecutive blocks)::

    goal    .. goal + n - 1       goal positions, raw (read/write)
    present .. present + n - 1    measured positions, raw (read only: writes get ILLEGAL_ADDRESS)
    error   .. error + n - 1      per-joint error codes, 0 = none (read only; ``set_error``)
    enable                        optional torque register (1 = on, 0 = off; function 6 or 16)
                                  or coil (``enable_coil=True``; function 5)

The "servo": while torque is on (always, without an enable register: the Inspire has none), present
moves towards goal as a first-order lag (time constant ``tau`` seconds) on a thread, and again at
every request, so a read sees the position at the time it is served. A joint with a non-zero error
code does not move. Goals are clamped to ``raw_min..raw_max`` as the hand would.

Every request that reaches the server is recorded (``requests``: time, function code, address,
count, written values, unit), so tests check the frames a real hand would see. Failure injection:
``stop_answering()`` drops every request without a reply (a hung device or a pulled cable: the
client times out), ``stop_answering(close=True)`` shuts the server (connection closed, then
refused), ``set_error(index, code)``. Requests for another unit id are dropped too, as on an RS-485
bus.

Run one by hand: ``python -m teleop.drivers.modbus_sim --joints 6 --port 0`` prints a JSON line with
where it listens and serves until interrupted.
"""
from __future__ import annotations

import argparse
import asyncio
import json
import logging
import math
import signal
import threading
import time
from collections import deque
from typing import NamedTuple, Sequence

log = logging.getLogger(__name__)

#: the Inspire RH56 register map (goal ANGLE_SET, present ANGLE_ACT, error ERROR), joints 0..1000
INSPIRE_GOAL, INSPIRE_PRESENT, INSPIRE_ERROR = 1486, 1546, 1606


class Request(NamedTuple):
    """One request as the server received it."""

    t: float  # time.monotonic() seconds
    function_code: int  # 3 read holding registers, 6 write register, 16 write registers, 5 write coil ...
    address: int
    count: int  # registers (or coils) addressed
    values: tuple | None  # written values (registers or bits); None for reads
    unit: int  # the request's unit / device id


class ModbusHandSim:
    """A simulated Modbus hand of ``joints`` actuators (raw positions ``raw_min..raw_max``).

    ``start`` / ``goal_start``: initial present / goal positions (raw, one value or one per joint;
    default: the middle of the range; goal default: present). ``framer``: ``"socket"`` (Modbus TCP)
    or ``"rtu"`` (RTU frames over the TCP socket, for pyserial's ``socket://`` URLs). ``tau``: servo
    time constant, seconds (0: goals are reached at once); ``period``: the servo thread's step, seconds;
    ``keep``: how many requests ``requests`` remembers (the latest)."""

    def __init__(self, joints: int = 6, *, host: str = "127.0.0.1", port: int = 0, unit: int = 1,
                 goal: int = INSPIRE_GOAL, present: int = INSPIRE_PRESENT, error: int | None = INSPIRE_ERROR,
                 enable: int | None = None, enable_coil: bool = False, raw_min: int = 0, raw_max: int = 1000,
                 start: int | Sequence[int] | None = None, goal_start: int | Sequence[int] | None = None,
                 tau: float = 0.03, period: float = 0.002, framer: str = "socket", keep: int = 100_000) -> None:
        if joints < 1:
            raise ValueError(f"joints must be >= 1, got {joints}")
        if framer not in ("socket", "rtu"):
            raise ValueError(f"framer must be 'socket' or 'rtu', got {framer!r}")
        self.n = joints
        self.host, self._port = host, port
        self.unit = unit
        self.goal_addr, self.present_addr, self.error_addr = goal, present, error
        self.enable_addr, self.enable_coil = enable, enable_coil
        self.raw_min, self.raw_max = raw_min, raw_max
        self.tau, self.period = tau, period
        self.framer = framer
        mid = (raw_min + raw_max) // 2
        self._present = [float(v) for v in self._per_joint(mid if start is None else start)]
        self._goal = [int(v) for v in self._per_joint(self._present if goal_start is None else goal_start)]
        self._error = [0] * joints
        self._torque = enable is None  # no enable register: the hand always tracks its goal
        self._lock = threading.Lock()
        self._requests: deque[Request] = deque(maxlen=keep)  # bounded: the CLI may serve for hours
        self._drop = False
        self._t_model = time.monotonic()
        self._thread: threading.Thread | None = None
        self._servo: threading.Thread | None = None
        self._loop: asyncio.AbstractEventLoop | None = None
        self._stopping: asyncio.Event | None = None
        self._halt = threading.Event()
        self._ready = threading.Event()
        self._start_error: BaseException | None = None
        self._server = None

    def _per_joint(self, v) -> list:
        vals = [v] * self.n if isinstance(v, (int, float)) else list(v)
        if len(vals) != self.n:
            raise ValueError(f"expected {self.n} values, got {len(vals)}")
        return [min(max(x, self.raw_min), self.raw_max) for x in vals]

    # ------------------------------------------------------------------ life cycle
    @property
    def port(self) -> int:
        """The TCP port it listens on (the real one once started with port 0)."""
        return self._port

    @property
    def address(self) -> tuple[str, int]:
        return self.host, self._port

    def start(self, timeout: float = 5.0) -> "ModbusHandSim":
        """Start the server and the servo thread; returns when it accepts connections."""
        if self._thread is not None:
            return self
        self._ready.clear()
        self._halt.clear()
        self._start_error = None
        self._thread = threading.Thread(target=self._serve_thread, name="modbus-sim-server", daemon=True)
        self._thread.start()
        if not self._ready.wait(timeout) or self._start_error is not None:
            self.stop()
            raise RuntimeError(f"modbus sim could not listen on {self.host}:{self._port}: {self._start_error}")
        self._t_model = time.monotonic()
        self._servo = threading.Thread(target=self._servo_thread, name="modbus-sim-servo", daemon=True)
        self._servo.start()
        log.info("modbus sim listening on %s:%d (unit %d, %d joints)", self.host, self._port, self.unit, self.n)
        return self

    def stop(self) -> None:
        """Stop the server (closing every connection) and the servo; idempotent, quick."""
        self._halt.set()
        loop, stopping = self._loop, self._stopping
        if loop is not None and stopping is not None and not loop.is_closed():
            try:
                loop.call_soon_threadsafe(stopping.set)
            except RuntimeError:  # the loop closed meanwhile
                pass
        for th in (self._thread, self._servo):
            if th is not None and th is not threading.current_thread():
                th.join(timeout=5.0)
        self._thread = self._servo = None
        self._loop = self._stopping = self._server = None

    def __enter__(self) -> "ModbusHandSim":
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()

    def _serve_thread(self) -> None:
        loop = asyncio.new_event_loop()
        asyncio.set_event_loop(loop)
        try:
            loop.run_until_complete(self._serve())
        except BaseException as e:  # noqa: BLE001 - reported to start() through _start_error
            self._start_error = e
            self._ready.set()
        finally:
            loop.close()

    async def _serve(self) -> None:
        from pymodbus.framer import FramerType
        from pymodbus.server import ModbusTcpServer

        self._loop = asyncio.get_running_loop()
        self._stopping = asyncio.Event()
        framer = FramerType.SOCKET if self.framer == "socket" else FramerType.RTU
        server = ModbusTcpServer(self._device(), framer=framer, address=(self.host, self._port),
                                 trace_pdu=self._trace_pdu)
        await server.serve_forever(background=True)
        if not server.transport:
            raise OSError(f"cannot listen on {self.host}:{self._port}")
        self._server = server
        self._port = server.transport.sockets[0].getsockname()[1]
        self._ready.set()
        await self._stopping.wait()
        await server.shutdown()
        await asyncio.sleep(0)  # let the transports' close callbacks run before the loop closes

    def _device(self):
        from pymodbus.simulator import DataType, SimData, SimDevice

        n = self.n
        blocks = [SimData(self.goal_addr, count=n, values=0, datatype=DataType.REGISTERS),
                  SimData(self.present_addr, count=n, values=0, datatype=DataType.REGISTERS, readonly=True)]
        if self.error_addr is not None:
            blocks.append(SimData(self.error_addr, count=n, values=0, datatype=DataType.REGISTERS, readonly=True))
        if self.enable_addr is not None:
            blocks.append(SimData(self.enable_addr, count=1, values=0, datatype=DataType.REGISTERS))
        # id 0: the server answers every unit; _trace_pdu drops the ones not addressed to ours
        return SimDevice(0, simdata=blocks, action=self._action)

    # ------------------------------------------------------------------ the hand's model
    def _advance(self) -> None:
        """First-order servo step to now (call with the lock held)."""
        now = time.monotonic()
        dt, self._t_model = now - self._t_model, now
        if not self._torque or dt <= 0:
            return
        k = 1.0 if self.tau <= 0 else 1.0 - math.exp(-dt / self.tau)
        for i in range(self.n):
            if not self._error[i]:
                self._present[i] += k * (self._goal[i] - self._present[i])

    def _servo_thread(self) -> None:
        while not self._halt.wait(self.period):
            with self._lock:
                self._advance()

    def _trace_pdu(self, sending: bool, pdu):
        """Every PDU the server receives or sends passes here: record requests; returning None
        drops one (no reply at all, as from a hung device)."""
        if sending:
            return pdu
        fc, values, count = pdu.function_code, None, pdu.count
        if fc in (5, 15):
            count = 1 if fc == 5 else pdu.count
            values = tuple(bool(b) for b in pdu.bits[:count])
        elif fc in (6, 16):
            values = tuple(int(r) for r in pdu.registers)
            count = len(values)
        req = Request(time.monotonic(), fc, pdu.address, count, values, pdu.dev_id)
        with self._lock:
            self._requests.append(req)
            if self._drop or pdu.dev_id != self.unit:
                return None
        return pdu

    async def _action(self, function_code: int, start_address: int, address: int, count: int,
                      registers: list, set_values) -> None:
        """Called by the datastore for every valid request, before it reads or writes ``registers``
        (the whole block from ``start_address``): apply writes to the model, then show the model."""
        with self._lock:
            self._advance()
            if set_values is not None:
                self._apply_write(function_code, address, set_values)
            g0, p0 = self.goal_addr - start_address, self.present_addr - start_address
            registers[g0:g0 + self.n] = self._goal
            registers[p0:p0 + self.n] = [int(round(v)) for v in self._present]
            if self.error_addr is not None:
                e0 = self.error_addr - start_address
                registers[e0:e0 + self.n] = self._error
            if self.enable_addr is not None and not self.enable_coil:  # a coil's bits: the datastore's own
                registers[self.enable_addr - start_address] = int(self._torque)
        return None

    def _apply_write(self, function_code: int, address: int, values) -> None:
        if function_code == 5 and self.enable_coil and address == self.enable_addr:
            self._torque = bool(values[0])
            return
        for k, v in enumerate(values):
            a = address + k
            if self.goal_addr <= a < self.goal_addr + self.n:
                clamped = min(max(int(v), self.raw_min), self.raw_max)
                self._goal[a - self.goal_addr] = clamped
                values[k] = clamped  # the register then reads back what the hand accepted
            elif a == self.enable_addr and not self.enable_coil and function_code in (6, 16):
                self._torque = bool(v)

    # ------------------------------------------------------------------ what tests look at / inject
    @property
    def requests(self) -> list[Request]:
        """The requests served (and dropped) so far, oldest first."""
        with self._lock:
            return list(self._requests)

    def clear_requests(self) -> None:
        with self._lock:
            self._requests.clear()

    @property
    def enabled(self) -> bool:
        """Torque on (always, without an enable register)."""
        with self._lock:
            return self._torque

    def present_raw(self) -> list[int]:
        with self._lock:
            self._advance()
            return [int(round(v)) for v in self._present]

    def goal_raw(self) -> list[int]:
        with self._lock:
            return list(self._goal)

    def set_present(self, raw: int | Sequence[int]) -> None:
        """Put the hand somewhere (someone moved it by hand, or it starts there)."""
        vals = self._per_joint(raw)
        with self._lock:
            self._advance()
            self._present = [float(v) for v in vals]

    def set_error(self, index: int, code: int) -> None:
        """Joint ``index`` (register order) reports error ``code`` (0 clears it) and stops moving."""
        if not 0 <= index < self.n:
            raise IndexError(f"joint index {index} outside 0..{self.n - 1}")
        with self._lock:
            self._advance()
            self._error[index] = int(code) & 0xFFFF

    def stop_answering(self, close: bool = False) -> None:
        """From now on: drop every request silently (``close=False``: the client times out), or shut
        the server down (``close=True``: connection closed, then refused)."""
        if close:
            self.stop()
        else:
            with self._lock:
                self._drop = True

    def resume_answering(self) -> None:
        """Answer again after ``stop_answering()`` (not after ``close=True``)."""
        with self._lock:
            self._drop = False

    def wait_settled(self, timeout: float = 2.0, tol: int = 0) -> bool:
        """Wait until every (error-free) joint's present is within ``tol`` raw units of its goal."""
        t_end = time.monotonic() + timeout
        while time.monotonic() < t_end:
            with self._lock:
                self._advance()
                if all(self._error[i] or abs(round(self._present[i]) - self._goal[i]) <= tol for i in range(self.n)):
                    return True
            time.sleep(0.002)
        return False


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m teleop.drivers.modbus_sim``: serve a simulated hand until SIGINT/SIGTERM."""
    ap = argparse.ArgumentParser(prog="python -m teleop.drivers.modbus_sim",
                                 description="A simulated Modbus TCP robot hand (Inspire RH56 register map by "
                                             "default). Prints one JSON line with where it listens.")
    ap.add_argument("--joints", type=int, default=6, help="number of actuators (default 6)")
    ap.add_argument("--host", default="127.0.0.1", help="address to listen on (default 127.0.0.1)")
    ap.add_argument("--port", type=int, default=0, help="TCP port; 0 picks a free one (default 0)")
    ap.add_argument("--unit", type=int, default=1, help="Modbus unit id it answers (default 1)")
    ap.add_argument("--goal", type=int, default=INSPIRE_GOAL, help=f"first goal register (default {INSPIRE_GOAL})")
    ap.add_argument("--present", type=int, default=INSPIRE_PRESENT,
                    help=f"first present-position register (default {INSPIRE_PRESENT})")
    ap.add_argument("--error", type=int, default=INSPIRE_ERROR,
                    help=f"first error register, -1 for none (default {INSPIRE_ERROR})")
    ap.add_argument("--enable", type=int, default=-1, help="torque enable register, -1 for none (default)")
    ap.add_argument("--tau", type=float, default=0.03, help="servo time constant, seconds (default 0.03)")
    ap.add_argument("--framer", choices=("socket", "rtu"), default="socket",
                    help="Modbus TCP frames (socket, default) or RTU frames over TCP")
    args = ap.parse_args(argv)
    sim = ModbusHandSim(args.joints, host=args.host, port=args.port, unit=args.unit, goal=args.goal,
                        present=args.present, error=None if args.error < 0 else args.error,
                        enable=None if args.enable < 0 else args.enable, tau=args.tau, framer=args.framer)
    done = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: done.set())
    sim.start()
    # the CLI's one output: where it listens, machine-readable (benchmarks/driver_modbus.py reads it)
    print(json.dumps({"modbus_sim": "listening", "host": sim.host, "port": sim.port, "unit": sim.unit,
                      "joints": sim.n, "framer": sim.framer,
                      "registers": {"goal": sim.goal_addr, "present": sim.present_addr, "error": sim.error_addr,
                                    "enable": sim.enable_addr}}), flush=True)
    try:
        while not done.wait(0.5):
            pass
    finally:
        sim.stop()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
