import numpy as np
import pytest

from tracker.model.hand_model import HandModel
from tracker.fit.keypoint_fit import fit_keypoints
from tracker.model.postures import GESTURES
from tracker.sim.motion import real_postures

from .conftest import shared_or_skip


def test_fit_recovers_keypoints_of_known_postures(rng):
    m = HandModel()
    names = ["relaxed", "pinch", "point", "cylinder", "ok"]
    th = np.zeros((len(names), 28))
    th[:, 3:6] = (0.3, -0.2, 0.4)
    th[:, 0:3] = (0.01, 0.02, 0.5)
    for i, n in enumerate(names):
        th[i, 6:] = GESTURES[n]
    th = np.clip(th, m.lower, m.upper)
    kp = np.stack([m.keypoints(t) for t in th])
    fit = fit_keypoints(kp, fit_scale=False, iterations=60, temporal=0.0)  # unrelated postures
    assert np.all(fit.rms_mm < 1.0), fit.rms_mm
    assert all(m.within_limits(t) for t in fit.theta)


def test_fit_rejects_bad_input():
    with pytest.raises(ValueError, match="shape"):
        fit_keypoints(np.zeros((3, 20, 3)))
    bad = np.zeros((1, 21, 3))
    bad[0, 3, 1] = np.nan
    with pytest.raises(ValueError, match="NaN"):
        fit_keypoints(bad)


def test_real_motion_fits():
    shared_or_skip("data", "postures", "mediapipe_right_hand_621.npy")
    post = real_postures()
    assert post.shape == (621, 22)
    m = HandModel()
    assert np.all(post >= m.lower[6:] - 1e-9) and np.all(post <= m.upper[6:] + 1e-9)
    # real motion moves: the fingers' flexion spans a good range over the sequence
    assert np.ptp(post, axis=0).max() > np.radians(45)
