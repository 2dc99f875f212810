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


def test_pacer_holds_the_rate():
    import time

    p = Pacer(100.0)
    t = time.perf_counter()
    for _ in range(11):
        p.wait()
    assert 0.09 <= time.perf_counter() - t < 0.2


def test_paced_releases_items_at_their_own_times():
    import time

    from tracker.sources.pacing import paced

    times_ns = [0, 20_000_000, 60_000_000]  # items due at 0, 20 and 60 ms
    t0 = time.monotonic()
    seen = [(time.monotonic() - t0) for _ in paced(times_ns, 1.0, time_ns=lambda t: t)]
    assert seen[0] < 0.005 and 0.019 <= seen[1] < 0.03 and 0.059 <= seen[2] < 0.08
    t0 = time.monotonic()
    list(paced(times_ns, 2.0, time_ns=lambda t: t))  # twice as fast
    assert 0.029 <= time.monotonic() - t0 < 0.05
    t0 = time.monotonic()
    list(paced(times_ns, 0.0, time_ns=lambda t: t))  # as fast as they come
    assert time.monotonic() - t0 < 0.005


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
