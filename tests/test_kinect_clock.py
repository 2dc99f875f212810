"""The Kinect v1 camera clock (tracker.sources.kinect_clock): 60 MHz uint32 ticks → ns, unwrapping
across the wrap (also between a depth frame and its colour frame), colour pairing by camera time,
and the mapping of camera time onto the host clock. No libfreenect needed."""
import numpy as np
import pytest
import yaml

from tracker.errors import InputError
from tracker.sources.kinect_clock import (PAIR_TOLERANCE_NS, TICK_WRAP, TICKS_PER_SECOND, CameraClock, HostClockMap,
                                          TickUnwrapper, ns_to_ticks, pair_color, tick_delta, ticks_to_ns)

FRAME = 2_000_000  # ticks per 30 Hz frame


def test_ticks_are_60_mhz():
    assert ticks_to_ns(TICKS_PER_SECOND) == 1_000_000_000
    assert ticks_to_ns(FRAME) == 33_333_333
    assert ticks_to_ns(60) == 1000  # 60 ticks per µs, not 1
    assert ticks_to_ns(1) == 17  # 16.67 ns, rounded
    assert ticks_to_ns(120_000) == 2_000_000
    assert ns_to_ticks(PAIR_TOLERANCE_NS) == 480_000
    for t in (0, 1, 59, 123_456_789, TICK_WRAP - 1, 5 * TICK_WRAP + 17):
        assert ns_to_ticks(ticks_to_ns(t)) == t
    # The wrap period: 2**32 ticks = 71.58 s.
    assert ticks_to_ns(TICK_WRAP) / 1e9 == pytest.approx(71.5828, abs=1e-4)


def test_tick_delta_across_the_wrap():
    assert tick_delta(10, 5) == 5 and tick_delta(5, 10) == -5
    assert tick_delta(30_000, TICK_WRAP - 20_000) == 50_000
    assert tick_delta(TICK_WRAP - 20_000, 30_000) == -50_000
    assert tick_delta(0, TICK_WRAP - FRAME) == FRAME


def _stream(start: int, n: int, step: int = FRAME):
    return [(start + k * step) % TICK_WRAP for k in range(n)]


def test_unwrapper_counts_on_across_wraps():
    start = TICK_WRAP - 10 * FRAME
    raw = _stream(start, 200)  # 200 frames (6.7 s): one wrap, at frame 10
    assert any(r < raw[0] for r in raw), "the test stream must wrap"
    u = TickUnwrapper()
    got = [u(r) for r in raw]
    assert got[0] == start
    assert np.all(np.diff(got) == FRAME)
    # Several wraps (more than 71.6 s of frames).
    raw = _stream(start, 3 * 2148)  # 2148 frames ≈ one wrap period
    u = TickUnwrapper()
    got = np.array([u(r) for r in raw])
    assert np.all(np.diff(got) == FRAME) and got[-1] > 2 * TICK_WRAP


def test_unwrapper_small_steps_back_stay_small():
    u = TickUnwrapper()
    assert u(TICK_WRAP - 1000) == TICK_WRAP - 1000
    assert u(500) == TICK_WRAP + 500  # forward across the wrap
    assert u(TICK_WRAP - 2000) == TICK_WRAP - 2000  # a frame out of order, back across it
    assert u(1500) == TICK_WRAP + 1500
    with pytest.raises(ValueError):
        u(TICK_WRAP)


def test_unwrapper_with_host_time_survives_a_long_stall():
    # 50 s without frames (more than half the 71.6 s wrap): ticks alone are ambiguous, the host's
    # monotonic clock says how many wraps went by.
    u = TickUnwrapper()
    t0 = TICK_WRAP - FRAME
    assert u(t0, host_ns=0) == t0
    gap = 50 * TICKS_PER_SECOND
    assert u((t0 + gap) % TICK_WRAP, host_ns=50_000_000_000 + 3_000_000) == t0 + gap  # 3 ms of host jitter
    # Without the host time, the nearest value is 71.6 s - 50 s back: wrong, which is why the
    # driver passes it.
    v = TickUnwrapper()
    v(t0)
    assert v((t0 + gap) % TICK_WRAP) != t0 + gap


@pytest.mark.parametrize("color_first", [False, True])
def test_wrap_between_depth_and_colour(color_first):
    """Depth just before the wrap, its colour just after (and the reverse order of arrival)."""
    clock = CameraClock()
    d_raw = TICK_WRAP - 20_000
    c_raw = (d_raw + 50_000) % TICK_WRAP  # 30_000: wrapped
    if color_first:
        c = clock.color(c_raw, host_ns=1_000)
        d = clock.depth(d_raw, host_ns=2_000)
    else:
        d = clock.depth(d_raw, host_ns=1_000)
        c = clock.color(c_raw, host_ns=2_000)
    assert c - d == 50_000
    assert pair_color(d, [c]) == c
    # And on: both streams keep one time line over the next frames.
    for k in range(1, 5):
        dk = clock.depth((d_raw + k * FRAME) % TICK_WRAP, host_ns=1_000 + k * 33_333_333)
        ck = clock.color((c_raw + k * FRAME) % TICK_WRAP, host_ns=2_000 + k * 33_333_333)
        assert dk - d == k * FRAME and ck - dk == 50_000


def test_colour_stream_starting_late_joins_the_depth_time_line():
    # The depth stream has run across several wraps before colour starts.
    clock = CameraClock()
    raw = _stream(TICK_WRAP - FRAME, 2 * 2148 + 3)
    for k, r in enumerate(raw):
        d = clock.depth(r, host_ns=k * 33_333_333)
    c = clock.color((raw[-1] + 60_000) % TICK_WRAP, host_ns=len(raw) * 33_333_333 - 33_000_000)
    assert c - d == 60_000 and d > 2 * TICK_WRAP


def test_pairing_tolerance_is_in_nanoseconds():
    d = 10 * FRAME
    assert pair_color(d, []) is None
    assert pair_color(d, [d + 120_000]) == d + 120_000  # 2 ms: same instant
    assert pair_color(d, [d - 120_000, d + 40_000, d + FRAME]) == d + 40_000  # the nearest
    assert pair_color(d, [d + 480_000]) == d + 480_000  # 8 ms: the default tolerance, inclusive
    assert pair_color(d, [d + 480_001]) is None
    assert pair_color(d, [d + FRAME, d - FRAME]) is None  # neighbours' colour frames
    assert pair_color(d, [d + 60_000], tolerance_ns=1_000_000) == d + 60_000  # 1 ms = 60,000 ticks
    assert pair_color(d, [d + 60_001], tolerance_ns=1_000_000) is None
    # The old reading of ticks as µs (16,000 "µs" = 0.27 ms of ticks) would refuse a 2 ms offset.
    assert pair_color(d, [d + 120_000], tolerance_ns=ticks_to_ns(16_000)) is None


def test_host_clock_map_takes_the_least_delayed_frame():
    m = HostClockMap()
    cam0 = 123_456_789_000  # any camera time
    host0 = 1_700_000_000_000_000_000
    delays_ms = [5.0, 3.0, 9.0, 1.0, 4.0, 30.0, 2.0]
    out = []
    for k, dms in enumerate(delays_ms):
        cam = cam0 + k * 33_333_333
        recv = host0 + k * 33_333_333 + int(dms * 1e6)
        out.append((m.update(cam, recv), recv))
    # Offset = min so far of (receive - camera).
    mins = np.minimum.accumulate(delays_ms)
    for k, ((cap, recv), mn) in enumerate(zip(out, mins)):
        assert cap == host0 + k * 33_333_333 + int(mn * 1e6)
        assert cap <= recv
    caps = [c for c, _ in out]
    assert all(b > a for a, b in zip(caps, caps[1:]))
    assert m.offset_ns == host0 + 1_000_000 - cam0
    assert m.to_host(cam0) == host0 + 1_000_000
    with pytest.raises(ValueError):
        HostClockMap().to_host(0)


def test_kinect_camera_file(tmp_path):
    from tracker.sources.kinect import KINECT_V1_COLOR, KINECT_V1_DEPTH_TO_COLOR, load_kinect_camera

    base = {"width": 640, "height": 480, "fx": 580.0, "fy": 581.0, "cx": 318.0, "cy": 242.0, "depth_scale": 0.001}
    p = tmp_path / "kinect.yaml"
    p.write_text(yaml.safe_dump(base))
    cal = load_kinect_camera(p)
    assert (cal.depth.fx, cal.depth.fy, cal.depth.cx, cal.depth.cy) == (580.0, 581.0, 318.0, 242.0)
    assert cal.color == KINECT_V1_COLOR and np.array_equal(cal.depth_to_color, KINECT_V1_DEPTH_TO_COLOR)
    assert cal.registered is None
    T = [[1, 0, 0, -0.0254], [0, 1, 0, 0.001], [0, 0, 1, 0.002], [0, 0, 0, 1]]
    p.write_text(yaml.safe_dump({**base, "registered": False, "depth_to_color": T,
                                 "color": {"width": 640, "height": 480, "fx": 520.0, "fy": 521.0, "cx": 320.0,
                                           "cy": 240.0}}))
    cal = load_kinect_camera(p)
    assert cal.registered is False and cal.color.fx == 520.0 and np.allclose(cal.depth_to_color, T)
    # Errors name the file and the field.
    p.write_text(yaml.safe_dump({**base, "width": 320}))
    with pytest.raises(InputError, match=r"kinect\.yaml.*'width'"):
        load_kinect_camera(p)
    p.write_text(yaml.safe_dump({k: v for k, v in base.items() if k != "fy"}))
    with pytest.raises(InputError, match=r"kinect\.yaml.*'fy'"):
        load_kinect_camera(p)
    p.write_text(yaml.safe_dump({**base, "color": {**base, "height": 240}}))
    with pytest.raises(InputError, match=r"kinect\.yaml.*color.*'height'"):
        load_kinect_camera(p)
    p.write_text(yaml.safe_dump({**base, "depth_to_color": [[1, 0], [0, 1]]}))
    with pytest.raises(InputError, match=r"kinect\.yaml.*'depth_to_color'"):
        load_kinect_camera(p)
    with pytest.raises(InputError, match="not found"):
        load_kinect_camera(tmp_path / "missing.yaml")


def test_the_shipped_kinect_camera_file_loads():
    from pathlib import Path

    from tracker.camera import KINECT_V1
    from tracker.sources.kinect import load_kinect_camera

    cal = load_kinect_camera(Path(__file__).resolve().parents[1] / "configs" / "cameras" / "kinect_v1.yaml")
    assert cal.depth == KINECT_V1 and cal.registered is True
