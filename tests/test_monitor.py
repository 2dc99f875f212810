"""The fit's free-space check (tracker.fit.monitor): a model finger where the depth image shows
nothing is caught, the true pose is not flagged."""
import numpy as np
import pytest

from tracker.fit.monitor import FreeSpaceConfig, fingers_in_free_space, free_space
from tracker.model.rotations import exp_so3
from tracker.sources import open_source


@pytest.fixture(scope="module")
def frames():
    return list(open_source("synthetic:frames=41,seed=5,motion=gestures"))[::10]


def _slid(kp, theta, deg):
    """The keypoints turned about the palm's normal through the palm centre: fingers one slot over."""
    c = kp[[0, 5, 9, 13, 17]].mean(axis=0)
    n = exp_so3(theta[3:6])[:, 2]
    return (kp - c) @ exp_so3(n * np.radians(deg)).T + c


def test_the_true_pose_has_no_finger_in_free_space(frames):
    for fr in frames:
        assert fingers_in_free_space(fr.groundtruth.keypoints_m, fr.depth, fr.intrinsics) == [], fr.index


def test_fingers_one_slot_off_are_caught(frames):
    caught = 0
    for fr in frames:
        kp = _slid(fr.groundtruth.keypoints_m, fr.groundtruth.theta, 20)
        caught += bool(fingers_in_free_space(kp, fr.depth, fr.intrinsics))
    assert caught == len(frames)


def test_a_finger_hidden_behind_a_nearer_surface_is_not_free_space(frames):
    fr = frames[0]
    depth = fr.depth.copy()
    depth[:] = 0.3  # something right in front of the camera covers everything: occlusion, not free space
    assert max(free_space(fr.groundtruth.keypoints_m, depth, fr.intrinsics).values()) == 0.0
    empty = np.zeros_like(fr.depth)  # nothing seen at all: every finger is in free space
    assert set(fingers_in_free_space(fr.groundtruth.keypoints_m, empty, fr.intrinsics, FreeSpaceConfig())) == \
        {"thumb", "index", "middle", "ring", "pinky"}
