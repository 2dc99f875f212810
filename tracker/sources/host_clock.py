"""A device's clock mapped onto this host's wall clock (``time.time_ns()``), for latency from
capture: the offset is the least of (host receive time − device time) over a recent window, the
least-delayed frame bounding the true offset best; the window lets it follow a drift between the
two clocks (±50 ppm is usual for a camera's crystal: up to 180 ms an hour). Used by the Kinect and
RealSense sources."""
from __future__ import annotations

from collections import deque


class HostClockMapper:
    """Maps a device clock onto the host clock by the least-delayed offset: the minimum of
    ``host_receive_ns − device_ns`` over the frames of the last ``window_s`` seconds of device time.
    Each frame's transfer delay only adds to that difference, so its minimum is the offset of the
    least-delayed frame; the window lets the estimate follow a drift between the two clocks."""

    def __init__(self, window_s: float = 30.0) -> None:
        self.window_ns = int(window_s * 1e9)
        self._q: deque = deque()  # (device_ns, offset), offsets increasing: the front is the minimum

    def reset(self) -> None:
        self._q.clear()

    @property
    def offset_ns(self) -> int | None:
        return self._q[0][1] if self._q else None

    def map(self, device_ns: int, host_receive_ns: int) -> int:
        off = int(host_receive_ns) - int(device_ns)
        while self._q and self._q[-1][1] >= off:
            self._q.pop()
        self._q.append((int(device_ns), off))
        while self._q[0][0] < device_ns - self.window_ns:
            self._q.popleft()
        return int(device_ns) + self._q[0][1]
