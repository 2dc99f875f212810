"""The Kinect path through the real libfreenect_sync, replaying a dump with Debian's fakenect."""
import numpy as np
import pytest

from tracker.errors import InputError
from tracker.sim.source import SyntheticSource
from tracker.sources import open_source
from tracker.sources.kinect import _find, write_fakenect_dump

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
    assert index[0].startswith("d-1.000000-0-") and index[1].startswith("r-1.001000-0-")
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
