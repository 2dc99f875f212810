import numpy as np
import pytest

from tracker.model.hand_model import (FINGERS, JOINT_NAMES, N_PARAMS, PARAM_NAMES, POSTURE_NAMES, HandModel, HandShape,
                                posture_index)
from tracker.model.rotations import exp_so3, left_jacobian_so3, log_so3, quat_from_matrix, quat_to_matrix, rot_y, rot_z


def random_theta(model, rng):
    th = np.zeros(N_PARAMS)
    th[0:3] = rng.normal(0, 0.3, 3)
    th[3:6] = rng.normal(0, 1.2, 3)
    th[6:] = rng.uniform(model.lower[6:], model.upper[6:])
    return th


def test_counts_and_names():
    assert len(PARAM_NAMES) == 28 and len(POSTURE_NAMES) == 22 and len(JOINT_NAMES) == 16
    assert PARAM_NAMES[:6] == ("tx", "ty", "tz", "rx", "ry", "rz")
    m = HandModel()
    # flexion on every joint (16), abduction on the wrist and the five finger bases (6)
    assert sum(n.endswith("_flex") for n in POSTURE_NAMES) == 16
    assert sum(n.endswith("_abd") for n in POSTURE_NAMES) == 6
    assert m.keypoints(np.zeros(28)).shape == (21, 3)


def test_fk_rest_pose_by_hand():
    m = HandModel()
    s = m.shape
    kp = m.keypoints(np.zeros(28))
    np.testing.assert_allclose(kp[0], 0.0, atol=1e-12)
    # index finger at rest: base position, then the segments along the splayed x axis
    a = np.radians(s.splay_deg["index"])
    d = np.array([np.cos(a), np.sin(a), 0.0])
    L = np.asarray(s.lengths["index"])
    base = np.asarray(s.base_positions["index"])
    np.testing.assert_allclose(kp[5], base, atol=1e-12)
    np.testing.assert_allclose(kp[6], base + L[0] * d, atol=1e-12)
    np.testing.assert_allclose(kp[8], base + L.sum() * d, atol=1e-12)


def test_fk_flexion_by_hand():
    m = HandModel()
    s = m.shape
    th = np.zeros(28)
    th[posture_index("middle_mcp_flex")] = np.pi / 2
    th[0:3] = (0.1, -0.2, 0.5)
    kp = m.keypoints(th)
    base = np.asarray(s.base_positions["middle"]) + th[0:3]
    L = np.asarray(s.lengths["middle"])
    # a 90 degree MCP flexion points the finger straight towards the palm side (-z)
    np.testing.assert_allclose(kp[12], base + np.array([0, 0, -L.sum()]), atol=1e-12)
    # wrist flexion rotates the whole hand about the wrist's y axis
    th2 = np.zeros(28)
    th2[posture_index("wrist_flex")] = 0.3
    np.testing.assert_allclose(m.keypoints(th2), m.keypoints(np.zeros(28)) @ rot_y(0.3).T, atol=1e-12)
    # global rotation and translation act last
    th3 = np.zeros(28)
    th3[3:6] = (0.2, -0.4, 0.9)
    th3[0:3] = (1, 2, 3)
    np.testing.assert_allclose(m.keypoints(th3), m.keypoints(np.zeros(28)) @ exp_so3(th3[3:6]).T + (1, 2, 3), atol=1e-12)


@pytest.mark.parametrize("side", ["right", "left"])
def test_jacobian_matches_finite_differences(side, rng):
    m = HandModel(side=side)
    bones = np.repeat(np.arange(17), 4)
    local = rng.normal(0, 0.02, (len(bones), 3))
    h = 1e-6
    for _ in range(25):
        th = random_theta(m, rng)
        J = m.jacobian(m.forward(th), bones, local)
        assert J.shape == (len(bones), 3, 28)
        Jn = np.empty_like(J)
        for k in range(28):
            d = np.zeros(28)
            d[k] = h
            Jn[:, :, k] = (m.points(m.forward(th + d), bones, local) - m.points(m.forward(th - d), bones, local)) / (2 * h)
        np.testing.assert_allclose(J, Jn, atol=1e-7)


def test_jacobian_of_keypoints_nonzero_structure():
    m = HandModel()
    J = m.jacobian(m.forward(np.zeros(28)), m.keypoint_bones, m.keypoint_local)
    # the index tip does not move with the thumb's parameters, the thumb tip not with the index's
    idx = [posture_index(n) for n in POSTURE_NAMES if n.startswith("index")]
    th = [posture_index(n) for n in POSTURE_NAMES if n.startswith("thumb")]
    assert np.all(J[8][:, th] == 0) and np.all(J[4][:, idx] == 0)
    assert np.abs(J[8][:, idx]).sum() > 0


def test_joint_limits(rng):
    m = HandModel()
    th = rng.normal(0, 3, 28)
    c = m.clamp(th)
    assert m.within_limits(c)
    assert not m.within_limits(th)
    np.testing.assert_array_equal(c[:6], th[:6])  # the global pose is unlimited
    lo, hi = np.degrees(m.lower[posture_index("index_pip_flex")]), np.degrees(m.upper[posture_index("index_pip_flex")])
    assert lo <= 0 and 100 <= hi <= 120


def test_left_hand_is_mirror_image(rng):
    r, l = HandModel(side="right"), HandModel(side="left")
    th = random_theta(r, rng)
    th[0:6] = 0
    np.testing.assert_allclose(l.keypoints(th), r.keypoints(th) * np.array([1, -1, 1]), atol=1e-12)


def test_shape_parameters_scale_the_hand():
    th = np.zeros(28)
    base = HandModel().keypoints(th)
    big = HandModel(HandShape().variant(scale=1.2)).keypoints(th)
    np.testing.assert_allclose(big, 1.2 * base, atol=1e-12)
    long_index = HandModel(HandShape().variant(length_factors={"index": 1.1})).keypoints(th)
    assert np.linalg.norm(long_index[8] - long_index[5]) == pytest.approx(1.1 * np.linalg.norm(base[8] - base[5]))
    np.testing.assert_allclose(long_index[12], base[12])
    with pytest.raises(ValueError):
        HandShape(scale=-1.0)


def test_rotation_helpers(rng):
    for _ in range(20):
        r = rng.normal(0, 1, 3)
        R = exp_so3(r)
        np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-12)
        np.testing.assert_allclose(exp_so3(log_so3(R)), R, atol=1e-9)
        np.testing.assert_allclose(quat_to_matrix(quat_from_matrix(R)), R, atol=1e-12)
        dr = rng.normal(0, 1e-6, 3)
        np.testing.assert_allclose(exp_so3(r + dr), exp_so3(left_jacobian_so3(r) @ dr) @ R, atol=1e-10)
    np.testing.assert_allclose(rot_z(np.pi / 2) @ [1, 0, 0], [0, 1, 0], atol=1e-15)


def test_compiled_exp_and_log_match_scipy(rng):
    from scipy.spatial.transform import Rotation

    # random axes at angles from 0 to just below pi: tiny ones (the series branch), ordinary ones,
    # and near pi (the quaternion's w near 0, where Shepperd's other branches take over)
    axes = rng.normal(size=(600, 3))
    axes /= np.linalg.norm(axes, axis=1, keepdims=True)
    angles = np.concatenate([10.0 ** rng.uniform(-10, -5, 100), rng.uniform(0, np.pi, 400),
                             np.pi - 10.0 ** rng.uniform(-9, -3, 100)])
    for r in axes * angles[:, None]:
        R = Rotation.from_rotvec(r).as_matrix()
        np.testing.assert_allclose(exp_so3(r), R, atol=1e-14)
        np.testing.assert_allclose(log_so3(R), r, atol=2e-7 if np.linalg.norm(r) > np.pi - 1e-3 else 1e-12)
    assert np.array_equal(log_so3(np.eye(3)), np.zeros(3))
    np.testing.assert_allclose(exp_so3([0.0, 0.0, 0.0]), np.eye(3), atol=0)
    # a rotation by more than pi comes back the short way round
    np.testing.assert_allclose(log_so3(exp_so3([0.0, 0.0, 1.5 * np.pi])), [0.0, 0.0, -0.5 * np.pi], atol=1e-12)
