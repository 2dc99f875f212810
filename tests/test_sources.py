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
