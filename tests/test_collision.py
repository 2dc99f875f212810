"""Finger self-collision: pairs from the URDF's collision geometry (coal), capsules fitted to it,
their distance Jacobians, and the solve keeping fingers apart."""
import numpy as np
import pytest

from retarget.collision import CapsuleSet, CollisionChecker, joint_fingers
from retarget.retargeter import ik_solve
from retarget.robot_hand import RobotHand, RobotHandConfig
from tracker.paths import REPO_ROOT, shared_path

HANDS = REPO_ROOT / "configs" / "hands"


def _hand(name):
    if name != "default" and not shared_path("data", "urdf").is_dir():
        pytest.skip("shared URDFs not present")
    return RobotHand(RobotHandConfig.load(HANDS / f"{name}.yaml"))


@pytest.mark.parametrize("name", ["default", "allegro_right"])
def test_collision_pairs_join_different_fingers_only(name):
    h = _hand(name)
    cc = CollisionChecker(h)
    assert cc.n_pairs > 0
    for cp in cc.model.collisionPairs:
        assert cc.finger[cp.first] != cc.finger[cp.second] and min(cc.finger[cp.first], cc.finger[cp.second]) >= 0
    caps = CapsuleSet.build(h)
    assert caps.source == "urdf collision geometry"
    assert {c.finger for c in caps.capsules} == set(range(len(h.finger_names)))
    jf = joint_fingers(h)
    assert all(jf[c.joint] == c.finger for c in caps.capsules)
    # the open hand is free: every capsule pair apart, no geometry pair penetrating
    q = h.clamp(np.zeros(h.n))
    h.fingertips(q)
    assert caps.distances()[0].min() > 0
    assert cc.penetration(q).depth_mm == 0.0


@pytest.mark.parametrize("name", ["default", "allegro_right"])
def test_capsule_distance_jacobian_matches_finite_differences(name, rng):
    h = _hand(name)
    caps = CapsuleSet.build(h)
    q = rng.uniform(h.lower, h.upper)
    h.fingertip_jacobians(q)
    d0, c1, c2 = caps.distances()
    rows = np.argsort(d0)[:6]
    J = caps.distance_jacobian(rows, c1[rows], c2[rows])
    for k in range(h.n):
        dq = np.zeros(h.n)
        dq[k] = 1e-6
        h.fingertips(q + dq)
        dp = caps.distances()[0][rows]
        h.fingertips(q - dq)
        dm = caps.distances()[0][rows]
        np.testing.assert_allclose(J[:, k], (dp - dm) / 2e-6, atol=1e-5)


def test_the_solve_keeps_fingers_apart_when_targets_cross():
    h = _hand("default")
    caps = CapsuleSet.build(h)
    q_open = h.clamp(np.zeros(h.n))
    tips = h.fingertips(q_open)
    i, m = h.finger_names.index("index"), h.finger_names.index("middle")
    targets = tips.copy()
    targets[i], targets[m] = tips[m] + [0, 0, 0.003], tips[i] - [0, 0, 0.003]  # index and middle swap places
    free = ik_solve(h, targets, q_open, iterations=30)
    h.fingertips(free)
    assert caps.distances()[0].min() < -0.003  # without the term the fingers pass through each other
    q = ik_solve(h, targets, q_open, iterations=30, collision=caps)
    h.fingertips(q)
    assert caps.distances()[0].min() > -0.001
    assert np.all(q >= h.lower) and np.all(q <= h.upper)
