import numpy as np
import pytest

from tracker.paths import shared_path  # noqa: F401


@pytest.fixture
def rng():
    return np.random.default_rng(12345)


class FakeClock:
    """``time`` for tracker.sources.pacing: sleeping advances it at once; each read ticks 1 µs (so
    a spin loop ends). Release times are then exact, whatever the machine's load."""

    def __init__(self) -> None:
        self.now = 100.0

    def monotonic(self) -> float:
        self.now += 1e-6
        return self.now

    def sleep(self, s: float) -> None:
        self.now += s


@pytest.fixture
def pacing_clock(monkeypatch):
    """A ``FakeClock`` in place of tracker.sources.pacing's ``time``."""
    from tracker.sources import pacing

    clock = FakeClock()
    monkeypatch.setattr(pacing, "time", clock)
    return clock


def shared_or_skip(*parts):
    p = shared_path(*parts)
    if not p.exists():
        pytest.skip(f"shared data not present: {p}")
    return p


def assert_delivered(sent: int, received: int) -> None:
    """Commands go with CongestionControl.DROP (latest value wins: a late command is worth less
    than the next one). The bus config's REAL_TIME queue (4 batches, 5 ms before a drop) carries
    bursts whole (tests/test_bridge.py checks a burst of 100), but a link starved of CPU for longer
    may still drop one. Allowed: at most 1% (at least 1) lost; never more received than sent. The
    bridge's rejections are checked separately and must be zero."""
    assert received <= sent, (sent, received)
    assert sent - received <= max(1, sent // 100), f"{sent - received} of {sent} commands lost"
