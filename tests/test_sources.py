import numpy as np
import pytest

from tracker.errors import InputError
from tracker.sources.pacing import Pacer
from tracker.sources.process import SourceProcess
from tracker.sources import open_source


def test_source_process_delivers_the_same_frames():
    spec = "synthetic:frames=5,seed=4,motion=gestures"
    direct = list(open_source(spec))
    via = list(SourceProcess(spec))
    assert [f.index for f in via] == [f.index for f in direct]
    for a, b in zip(direct, via):
        np.testing.assert_array_equal(a.depth, b.depth)
        np.testing.assert_array_equal(a.color, b.color)
        np.testing.assert_array_equal(a.groundtruth.keypoints_m, b.groundtruth.keypoints_m)


def test_source_process_reports_a_bad_source(tmp_path):
    with pytest.raises(InputError, match="not found"):
        list(SourceProcess(str(tmp_path / "missing")))


def test_pacer_holds_the_rate_and_catches_up_at_most_a_period_after_a_late_release(pacing_clock):
    clock = pacing_clock
    p = Pacer(100.0)
    out = []
    for k in range(7):
        p.wait()
        out.append(clock.now)
        if k == 2:
            clock.now += 0.035  # the work after the third release took 3.5 periods
    t0 = out[0]
    got = [round((t - t0) * 1000, 2) for t in out]
    # on time; then late: released at once, the schedule kept at most one period behind now (the
    # releases due at 45 and 55 ms follow at once), then on the period again
    assert got[:3] == [0.0, 10.0, 20.0], got
    assert got[3:] == pytest.approx([55.0, 55.0, 55.0, 65.0], abs=0.02), got


def test_paced_releases_items_at_their_own_times(pacing_clock):
    from tracker.sources.pacing import paced

    clock = pacing_clock
    times_ns = [0, 20_000_000, 60_000_000]  # items due at 0, 20 and 60 ms
    for rate, want in ((1.0, [0, 20, 60]), (2.0, [0, 10, 30]), (0.0, [0, 0, 0])):
        t0 = clock.now
        seen = [round((clock.now - t0) * 1000, 1) for _ in paced(times_ns, rate, time_ns=lambda t: t)]
        assert seen == pytest.approx(want, abs=0.05), (rate, seen)


def test_pacing_on_the_real_clock_is_never_early():
    import time

    p = Pacer(100.0)
    t = time.monotonic()
    for _ in range(11):
        p.wait()
    assert 0.1 - 1e-3 <= time.monotonic() - t < 1.0  # the upper bound: no gross hang (a loaded machine may be late)


def _open_three(spec: str, **overrides):
    """A scheme registered by a test, as a higher layer registers its own (module level: it travels
    into a SourceProcess child by reference)."""
    from tracker.sim.source import SyntheticSource

    return SyntheticSource(frames=3, seed=2, motion="gestures", **overrides)


def test_a_registered_scheme_opens_here_and_in_the_camera_process():
    from tracker.sources import register_source
    from tracker.sources.registry import _SCHEMES

    register_source("three", _open_three)
    try:
        assert [f.index for f in open_source("three")] == [0, 1, 2]
        assert [f.index for f in SourceProcess("three:")] == [0, 1, 2]  # the child took the registry along
    finally:
        _SCHEMES.pop("three")
    with pytest.raises(InputError, match="not found"):  # unregistered again: a frames directory path
        open_source("three")


def test_recordings_are_a_scheme_that_teleop_registers():
    import teleop  # noqa: F401 - registers *.mcap
    from tracker.sources.registry import schemes

    mcap = schemes()["mcap"]
    assert mcap.matches("/some/where/s.mcap") and not mcap.matches("/some/where/dir")
    assert mcap.opener.__module__ == "teleop"  # the tracker's registry names no teleop module itself


def test_a_bad_spec_option_names_the_option():
    with pytest.raises(InputError, match="unknown option 'fames'"):
        open_source("synthetic:fames=3")
    with pytest.raises(InputError, match="option 'frames' needs a int"):
        open_source("synthetic:frames=many")
