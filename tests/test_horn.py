import numpy as np
import pytest

from tracker.fit.horn import horn_rigid_fit
from tracker.model.rotations import exp_so3


def test_recovers_known_rotation_and_translation_exactly(rng):
    for _ in range(20):
        P = rng.normal(0, 0.1, (30, 3))
        R = exp_so3(rng.normal(0, 1.5, 3))
        t = rng.normal(0, 0.5, 3)
        fit = horn_rigid_fit(P, P @ R.T + t)
        np.testing.assert_allclose(fit.R, R, atol=1e-10)
        np.testing.assert_allclose(fit.t, t, atol=1e-10)
        assert fit.rms < 1e-10
        assert np.linalg.det(fit.R) == pytest.approx(1.0)


def test_weights_and_noise(rng):
    P = rng.normal(0, 0.1, (200, 3))
    R = exp_so3([0.3, -0.2, 1.0])
    Q = P @ R.T + (0.1, 0.2, 0.6) + rng.normal(0, 1e-3, P.shape)
    Q[:20] += 0.5  # outliers, weighted out
    w = np.ones(200)
    w[:20] = 0.0
    fit = horn_rigid_fit(P, Q, w)
    assert np.degrees(np.arccos((np.trace(fit.R.T @ R) - 1) / 2)) < 0.2


def test_bad_input():
    with pytest.raises(ValueError):
        horn_rigid_fit(np.zeros((2, 3)), np.zeros((2, 3)))
    with pytest.raises(ValueError):
        horn_rigid_fit(np.zeros((5, 3)), np.zeros((4, 3)))
    P = np.random.default_rng(0).normal(size=(6, 3))
    for w in (np.ones(5), np.zeros(6), np.full(6, np.nan)):  # the wrong count, all zero, not finite
        with pytest.raises(ValueError):
            horn_rigid_fit(P, P, w)
