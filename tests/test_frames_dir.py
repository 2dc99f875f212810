import json

import numpy as np
import pytest
from PIL import Image

from tracker.errors import FrameError, InputError
from tracker.frame import Frame
from tracker.sim.source import SyntheticSource
from tracker.sources import open_source
from tracker.sources.frames_dir import FramesDirSource, load_camera_yaml, write_frames_dir
from tracker.camera import KINECT_V1
from tracker.fit.segmentation import HandSegmenter


@pytest.fixture(scope="module")
def frames():
    return list(SyntheticSource(frames=3, seed=2, motion="gestures"))


def test_round_trip(frames, tmp_path):
    n = write_frames_dir(frames, tmp_path / "d")
    assert n == 3
    src = FramesDirSource(tmp_path / "d")
    assert len(src) == 3 and src.intrinsics == KINECT_V1
    for a, b in zip(frames, src):
        assert a.index == b.index
        assert np.max(np.abs(a.depth - b.depth)) <= 0.0005 + 1e-6  # 1 mm units
        np.testing.assert_array_equal((a.depth > 0), (b.depth > 0))
        np.testing.assert_array_equal(a.color, b.color)
        np.testing.assert_allclose(a.groundtruth.keypoints_m, b.groundtruth.keypoints_m, atol=1e-6)
        np.testing.assert_allclose(a.groundtruth.theta, b.groundtruth.theta, atol=1e-7)
    # a second write of what was read gives the same files
    write_frames_dir(FramesDirSource(tmp_path / "d"), tmp_path / "e")
    for name in ("000000.png", "000002.png"):
        np.testing.assert_array_equal(np.array(Image.open(tmp_path / "d/depth" / name)),
                                      np.array(Image.open(tmp_path / "e/depth" / name)))


def test_missing_and_empty_directory(tmp_path):
    with pytest.raises(InputError, match="not found"):
        FramesDirSource(tmp_path / "nope")
    (tmp_path / "empty").mkdir()
    with pytest.raises(InputError, match="camera.yaml"):
        FramesDirSource(tmp_path / "empty")
    (tmp_path / "empty" / "camera.yaml").write_text("width: 640\nheight: 480\nfx: 500\nfy: 500\ncx: 320\ncy: 240\ndepth_scale: 0.001\n")
    with pytest.raises(InputError, match="no depth frames"):
        FramesDirSource(tmp_path / "empty")


def test_camera_yaml_errors_name_file_and_field(tmp_path):
    p = tmp_path / "camera.yaml"
    p.write_text("width: 640\nheight: 480\nfy: 500\ncx: 320\ncy: 240\ndepth_scale: 0.001\n")
    with pytest.raises(InputError, match=r"camera.yaml: missing field 'fx'"):
        load_camera_yaml(p)
    p.write_text("width: 640\nheight: 480\nfx: '500'\nfy: 500\ncx: 320\ncy: 240\ndepth_scale: 0.001\n")
    with pytest.raises(InputError, match="'fx' must be a number"):
        load_camera_yaml(p)
    p.write_text("width: 640\nheight: [480\n")
    with pytest.raises(InputError, match="not valid YAML"):
        load_camera_yaml(p)
    p.write_text("width: 640\nheight: 480\nfx: 500\nfy: 500\ncx: 320\ncy: 240\ndepth_scale: 0.001\nfocal: 3\n")
    with pytest.raises(InputError, match=r"unknown key\(s\) \[.focal.\]"):
        load_camera_yaml(p)


def _dir_with_png(tmp_path, arr):
    d = tmp_path / "d"
    (d / "depth").mkdir(parents=True)
    (d / "camera.yaml").write_text("width: 640\nheight: 480\nfx: 500\nfy: 500\ncx: 320\ncy: 240\ndepth_scale: 0.001\n")
    Image.fromarray(arr).save(d / "depth" / "000000.png")
    return d


def test_8bit_png_is_a_clear_error(tmp_path):
    d = _dir_with_png(tmp_path, np.full((480, 640), 100, dtype=np.uint8))
    with pytest.raises(FrameError, match="16-bit.*8-bit"):
        FramesDirSource(d).frame(0)


def test_wrong_size_png_is_a_clear_error(tmp_path):
    d = _dir_with_png(tmp_path, np.full((240, 320), 700, dtype=np.uint16))
    with pytest.raises(FrameError, match="320x240"):
        FramesDirSource(d).frame(0)


def test_all_zero_frame_is_no_hand(tmp_path):
    d = _dir_with_png(tmp_path, np.zeros((480, 640), dtype=np.uint16))
    fr = FramesDirSource(d).frame(0)
    s = HandSegmenter()(fr)
    assert s.status == "no_hand" and s.reason == "no valid depth" and len(s.points) == 0


def test_nan_depth_is_no_measurement():
    depth = np.full((480, 640), np.nan, dtype=np.float32)
    depth[100:110, 100:110] = 0.7
    fr = Frame(0, depth, KINECT_V1)
    assert fr.meta["invalid_depth_pixels"] == 480 * 640 - 100
    assert fr.valid_pixels == 100
    assert HandSegmenter()(fr).status == "no_hand"
    with pytest.raises(FrameError, match="2-D"):
        Frame(0, np.zeros((480, 640, 2), dtype=np.float32), KINECT_V1)
    with pytest.raises(FrameError, match="dtype"):
        Frame(0, np.zeros((480, 640), dtype=np.uint16), KINECT_V1)


def test_open_source_specs(tmp_path):
    src = open_source("synthetic:frames=2,seed=4,motion=gestures")
    assert len(list(src)) == 2
    with pytest.raises(InputError, match="unknown option 'fps'"):
        open_source("synthetic:fps=3")
    with pytest.raises(InputError, match="needs a int"):
        open_source("synthetic:frames=many")
    with pytest.raises(InputError, match="not found"):
        open_source(str(tmp_path / "missing"))


def test_groundtruth_jsonl_errors(tmp_path, frames):
    write_frames_dir(frames[:1], tmp_path / "d")
    (tmp_path / "d" / "groundtruth.jsonl").write_text(json.dumps({"frame": 0, "keypoints_m": [[0, 0, 0]]}) + "\n")
    with pytest.raises(InputError, match="groundtruth.jsonl:1.*21 x 3"):
        FramesDirSource(tmp_path / "d")


def test_synthetic_incomplete_option_is_checked():
    with pytest.raises(InputError, match="incomplete must be one of"):
        open_source("synthetic:frames=2,incomplete=missing_thumb")
