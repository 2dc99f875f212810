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


def test_the_compiled_check_matches_a_plain_reference(frames):
    """free_space (one compiled pass) against a plain numpy reading of the same definition."""
    from tracker.fit.monitor import finger_samples

    cfg = FreeSpaceConfig()
    for fr in frames:
        for kp in (fr.groundtruth.keypoints_m, _slid(fr.groundtruth.keypoints_m, fr.groundtruth.theta, 20)):
            P, owner = finger_samples(kp, cfg.samples)
            intr, w = fr.intrinsics, cfg.window_px
            u = np.rint(P[:, 0] / P[:, 2] * intr.fx + intr.cx).astype(int)
            v = np.rint(P[:, 1] / P[:, 2] * intr.fy + intr.cy).astype(int)
            free = []
            for k in range(len(P)):
                win = fr.depth[v[k] - w:v[k] + w + 1, u[k] - w:u[k] + w + 1]
                seen = win[win > 0]
                free.append(seen.size == 0 or seen.min() > P[k, 2] + cfg.margin)
            free = np.array(free)
            ref = {f: float(free[owner == i].mean()) for i, f in enumerate(("thumb", "index", "middle", "ring", "pinky"))}
            got = free_space(kp, fr.depth, fr.intrinsics, cfg)
            assert got == pytest.approx(ref)
