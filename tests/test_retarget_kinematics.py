"""The compiled fingertip kinematics (retarget.kinematics) against Pinocchio's, on every shipped hand
(revolute axes along x/y/z and unaligned, mimic joints, a wrist below the palm on Shadow), and the
closest points of two segments against brute force."""
import numpy as np
import pytest

from retarget import kinematics as kn
from retarget.robot_hand import RobotHand, RobotHandConfig
from tracker.paths import REPO_ROOT, shared_path

HANDS = REPO_ROOT / "configs" / "hands"
NAMES = ["default", "allegro_right", "allegro_left", "shadow_right", "inspire_right", "inspire_left"]


def _robot(name):
    if name != "default" and not shared_path("data", "urdf").is_dir():
        pytest.skip("shared URDFs not present")
    return RobotHand(RobotHandConfig.load(HANDS / f"{name}.yaml"))


@pytest.mark.parametrize("name", NAMES)
def test_fingertips_and_jacobians_match_pinocchio(name):
    h = _robot(name)
    k = h.kin
    args = (k.parent, k.place, k.axis, k.kind, k.tip_joint, k.tip_place, k.tip_moves, k.palm_joint, k.palm_place,
            k.E, k.c)
    rng = np.random.default_rng(1)
    for _ in range(5):
        q = rng.uniform(h.lower, h.upper)
        tips_p, J_p = h.fingertip_jacobians(q)
        tips_n, J_n = kn.fingertip_jacobians(q, *args)
        np.testing.assert_allclose(tips_n, tips_p, atol=1e-12)
        np.testing.assert_allclose(J_n, J_p, atol=1e-10)
        np.testing.assert_allclose(kn.fingertips(q, *args), h.fingertips(q), atol=1e-12)


def test_segment_closest_points_against_brute_force():
    rng = np.random.default_rng(3)
    s = np.linspace(0, 1, 2001)
    for n in range(200):
        p1, q1, p2, q2 = rng.normal(size=(4, 3))
        if n % 4 == 1:
            q2 = p2.copy()  # a degenerate segment (a sphere): the case the NumPy version got wrong
        if n % 4 == 2:
            q1 = p1 + 1e-7
        x1, x2 = kn._closest(p1, q1, p2, q2)
        P, Q = p1 + s[:, None] * (q1 - p1), p2 + s[:, None] * (q2 - p2)
        brute = np.linalg.norm(P[:, None] - Q[None], axis=2).min()
        # 2001 samples a segment: the brute force lies above the true minimum by < (|d|/2000)²-ish
        # (a segment shorter than 1e-6 is taken as its first end: within 1e-6 of the true minimum)
        assert brute - 1e-3 <= np.linalg.norm(x1 - x2) <= brute + 1e-6


def test_a_urdf_with_a_continuous_joint_is_an_error_naming_the_file_and_joint(tmp_path):
    """Pinocchio gives a continuous joint two coordinates (cos, sin), which neither the
    retargeter nor the compiled kinematics can take: loading the hand says so, naming the file and
    the joint (it had named only the file)."""
    import re
    import shutil

    from tracker.errors import InputError

    src = HANDS / "default_hand" / "default_hand.urdf"
    text = src.read_text()
    name = re.search(r'<joint name="([^"]+)" type="revolute"', text).group(1)
    text = text.replace(f'<joint name="{name}" type="revolute"', f'<joint name="{name}" type="continuous"', 1)
    (tmp_path / "default_hand").mkdir()
    (tmp_path / "default_hand" / "default_hand.urdf").write_text(text)
    shutil.copy(HANDS / "default.yaml", tmp_path / "hand.yaml")
    with pytest.raises(InputError, match=rf"default_hand\.urdf: joint\(s\) {name} take more than one coordinate"):
        RobotHand(RobotHandConfig.load(tmp_path / "hand.yaml"))
