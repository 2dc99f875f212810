"""The RealSense source (tracker.sources.realsense) on recordings that the tests make themselves with
librealsense's software device: a z16 depth stream (and an rgb8 colour stream) of known intrinsics,
depth scale, content, frame numbers and timestamps, recorded through ``rs.recorder`` to a rosbag2
``.db3`` file and played back through ``RealSenseSource(bag=...)``. No physical camera is involved."""
from __future__ import annotations

import sys
import time

import numpy as np
import pytest

from tracker.camera import Intrinsics
from tracker.errors import InputError
from tracker.sources.realsense import HW_WRAP_NS, HostClockMapper, RealSenseSource, _StreamState, open_realsense

DEPTH_INTR = Intrinsics(320, 240, 301.5, 299.25, 158.75, 121.5)
SCALE = 0.00025  # metres per unit (a D400's "high accuracy" setting would be 0.0001)
T0_MS, PERIOD_MS, FRAME0 = 5000.0, 33.25, 40
N = 6


@pytest.fixture(scope="module")
def rs():
    return pytest.importorskip("pyrealsense2", reason="pyrealsense2 (Intel RealSense SDK) is not installed")


def _rs_intrinsics(rs, intr: Intrinsics):
    i = rs.intrinsics()
    i.width, i.height, i.fx, i.fy, i.ppx, i.ppy = intr.width, intr.height, intr.fx, intr.fy, intr.cx, intr.cy
    i.model = rs.distortion.none
    i.coeffs = [0.0] * 5
    return i


def _stream(rs, kind, uid, intr: Intrinsics, fmt, bpp):
    s = rs.video_stream()
    s.type, s.index, s.uid = kind, 0, uid
    s.width, s.height, s.fps, s.bpp, s.fmt = intr.width, intr.height, 30, bpp, fmt
    s.intrinsics = _rs_intrinsics(rs, intr)
    return s


def record(rs, path, depth_units: list, scale: float, intr: Intrinsics, colors: list | None = None,
           color_intr: Intrinsics | None = None, domain=None, t_ms=None, numbers=None, color_first=False):
    """Record depth frames (uint16 units) and optionally rgb8 colour frames to ``path`` (.db3)."""
    domain = domain or rs.timestamp_domain.hardware_clock
    n = len(depth_units)
    t_ms = [T0_MS + i * PERIOD_MS for i in range(n)] if t_ms is None else t_ms
    numbers = [FRAME0 + i for i in range(n)] if numbers is None else numbers
    dev = rs.software_device()
    ds = dev.add_sensor("Stereo Module")
    ds.add_read_only_option(rs.option.depth_units, scale)
    dprof = ds.add_video_stream(_stream(rs, rs.stream.depth, 0, intr, rs.format.z16, 2)).as_video_stream_profile()
    cs = cprof = None
    if colors is not None:
        color_intr = color_intr or intr
        cs = dev.add_sensor("RGB Camera")
        cprof = cs.add_video_stream(_stream(rs, rs.stream.color, 1, color_intr, rs.format.rgb8, 3)).as_video_stream_profile()
        ext = rs.extrinsics()
        ext.rotation, ext.translation = [1.0, 0, 0, 0, 1.0, 0, 0, 0, 1.0], [0.0, 0.0, 0.0]
        dprof.register_extrinsics_to(cprof, ext)
        cprof.register_extrinsics_to(dprof, ext)
    rec = rs.recorder(str(path), dev)
    sensors = [(ds, dprof)] + ([(cs, cprof)] if cs is not None else [])
    queues = []
    for s, p in sensors:
        s.open(p)
        q = rs.frame_queue(4)
        s.start(q)
        queues.append(q)

    def inject(sensor, prof, img, bpp, i, units=0.0):
        f = rs.software_video_frame()
        f.pixels = np.ascontiguousarray(img)
        f.stride, f.bpp = img.shape[1] * bpp, bpp
        f.timestamp, f.domain, f.frame_number, f.profile = t_ms[i], domain, numbers[i], prof
        if units:
            f.depth_units = units
        sensor.on_video_frame(f)

    for i in range(n):
        steps = [lambda: inject(ds, dprof, depth_units[i].astype(np.uint16), 2, i, scale)]
        if colors is not None:
            steps.append(lambda: inject(cs, cprof, colors[i].astype(np.uint8), 3, i))
        for step in (steps[::-1] if color_first else steps):
            step()
        time.sleep(0.002)
    for s, _ in sensors:
        s.stop()
        s.close()
    del rec, queues, sensors, ds, cs, dev  # the recorder writes the file out when it goes
    assert path.is_file() and path.stat().st_size > 0
    return path


def depth_content(i: int, intr: Intrinsics = DEPTH_INTR) -> np.ndarray:
    """Units: a ramp that changes with the frame, a hole of no data (0) and the z16 maximum."""
    yy, xx = np.mgrid[:intr.height, :intr.width]
    d = 2000 + 7 * xx + 3 * yy + 100 * i
    d[20:60, 30:90] = 0
    d[-5:, -5:] = 65535
    return d.astype(np.uint16)


def color_content(i: int, w: int, h: int, block: int) -> np.ndarray:
    """RGB blocks of ``block`` pixels: R by column block, G by row block, B the frame."""
    yy, xx = np.mgrid[:h, :w]
    return np.stack([(xx // block) * 20 % 256, (yy // block) * 30 % 256, np.full_like(xx, 10 * i)], -1).astype(np.uint8)


def _edges(img: np.ndarray) -> np.ndarray:
    """Pixels whose 3x3 neighbourhood is not of one colour."""
    from scipy import ndimage

    return np.any([ndimage.maximum_filter(img[..., k], 3) != ndimage.minimum_filter(img[..., k], 3)
                   for k in range(3)], axis=0)


@pytest.fixture(scope="module")
def rec_same(rs, tmp_path_factory):
    """Depth + colour of the same camera and size (colour already registered), hardware clock."""
    colors = [color_content(i, DEPTH_INTR.width, DEPTH_INTR.height, 16) for i in range(N)]
    p = record(rs, tmp_path_factory.mktemp("rs") / "same.db3", [depth_content(i) for i in range(N)], SCALE,
               DEPTH_INTR, colors)
    return p, colors


def test_depth_intrinsics_and_times_as_recorded(rec_same):
    path, _ = rec_same
    src = RealSenseSource(bag=path, color=False)
    assert src.intrinsics == DEPTH_INTR
    assert src.depth_scale == pytest.approx(SCALE, rel=1e-6)
    frames = list(src)
    assert len(frames) == N  # non-real-time playback: every frame
    assert [f.index for f in frames] == list(range(N))
    assert [f.meta["frame_number"] for f in frames] == [FRAME0 + i for i in range(N)]
    for i, f in enumerate(frames):
        assert f.color is None
        assert f.intrinsics == DEPTH_INTR and f.depth.dtype == np.float32
        np.testing.assert_allclose(f.depth, depth_content(i) * SCALE, rtol=1e-6)
        assert (f.depth[20:60, 30:90] == 0).all()
        assert f.meta["timestamp_domain"] == "hardware_clock"
        assert abs(f.t_ns - round((T0_MS + i * PERIOD_MS) * 1e6)) <= 1000  # 1 µs
        # a recording played as fast as possible has no capture time on this host's clock
        assert f.host_capture_ns == 0 and f.clock == ""
    steps = np.diff([f.t_ns for f in frames])
    np.testing.assert_allclose(steps, PERIOD_MS * 1e6, atol=1000)


def test_registered_colour_comes_through_align(rec_same):
    path, colors = rec_same
    frames = list(open_realsense(f"realsense:bag={path}"))  # colour by default, aligned
    assert len(frames) == N
    for i, f in enumerate(frames):
        assert f.color is not None and f.color.dtype == np.uint8 and f.color.shape == (240, 320, 3)
        valid = f.depth > 0
        # same camera: aligned colour is the recorded colour where there is depth (up to a pixel's
        # rounding at the edges of the colour blocks), black where there is none
        off = (f.color != colors[i]).any(-1) & valid
        assert not (off & ~_edges(colors[i])).any()
        assert off.sum() < 0.01 * valid.sum()
        assert (f.color[~valid] == 0).all()
    raw = list(open_realsense(f"realsense:bag={path},align=0,frames=3"))
    assert len(raw) == 3
    for i, f in enumerate(raw):  # as recorded, hole included
        np.testing.assert_array_equal(f.color, colors[i])


def test_colour_of_another_size_is_registered_to_depth(rs, tmp_path):
    # the colour camera sees the same view at twice the resolution (same centre, same extent)
    cintr = Intrinsics(640, 480, 2 * DEPTH_INTR.fx, 2 * DEPTH_INTR.fy, 2 * DEPTH_INTR.cx + 0.5, 2 * DEPTH_INTR.cy + 0.5)
    colors = [color_content(i, 640, 480, 64) for i in range(3)]
    flat = [np.full((240, 320), 4000 + 400 * i, np.uint16) for i in range(3)]  # a wall 1.0-1.2 m away
    path = record(rs, tmp_path / "hires.db3", flat, SCALE, DEPTH_INTR, colors, cintr, color_first=True)
    frames = list(RealSenseSource(bag=path))
    assert len(frames) == 3
    inner = np.zeros((240, 320), bool)  # depth pixels well inside a 32x32 block (64 colour pixels)
    yy, xx = np.mgrid[:240, :320]
    inner[(xx % 32 >= 4) & (xx % 32 < 28) & (yy % 32 >= 4) & (yy % 32 < 28)] = True
    for i, f in enumerate(frames):
        assert f.color.shape == (240, 320, 3)
        expected = color_content(i, 320, 240, 32)  # the same blocks at depth resolution
        np.testing.assert_array_equal(f.color[inner], expected[inner])
        np.testing.assert_allclose(f.depth, flat[i] * SCALE, rtol=1e-6)
    with pytest.raises(InputError, match="align=0 needs a colour stream registered to depth"):
        RealSenseSource(bag=path, align=False)


@pytest.mark.parametrize("domain, clock", [("global_time", "camera"), ("system_time", "host_receive"),
                                           ("hardware_clock", "camera")])
def test_capture_times_on_the_host_clock(rs, tmp_path, domain, clock):
    now_ms = time.time() * 1000.0
    hw = domain == "hardware_clock"
    # the hardware clock ticks 1 µs a frame, less than the host's time between two played frames:
    # host receive − device time then grows, so its least value is the first frame's
    t_ms = [T0_MS + i * 0.001 for i in range(4)] if hw else [now_ms - 500.0 + i * PERIOD_MS for i in range(4)]
    path = record(rs, tmp_path / f"{domain}.db3", [depth_content(i) for i in range(4)], SCALE, DEPTH_INTR,
                  domain=getattr(rs.timestamp_domain, domain), t_ms=t_ms)
    before = time.time_ns()
    frames = list(open_realsense(f"realsense:bag={path},host_clock=1"))
    after = time.time_ns()
    assert len(frames) == 4
    for f, t in zip(frames, t_ms):
        assert f.meta["timestamp_domain"] == domain and f.clock == clock
        assert abs(f.t_ns - round(t * 1e6)) <= 1000
        if hw:  # device time + the least (host receive − device time) so far
            assert before - 10**9 < f.host_capture_ns <= after
        else:  # already on the host's clock
            assert f.host_capture_ns == f.t_ns
    if hw:
        offsets = {f.host_capture_ns - f.t_ns for f in frames}
        assert len(offsets) == 1, offsets  # the least-delayed offset, the first frame's


def test_host_clock_mapper_takes_the_least_delayed_offset():
    m = HostClockMapper(window_s=1.0)
    true_offset = 1_700_000_000_000_000_000
    delays = [9_000_000, 2_000_000, 5_000_000, 2_500_000]
    for k, delay in enumerate(delays):
        dev = k * 33_000_000
        mapped = m.map(dev, dev + true_offset + delay)
        assert mapped - (dev + true_offset) == min(delays[:k + 1])
    # beyond the window, the old best sample no longer counts (the clocks may drift)
    dev = 2_000_000_000
    assert m.map(dev, dev + true_offset + 4_000_000) == dev + true_offset + 4_000_000


def test_hardware_clock_unwraps_and_other_domains_pass_through():
    st = _StreamState(HostClockMapper())
    wrap_ms = HW_WRAP_NS / 1e6
    t1, _, c1 = st.times(wrap_ms - 10.0, "hardware_clock", 10**18)
    t2, _, c2 = st.times(23.0, "hardware_clock", 10**18 + 33_000_000)
    assert c1 == c2 == "camera" and t2 - t1 == 33_000_000
    assert _StreamState(None).times(0.0, "hardware_clock", 123) == (123, 123, "host_receive")
    assert _StreamState(None).times(1.5, "global_time", 123) == (1_500_000, 1_500_000, "camera")


def test_a_played_frame_segments_to_a_hand(rs, tmp_path):
    from tracker.fit.segmentation import HandSegmenter
    from tracker.sim.source import SyntheticSource

    fr = SyntheticSource(frames=1, seed=3, motion="gestures").frame(0)
    units = np.rint(fr.depth / 0.001).astype(np.uint16)  # z16 millimetres, like a D400's default
    path = record(rs, tmp_path / "hand.db3", [units], 0.001, fr.intrinsics, [fr.color])
    got = list(RealSenseSource(bag=path))
    assert len(got) == 1
    f = got[0]
    assert f.color is not None
    for k in ("width", "height", "fx", "fy", "cx", "cy"):  # librealsense keeps them in float32
        assert getattr(f.intrinsics, k) == pytest.approx(getattr(fr.intrinsics, k), rel=1e-6)
    np.testing.assert_allclose(f.depth, units * 0.001, rtol=1e-6)
    seg = HandSegmenter()
    ours, ref = seg(f), seg(fr)
    assert ours.status == ref.status == "hand", ours.reason
    iou = (ours.mask & ref.mask).sum() / (ours.mask | ref.mask).sum()
    assert iou > 0.9, iou


def test_frames_limit_and_options(rec_same):
    path, _ = rec_same
    assert len(list(open_realsense(f"realsense:bag={path},frames=2,color=0"))) == 2
    with pytest.raises(InputError, match="unknown option 'colour'"):
        open_realsense(f"realsense:bag={path},colour=1")
    with pytest.raises(InputError, match="'color' needs a bool"):
        open_realsense(f"realsense:bag={path},color=yes")
    with pytest.raises(InputError, match="frames"):
        open_realsense(f"realsense:bag={path},frames=0")
    with pytest.raises(InputError, match="not both"):
        open_realsense(f"realsense:bag={path},serial=123")
    with pytest.raises(InputError, match="a recording plays what it holds"):
        open_realsense(f"realsense:bag={path},width=640")


def test_bad_bags_are_input_errors(rs, tmp_path):
    with pytest.raises(InputError, match="bag file not found: .*missing.db3"):
        open_realsense(f"realsense:bag={tmp_path / 'missing.db3'}")
    junk = tmp_path / "junk.db3"
    junk.write_bytes(b"not a database" * 100)
    with pytest.raises(InputError, match="cannot read bag .*junk.db3"):
        RealSenseSource(bag=junk)
    with pytest.raises(InputError, match="not a librealsense recording"):
        RealSenseSource(bag=tmp_path / "x.mp4")


def test_colour_asked_of_a_depth_only_recording(rs, tmp_path):
    path = record(rs, tmp_path / "depth.db3", [depth_content(i) for i in range(2)], SCALE, DEPTH_INTR)
    with pytest.raises(InputError, match="has no colour stream"):
        RealSenseSource(bag=path, color=True)
    frames = list(RealSenseSource(bag=path))  # default: colour when there is some
    assert len(frames) == 2 and all(f.color is None for f in frames)


def test_no_device_and_bad_serial(rs):
    if len(rs.context().query_devices()):
        pytest.skip("a RealSense device is connected")
    with pytest.raises(InputError, match="no RealSense device connected"):
        open_realsense("realsense")
    with pytest.raises(InputError, match="serial 0123"):
        open_realsense("realsense:serial=0123")


def test_without_pyrealsense2_the_error_says_how_to_install(monkeypatch, tmp_path):
    monkeypatch.setitem(sys.modules, "pyrealsense2", None)  # import pyrealsense2 → ImportError
    p = tmp_path / "any.db3"
    p.write_bytes(b"x")
    with pytest.raises(InputError, match="pip install pyrealsense2"):
        RealSenseSource(bag=p)
