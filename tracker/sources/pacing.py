"""Real-time release of frames (or any timed items): the one pacing mechanism of the project.

Each release sleeps until ``spin`` seconds before its deadline and spins the rest, for an exact
release time. (Work right after a long sleep runs slower on these machines, because the idle vCPU
halts: the tracker's median was 3.0 ms back to back and 5.7 ms paced at 30 Hz, and spinning
longer did not help. The pipeline's PM QoS CPU latency request (docs/configuration.md) keeps idle CPUs
polling: paced, 3.4 ms.)
"""
from __future__ import annotations

import time
from typing import Callable, Iterable, Iterator, TypeVar

T = TypeVar("T")

SPIN_S = 0.002


def sleep_until(due: float, spin: float = SPIN_S) -> None:
    """Return at ``due`` (``time.monotonic()`` seconds): sleep, then spin the last ``spin`` seconds."""
    delay = due - time.monotonic() - spin
    if delay > 0:
        time.sleep(delay)
    while time.monotonic() < due:
        pass


class Pacer:
    """Releases at a fixed rate (``wait()`` before each frame); ``rate_hz <= 0`` means as fast as
    possible. After a late release the schedule is kept at most one period behind now: the
    releases that fell due meanwhile follow at once (two at most), then the period again."""

    def __init__(self, rate_hz: float, spin: float = SPIN_S) -> None:
        self.period = 1.0 / rate_hz if rate_hz > 0 else 0.0
        self.spin = spin
        self.next = None

    def wait(self) -> None:
        if self.period <= 0:
            return
        if self.next is None:
            self.next = time.monotonic()
        sleep_until(self.next, self.spin)
        self.next = max(self.next + self.period, time.monotonic() - self.period)


def paced(items: Iterable[T], rate: float = 1.0, time_ns: Callable[[T], int] = lambda fr: fr.t_ns,
          spin: float = SPIN_S) -> Iterator[T]:
    """Items released at their own times (``time_ns(item)``, integer ns; frames: ``t_ns``), sped up
    by ``rate``; ``rate <= 0``: as fast as they come. The first item is released at once."""
    t0_item = t0_wall = None
    for item in items:
        if rate > 0:
            t = time_ns(item)
            if t0_item is None:
                t0_item, t0_wall = t, time.monotonic()
            sleep_until(t0_wall + (t - t0_item) / 1e9 / rate, spin)
        yield item
