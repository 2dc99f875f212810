"""The Kinect v1 camera clock: ticks → nanoseconds, unwrapping, colour pairing, host-clock mapping.

libfreenect hands over each frame's timestamp as the camera's 60 MHz clock in a ``uint32_t``
(``TICKS_PER_SECOND``: 2,000,000 ticks per 30 Hz frame), which wraps every 2**32 / 60e6 ≈ 71.6 s.
They are not microseconds (libfreenect's own OpenNI driver divides by 60 for µs and unwraps into
64 bits). ``fakenect-record`` stores these ticks unchanged in the ``%u`` field of a dump's file
names, so replayed dumps carry ticks too.

- ``ticks_to_ns`` / ``ns_to_ticks``: 1 tick = 1/60 µs = 16.67 ns (integer arithmetic, exact
  to the nearest nanosecond).
- ``tick_delta``: the signed difference of two raw uint32 tick values, modulo the wrap.
- ``TickUnwrapper``: one stream's raw ticks → a 64-bit tick count that keeps counting across wraps.
  ``CameraClock`` holds one per stream (depth, colour) on one shared time line, so a wrap that
  falls between a depth frame and its colour frame unwraps both correctly.
- ``pair_color``: the colour frame nearest a depth frame in camera time, within a tolerance in
  nanoseconds (depth and colour of the same instant lie within ~120,000 ticks ≈ 2 ms).
- ``HostClockMap``: camera time onto the host wall clock (``time.time_ns()``):
  offset = min over the frames of the last 30 s of (host receive time − camera time), i.e. the
  offset of the least-delayed recent frame (the window follows a drift of the camera's clock), and
  ``host_capture_ns = camera_ns + offset``. A capture time so mapped
  is never later than its frame's receipt and, with a monotonic host clock, increases with the
  camera time. (Not corrected: the drift of the camera's oscillator against the host clock, tens
  of ppm, which the running minimum follows only downwards; and steps of the host wall clock.)
"""
from __future__ import annotations

from typing import Iterable

from tracker.sources.host_clock import HostClockMapper

TICKS_PER_SECOND = 60_000_000
TICK_WRAP = 1 << 32
TICK_MASK = TICK_WRAP - 1
_HALF = 1 << 31

#: Default tolerance between a depth frame and its colour frame: 8 ms (480,000 ticks), four times
#: the ~2 ms seen between the two streams of one instant and under a quarter of the 33.3 ms period.
PAIR_TOLERANCE_NS = 8_000_000


def ticks_to_ns(ticks: int) -> int:
    """Camera ticks (any integer, e.g. unwrapped) → nanoseconds, rounded to the nearest ns."""
    return (int(ticks) * 50 + 1) // 3  # ticks * 1e9 / 60e6 = ticks * 50 / 3


def ns_to_ticks(ns: int) -> int:
    """Nanoseconds → camera ticks, rounded to the nearest tick."""
    return (int(ns) * 3 + 25) // 50


def tick_delta(a: int, b: int) -> int:
    """``a - b`` for raw uint32 tick values, taken modulo the wrap into [-2**31, 2**31)
    (i.e. ±35.8 s): the right answer whenever the true difference lies in that range."""
    return ((int(a) - int(b) + _HALF) & TICK_MASK) - _HALF


class TickUnwrapper:
    """One stream's raw uint32 ticks → 64-bit ticks that go on counting across the wrap.

    Each value is unwrapped to the 64-bit value nearest to where the stream is expected to be: the
    previous value, advanced by the host time elapsed since it when ``host_ns`` is given (pass a
    monotonic clock: then even a stall longer than half the wrap period, 35.8 s, unwraps right).
    Small steps backwards (a duplicate, a frame out of order) stay small steps backwards. The first
    value is unwrapped near ``reference()`` when that gives one (another stream of the same camera
    clock), else it is taken as it is (epoch 0).
    """

    def __init__(self, reference=None) -> None:
        self.reference = reference
        self.last: int | None = None
        self.last_host_ns: int | None = None

    def expected(self, host_ns: int | None = None) -> int | None:
        """Where this stream's next value should lie (64-bit ticks), or None before the first."""
        if self.last is None:
            return None
        if host_ns is not None and self.last_host_ns is not None:
            return self.last + ns_to_ticks(host_ns - self.last_host_ns)
        return self.last

    def __call__(self, raw: int, host_ns: int | None = None) -> int:
        raw = int(raw)
        if not 0 <= raw <= TICK_MASK:
            raise ValueError(f"camera ticks must be a uint32, got {raw}")
        ref = self.expected(host_ns)
        if ref is None and self.reference is not None:
            ref = self.reference(host_ns)
        value = raw if ref is None else ref + tick_delta(raw, ref & TICK_MASK)
        self.last, self.last_host_ns = value, host_ns
        return value


class CameraClock:
    """The Kinect's two streams on one 64-bit camera time line: ``depth`` and ``color`` unwrappers,
    each seeded from the other when it starts, so that the same instant has the same ticks in both
    even when the uint32 wraps between a depth frame and its colour frame."""

    def __init__(self) -> None:
        self.depth = TickUnwrapper(reference=lambda host_ns: self.color.expected(host_ns))
        self.color = TickUnwrapper(reference=lambda host_ns: self.depth.expected(host_ns))


def pair_color(depth_ticks: int, color_ticks: Iterable[int], tolerance_ns: int = PAIR_TOLERANCE_NS) -> int | None:
    """The colour timestamp nearest ``depth_ticks`` if it lies within ``tolerance_ns`` nanoseconds
    of it, else None. All ticks are on one unwrapped 64-bit time line (``CameraClock``)."""
    tol = ns_to_ticks(tolerance_ns)
    best = None
    for c in color_ticks:
        if best is None or abs(c - depth_ticks) < abs(best - depth_ticks):
            best = c
    if best is not None and abs(best - depth_ticks) <= tol:
        return best
    return None


class HostClockMap(HostClockMapper):
    """Camera time (ns) → host wall-clock time (ns) by the least-delayed frame of the last
    ``window_s`` seconds (``tracker.sources.host_clock``).

    ``update(camera_ns, host_receive_ns)`` takes one frame's camera time and the host time at which
    it was received and returns its capture time on the host clock, ``camera_ns + offset`` with
    ``offset = min(host_receive_ns - camera_ns)`` over the window's frames (this one included).
    Every frame's delay (receipt minus capture) includes the transfer and whatever the host added;
    the least-delayed frame bounds the true offset best."""

    def update(self, camera_ns: int, host_receive_ns: int) -> int:
        return self.map(camera_ns, host_receive_ns)

    def to_host(self, camera_ns: int) -> int:
        """A camera time on the host clock with the offset so far (``update`` first)."""
        if self.offset_ns is None:
            raise ValueError("HostClockMap: no frame seen yet")
        return int(camera_ns) + self.offset_ns
