"""The Kinect path through the real libfreenect_sync, replaying a dump with Debian's fakenect.

Dumps are in the format of ``fakenect-record``: the ``%u`` field of a file name holds the Kinect's
60 MHz camera ticks (a uint32 that wraps every 71.6 s), the ``%lf`` field the host's seconds."""
import json
import re
import time

import numpy as np
import pytest
import yaml

from tracker.errors import InputError
from tracker.sim.source import SyntheticSource
from tracker.sources import open_source
from tracker.sources.kinect import KinectSource, _find, write_fakenect_dump
from tracker.sources.kinect_clock import TICK_WRAP, ticks_to_ns
from tracker.sources.pacing import paced

FRAME_TICKS = 2_000_000  # 30 Hz at 60 MHz
PERIOD_MS = 1000.0 / 30

pytestmark = pytest.mark.skipif(_find("libfreenect_sync.so.0.5") is None or _find("libfreenect.so.0.5", "fakenect") is None,
                                reason="Debian's libfreenect0.5 is not installed (make test installs it)")


@pytest.fixture(scope="module")
def dumped(tmp_path_factory):
    frames = list(SyntheticSource(frames=6, seed=11, motion="gestures"))
    out = tmp_path_factory.mktemp("fakenect")
    write_fakenect_dump(frames, out, tail_frames=3)
    return frames, out


def test_dump_format(dumped):
    frames, out = dumped
    index = (out / "INDEX.txt").read_text().split()
    # Host seconds in %lf, camera ticks in %u; colour 50,000 ticks (0.83 ms) after its depth frame.
    assert index[0].startswith("d-1.000000-0-") and index[1].startswith("r-1.000833-50000-")
    blob = (out / index[0]).read_bytes()
    header = b"P5 640 480 65535\n"
    assert blob.startswith(header) and len(blob) == len(header) + 640 * 480 * 2
    raw = np.frombuffer(blob[len(header):], dtype="<u2").reshape(480, 640)
    np.testing.assert_array_equal(raw, frames[0].meta["raw"])
    assert raw.max() <= 2047


def test_fakenect_yields_the_dumped_frames(dumped):
    frames, out = dumped
    src = open_source(f"kinect:fakenect={out},timeout=1.5")
    got = list(src)
    assert len(got) >= len(frames)
    # Every frame comes through bit-exact and in order. fakenect plays the dump on its recorded
    # clock, so a consumer slowed by a loaded machine can miss one (seen once in CI: frame 0);
    # at most one may be missing, none may be out of order or altered.
    raws = [f.meta["raw"] for f in frames]
    matched = []
    for b in got[:len(frames)]:
        k = next((i for i, r in enumerate(raws) if np.array_equal(r, b.meta["raw"])), None)
        assert k is not None, f"frame {b.index}: raw disparity matches no dumped frame"
        matched.append(k)
        np.testing.assert_allclose(frames[k].depth, b.depth)
        if b.color is not None:  # the video stream may start one frame late
            assert any(np.array_equal(frames[j].color, b.color) for j in (k - 1, k, k + 1) if 0 <= j < len(frames))
    assert matched == sorted(matched) and len(set(matched)) >= len(frames) - 1, matched
    assert sum(b.color is not None for b in got[:len(frames)]) >= len(frames) - 1
    assert [f.index for f in got] == list(range(len(got)))


def test_frames_limit_and_bad_dump(dumped, tmp_path):
    _, out = dumped
    got = list(open_source(f"kinect:fakenect={out},frames=2,timeout=1.5"))
    assert len(got) == 2
    with pytest.raises(InputError, match="INDEX.txt"):
        open_source(f"kinect:fakenect={tmp_path}")


# ----------------------------------------------------------------------------- a dump with a wrap
N_WRAP = 120  # frames (4 s)
WRAP_AT = 60  # the last depth frame before the uint32 tick counter wraps: 20,000 ticks before it,
#              so that the wrap falls between this depth frame and its colour frame (50,000 ticks on)
COLOR_OFFSET = 50_000
_NAME = re.compile(r"^([dr])-(\d+\.\d+)-(\d+)-")


def _start_ticks(wrap_at: int) -> int:
    return TICK_WRAP - 20_000 - wrap_at * FRAME_TICKS


def _dump_index(f, wrap_at: int) -> int:
    """Which dumped frame a replayed frame is, from its raw ticks."""
    return ((f.meta["timestamp"] - _start_ticks(wrap_at)) % TICK_WRAP) // FRAME_TICKS


def _dump(out, n: int, wrap_at: int, distinct: int = 24):
    base = list(SyntheticSource(frames=distinct, seed=5, motion="gestures"))
    frames = [base[i % distinct] for i in range(n)]
    write_fakenect_dump(frames, out, tail_frames=3, start_ticks=_start_ticks(wrap_at), color_offset_ticks=COLOR_OFFSET)
    return frames + [frames[-1]] * 3


@pytest.fixture(scope="module")
def wrapped(tmp_path_factory):
    """A 4 s dump whose tick counter wraps after 2 s, read once through libfreenect + fakenect."""
    out = tmp_path_factory.mktemp("fakenect_wrap")
    frames = _dump(out, N_WRAP, WRAP_AT)
    before = time.time_ns()
    got = list(KinectSource(fakenect=str(out), timeout=1.5))
    after = time.time_ns()
    return frames, out, got, (before, after)


def test_wrap_dump_is_in_tick_format(wrapped):
    _, out, _, _ = wrapped
    names = (out / "INDEX.txt").read_text().split()
    parsed = [_NAME.match(n).groups() for n in names]
    d = [(float(s), int(t)) for k, s, t in parsed if k == "d"]
    r = [(float(s), int(t)) for k, s, t in parsed if k == "r"]
    assert len(d) == len(r) == N_WRAP + 3
    ticks = [t for _, t in d]
    assert all(0 <= t < TICK_WRAP for _, t in d + r)
    assert all((b - a) % TICK_WRAP == FRAME_TICKS for a, b in zip(ticks, ticks[1:]))  # 60 MHz, 30 Hz
    assert ticks[WRAP_AT] == TICK_WRAP - 20_000 and ticks[WRAP_AT + 1] == FRAME_TICKS - 20_000  # the wrap
    assert r[WRAP_AT][1] == COLOR_OFFSET - 20_000  # ... between that depth frame and its colour
    assert all((tr - td) % TICK_WRAP == COLOR_OFFSET for (_, td), (_, tr) in zip(d, r))
    secs = [s for s, _ in d]
    assert np.allclose(np.diff(secs), 1 / 30, atol=2e-6)  # the host clock, which fakenect follows
    assert np.allclose([sr - sd for (sd, _), (sr, _) in zip(d, r)], COLOR_OFFSET / 60e6, atol=2e-6)


def test_frame_times_advance_across_the_wrap(wrapped):
    frames, _, got, _ = wrapped
    assert len(got) >= 0.95 * N_WRAP - 1
    raw_ticks = [f.meta["timestamp"] for f in got]
    assert any(b < a for a, b in zip(raw_ticks, raw_ticks[1:])), "the replay must cross the wrap"
    t = np.array([f.t_ns for f in got], dtype=np.int64)
    steps_ms = np.diff(t) / 1e6
    # Every step is a whole number of frames (33.3 ms ± 2 ms): one, or more where a loaded machine
    # dropped frames of fakenect's real-time replay (a few at most).
    k = np.rint(steps_ms / PERIOD_MS)
    assert np.all(k >= 1), steps_ms
    assert np.all(np.abs(steps_ms - k * PERIOD_MS) <= 2.0), steps_ms
    assert (k - 1).sum() <= max(1, 0.05 * len(got)), steps_ms
    # t_ns is the camera clock unwrapped: the raw ticks since the first frame (modulo the wrap: the
    # replay is shorter than one wrap period) in ns.
    for f in got:
        assert f.clock == "camera"
        since = (f.meta["timestamp"] - got[0].meta["timestamp"]) % TICK_WRAP
        assert abs(f.t_ns - got[0].t_ns - ticks_to_ns(since)) <= 1
    # Each frame carries the dumped frame of its camera time, bit-exact.
    for f in got:
        np.testing.assert_array_equal(f.meta["raw"], frames[_dump_index(f, WRAP_AT)].meta["raw"])


def test_colour_paired_across_the_wrap(wrapped):
    frames, _, got, _ = wrapped
    # The recorded frames, without the tail that repeats the last one for readers that read ahead
    # (fakenect ends its replay right after the dump's last colour frame, which may then be lost).
    recorded = [f for f in got if _dump_index(f, WRAP_AT) < N_WRAP]
    assert len(recorded) >= 0.95 * N_WRAP - 1
    with_color = [f for f in recorded if f.color is not None]
    assert len(with_color) >= 0.99 * len(recorded), [f.index for f in recorded if f.color is None]
    for f in with_color:
        assert (f.meta["color_timestamp"] - f.meta["timestamp"]) % TICK_WRAP == COLOR_OFFSET
        np.testing.assert_array_equal(f.color, frames[_dump_index(f, WRAP_AT)].color)
    # The frame whose colour lies across the wrap, and its neighbours, have their colour.
    near = [f for f in got if abs(_dump_index(f, WRAP_AT) - WRAP_AT) <= 2]
    assert len(near) >= 3 and all(f.color is not None for f in near), [f.meta["timestamp"] for f in near]


def test_host_capture_time(wrapped):
    _, _, got, (before, after) = wrapped
    cap = np.array([f.host_capture_ns for f in got], dtype=np.int64)
    recv = np.array([f.meta["host_receive_ns"] for f in got], dtype=np.int64)
    t = np.array([f.t_ns for f in got], dtype=np.int64)
    # The camera clock onto the host clock by the least-delayed frame so far.
    offset = np.minimum.accumulate(recv - t)
    np.testing.assert_array_equal(cap, t + offset)
    assert np.all(np.diff(cap) > 0)  # monotonic
    assert np.all(cap <= recv)
    assert before <= cap[0] and recv[-1] <= after
    # Close to the host's time of receipt. The bound is loose because fakenect replays slower than
    # recorded (about 1 ms per frame here, more on a loaded machine: its sleeps do not count its
    # own work), which the least-delayed-frame offset shows as a growing delay over the 4 s; the
    # old reading (ticks as µs) was off by tens of seconds, and no mapping at all gives 0.
    delay_ms = (recv - cap) / 1e6
    assert np.median(delay_ms) < 1000 and np.max(delay_ms) < 2500, delay_ms


def test_paced_replay_across_the_wrap(wrapped, pacing_clock):
    # The pacing's own clock is a fake one (its sleeps exact): what is tested is the replay's
    # times across the wrap, not the machine's load (the real clock's pacing: test_sources.py).
    _, _, got, _ = wrapped
    i = next((k for k in range(1, len(got)) if got[k].meta["timestamp"] < got[k - 1].meta["timestamp"]), None)
    assert i is not None, "the replay must cross the wrap"
    window = got[max(0, i - 15):i + 15]
    expect = (np.array([f.t_ns for f in window]) - window[0].t_ns) / 1e9
    assert np.all(np.diff(expect) > 0.030) and expect[-1] < 2.0  # 30 Hz frames, in order
    released = [pacing_clock.now for _ in paced(window, rate=1.0)]
    rel = np.array(released) - released[0]
    np.testing.assert_allclose(rel, expect, atol=1e-4)  # each at its own time (the fake clock ticks 1 µs a read)
    # the step across the wrap is one frame: a wrong unwrap would wait about 71 s (or not at all)
    step_at_wrap = rel[i - max(0, i - 15)] - rel[i - max(0, i - 15) - 1]
    assert 0.030 <= step_at_wrap <= 0.040, step_at_wrap


SMALL_WRAP_AT = 14


@pytest.fixture(scope="module")
def small_wrapped(tmp_path_factory):
    out = tmp_path_factory.mktemp("fakenect_small")
    return out, _dump(out, 40, SMALL_WRAP_AT, distinct=12)


def test_cli_frames_info_and_track(small_wrapped, tmp_path, capsys):
    from teleop.cli import main

    dump, _ = small_wrapped
    assert main(["frames", "info", f"kinect:fakenect={dump}", "--json"]) == 0
    info = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert info["frames"] >= 40 and info["resolution"] == [640, 480]
    # All but the first (the colour stream starts after it) and the dump's last (fakenect ends its
    # replay right after it) have their colour.
    assert info["frames_with_color"] >= info["frames"] - 2

    out = tmp_path / "track.jsonl"
    assert main(["track", f"kinect:fakenect={dump}", "--out", str(out)]) == 0
    states = [json.loads(line) for line in out.read_text().splitlines()]
    assert len(states) >= 15  # the tracker's first frame is slow: frames played meanwhile are dropped
    t = np.array([s["t_ns"] for s in states], dtype=np.int64)
    steps_ms = np.diff(t) / 1e6
    k = np.rint(steps_ms / PERIOD_MS)
    assert np.all(k >= 1) and np.all(np.abs(steps_ms - k * PERIOD_MS) <= 2.0), steps_ms
    assert (t[-1] - t[0]) / 1e6 >= 20 * PERIOD_MS  # the 1.4 s of the dump, its wrap at 0.5 s inside it
    assert sum(s["status"] in ("tracking", "init") for s in states) >= len(states) // 2


def test_camera_file_replaces_the_calibration(small_wrapped, tmp_path):
    cam = tmp_path / "kinect.yaml"
    cam.write_text(yaml.safe_dump({"width": 640, "height": 480, "fx": 590.0, "fy": 590.0, "cx": 320.0, "cy": 240.0,
                                   "depth_scale": 0.001, "registered": False,
                                   "color": {"width": 640, "height": 480, "fx": 530.0, "fy": 530.0, "cx": 320.0,
                                             "cy": 240.0},
                                   "depth_to_color": [[1, 0, 0, -0.03], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]]}))
    dump, frames = small_wrapped
    src = open_source(f"kinect:fakenect={dump},frames=3,timeout=1.5", camera=str(cam))
    assert src.intrinsics.fx == 590.0 and not src.registered
    got = list(src)
    assert len(got) == 3 and all(f.intrinsics.fx == 590.0 for f in got)
    # Colour registered with the file's calibration: not the dumped (already registered) image.
    with_color = [f for f in got if f.color is not None]
    assert with_color and not any(np.array_equal(f.color, frames[_dump_index(f, SMALL_WRAP_AT)].color)
                                  for f in with_color)
    bad = tmp_path / "bad.yaml"
    bad.write_text(yaml.safe_dump({"width": 640, "height": 480, "fx": 590.0, "fy": -1, "cx": 320.0, "cy": 240.0,
                                   "depth_scale": 0.001}))
    with pytest.raises(InputError, match=r"bad\.yaml.*fy"):
        KinectSource(fakenect=str(dump), camera=str(bad))
