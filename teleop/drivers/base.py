"""The driver interface between the robot bridge and a robot hand, and the driver registry.

The bridge owns all motion safety (validation, rate limits, ramps, watchdog): a driver only moves the
hand's actuated joints, in the order of ``RobotHand.actuated``, in radians (prismatic joints: metres),
and reports where they are. Its life cycle, as the bridge calls it (from one thread, the servo loop):

    drv = open_driver(hand)        # from the hand YAML's ``driver`` mapping (default: sim)
    drv.enable()                   # connect, torque on; raises DriverFault when the hand does not answer
    q = drv.read()                 # measured positions (n,), every servo tick (100 Hz)
    drv.write(q_target)            # goal positions (n,), every servo tick
    drv.disable()                  # torque off (stop, watchdog ``safe`` at rest, fault); idempotent
    drv.close()                    # release the port / connection; idempotent

``read`` and ``write`` raise ``DriverFault`` when the device stops answering or reports an error;
the bridge then goes to state ``fault`` and calls ``disable``. ``faults()`` lists the device's own
error reports (hardware error bits, alarm registers) without raising.

Config (in the hand YAML)::

    driver:
      type: dynamixel          # sim (default) | dynamixel | modbus
      ...                      # the type's own keys (docs/adding-a-robot-hand.md)

A driver type registers a factory ``factory(hand, options: dict, source: str) -> HandDriver`` with
``register_driver``; ``source`` names the YAML file for error messages ("FILE: driver.port: ...").
"""
from __future__ import annotations

import importlib
import time
from typing import Callable

import numpy as np

from tracker.errors import InputError


class DriverFault(RuntimeError):
    """The hand stopped answering, or reported an error: the bridge goes ``fault`` (torque off)."""


class DriverConfigError(InputError):
    """A ``driver`` mapping that cannot work; the message names the file and the field."""


class HandDriver:
    """Base class: a driver of ``n`` actuated joints (``names`` in ``RobotHand.actuated`` order)."""

    kind = "base"
    #: servo ticks between the bridge's calls of ``faults()`` (0: never; a driver whose reads already
    #: raise on the device's error reports, as the Dynamixel one does, needs none)
    fault_poll_ticks = 0

    def __init__(self, names: list[str]) -> None:
        self.names = list(names)
        self.n = len(self.names)

    def enable(self) -> None:
        raise NotImplementedError

    def read(self) -> np.ndarray:
        raise NotImplementedError

    def write(self, q: np.ndarray) -> None:
        raise NotImplementedError

    def disable(self) -> None:
        raise NotImplementedError

    def close(self) -> None:
        pass

    def faults(self) -> list[str]:
        return []

    @staticmethod
    def reach(lower: np.ndarray, upper: np.ndarray, measured: np.ndarray | None) -> tuple[np.ndarray, np.ndarray]:
        """The range a goal may be clipped to: the hand's limits, widened to the last measured
        position. A hand outside its limits (a narrowed override, sagging with torque off) is brought
        back by the bridge's ramp; clipping to the bare limits here would make the servo step there."""
        if measured is None:
            return lower, upper
        return np.minimum(lower, measured), np.maximum(upper, measured)

    def info(self) -> dict:
        """What the bridge reports about its driver (``teleop robot`` info, status)."""
        return {"type": self.kind}


class SimDriver(HandDriver):
    """A simulated hand: first-order servo dynamics (time constant ``tau``) on the bridge's clock,
    clamped to the hand's limits. Starts at the hand's safe posture (or ``start``)."""

    kind = "sim"

    def __init__(self, hand, tau: float = 0.03, start: np.ndarray | None = None,
                 clock: Callable[[], float] = time.monotonic) -> None:
        """``clock``: seconds, the bridge's monotonic clock (tests drive a simulated one)."""
        super().__init__(hand.actuated)
        self.hand = hand
        self.tau = tau
        self.clock = clock
        self.q = (hand.safe if start is None else np.asarray(start, float)).copy()
        self.goal = self.q.copy()
        self.enabled = False
        self._t = None

    def _advance(self) -> None:
        now = self.clock()
        if self._t is not None and self.enabled:
            k = 1.0 - np.exp(-(now - self._t) / self.tau)
            self.q = self.hand.clamp(self.q + k * (self.goal - self.q))
        self._t = now

    def enable(self) -> None:
        self._advance()
        self.enabled = True
        self.goal = self.q.copy()  # torque on holds where the hand is

    def read(self) -> np.ndarray:
        self._advance()
        return self.q.copy()

    def write(self, q: np.ndarray) -> None:
        self._advance()
        self.goal = np.asarray(q, dtype=float).copy()

    def disable(self) -> None:
        self._advance()
        self.enabled = False  # no torque: the simulated hand stays where it is


def joint_specs(doc, names: list[str], keys: tuple, source: str, required: tuple = ()) -> dict[str, dict]:
    """The ``driver.joints`` mapping checked for every driver: each actuated joint (``names``) once,
    each a mapping of ``keys`` (``required`` ones present); errors name the file and the field. The
    values themselves are the driver's to check."""
    what = "{" + ", ".join(keys) + "}"
    if not isinstance(doc, dict) or not doc:
        raise DriverConfigError(f"{source}: driver.joints must map every actuated joint to {what}")
    unknown = [str(k) for k in doc if k not in names]
    if unknown:
        raise DriverConfigError(f"{source}: driver.joints.{unknown[0]}: no such actuated joint (known: {names})")
    missing = [j for j in names if j not in doc]
    if missing:
        raise DriverConfigError(f"{source}: driver.joints: missing actuated joint(s) {missing} (each needs {what})")
    for name in names:
        spec, field = doc[name], f"{source}: driver.joints.{name}"
        if not isinstance(spec, dict):
            raise DriverConfigError(f"{field} must be a mapping {what}, got {spec!r}")
        bad = sorted(set(spec) - set(keys))
        if bad:
            raise DriverConfigError(f"{field}: unknown key(s) {bad} (known: {list(keys)})")
        for k in required:
            if k not in spec:
                raise DriverConfigError(f"{field}: missing key '{k}'")
    return {name: doc[name] for name in names}


def _sim_factory(hand, options: dict, source: str) -> HandDriver:
    bad = sorted(set(options) - {"tau"})
    if bad:
        raise DriverConfigError(f"{source}: driver: unknown key(s) {bad} for type sim (known: ['tau'])")
    tau = options.get("tau", 0.03)
    if isinstance(tau, bool) or not isinstance(tau, (int, float)) or not tau > 0:
        raise DriverConfigError(f"{source}: driver.tau must be a positive number of seconds, got {tau!r}")
    return SimDriver(hand, float(tau))


#: type -> factory, or "module:function" imported on first use (vendor SDKs load only when chosen)
_DRIVERS: dict[str, Callable | str] = {
    "sim": _sim_factory,
    "dynamixel": "teleop.drivers.dynamixel:from_config",
    "modbus": "teleop.drivers.modbus:from_config",
}


def register_driver(kind: str, factory: Callable | str) -> None:
    _DRIVERS[kind] = factory


def open_driver(hand, config: dict | None = None, source: str | None = None) -> HandDriver:
    """The driver that the hand config's ``driver`` mapping (``config``; None: ``hand.config.driver``)
    asks for; no mapping: the simulated hand."""
    if config is None:
        config = getattr(hand.config, "driver", None) or {}
    source = source or str(getattr(hand.config, "path", "hand config"))
    if not isinstance(config, dict):
        raise DriverConfigError(f"{source}: field 'driver' must be a mapping with a 'type', got {config!r}")
    options = dict(config)
    kind = options.pop("type", "sim")
    if kind not in _DRIVERS:
        raise DriverConfigError(f"{source}: driver.type must be one of {sorted(_DRIVERS)}, got {kind!r}")
    factory = _DRIVERS[kind]
    if isinstance(factory, str):
        mod, _, fn = factory.partition(":")
        factory = getattr(importlib.import_module(mod), fn)
    return factory(hand, options, source)
