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
    # the open hand is free: no geometry pair penetrating, and the solve's collision rows start from
    # it (pairs whose bounding capsules overlap at the knuckles are kept as close as they are there)
    q = h.clamp(np.zeros(h.n))
    assert cc.penetration(q).depth_mm == 0.0
    np.testing.assert_array_equal(caps.arrays.rest, caps.distances(q))


@pytest.mark.parametrize("name", ["default", "allegro_right", "shadow_right", "inspire_right"])
def test_capsules_hold_their_links_geometry(name):
    """Bounding capsules: every vertex of a link's collision geometry lies inside its capsule, so
    capsules kept apart mean the exact geometry is apart too."""
    from retarget.collision import _geometry_model, _shape_points

    h = _hand(name)
    caps = CapsuleSet.build(h)
    pts = {}
    for o in _geometry_model(h).geometryObjects:
        p = _shape_points(o.geometry)
        if p is not None:
            pts.setdefault(int(o.parentJoint), []).append(p @ o.placement.rotation.T + o.placement.translation)
    joints = {c.joint for c in caps.capsules}
    assert joints <= set(pts)
    for j in joints:  # a flat link may have a few capsules side by side: each point in one of them
        P = np.concatenate(pts[j])
        outside = np.full(len(P), np.inf)
        for c in (c for c in caps.capsules if c.joint == j):
            d = c.b - c.a
            t = np.clip((P - c.a) @ d / max(d @ d, 1e-18), 0, 1)
            outside = np.minimum(outside, np.linalg.norm(P - (c.a + t[:, None] * d), axis=1) - c.radius)
        assert outside.max() < 1e-9


@pytest.mark.parametrize("name", ["default", "allegro_right"])
def test_capsule_distance_jacobian_matches_finite_differences(name, rng):
    h = _hand(name)
    caps = CapsuleSet.build(h)
    q = rng.uniform(h.lower, h.upper)
    d0 = caps.distances(q)
    rows, d, J = caps.near(q, np.sort(d0)[5] + 1e-9)  # the 6 closest pairs
    assert len(rows) == 6
    np.testing.assert_allclose(d, d0[rows])
    for k in range(h.n):
        dq = np.zeros(h.n)
        dq[k] = 1e-6
        np.testing.assert_allclose(J[:, k], (caps.distances(q + dq)[rows] - caps.distances(q - dq)[rows]) / 2e-6,
                                   atol=1e-5)


def test_the_solve_keeps_fingers_apart_when_targets_cross():
    h = _hand("default")
    caps = CapsuleSet.build(h)
    q_open = h.clamp(np.zeros(h.n))
    tips = h.fingertips(q_open)
    i, m = h.finger_names.index("index"), h.finger_names.index("middle")
    targets = tips.copy()
    targets[i], targets[m] = tips[m] + [0, 0, 0.003], tips[i] - [0, 0, 0.003]  # index and middle swap places
    free = ik_solve(h, targets, q_open, iterations=30)
    assert caps.distances(free).min() < -0.003  # without the term the fingers pass through each other
    q = ik_solve(h, targets, q_open, iterations=30, collision=caps)
    assert caps.distances(q).min() > -0.001
    assert np.all(q >= h.lower) and np.all(q <= h.upper)


SHIPPED = ["allegro_right", "shadow_right", "inspire_right"]


def _postures():
    """The gestures of the hand model and a 5 mm pinch of each finger."""
    from retarget.pinch import human_pinch
    from tracker.model.postures import GESTURES

    out = []
    for g in GESTURES:
        th = np.zeros(28)
        th[6:] = GESTURES[g]
        out.append((g, th, None))
    for f in ("index", "middle", "ring", "pinky"):
        out.append((f"pinch_{f}", human_pinch(f, 0.005), f))
    return out


@pytest.mark.parametrize("name", SHIPPED)
def test_shipped_hands_pinch_without_fingers_passing_through_each_other(name):
    """The shipped configs (self_collision: true): no two fingers' exact collision geometry (coal)
    penetrates by more than 1 mm in any gesture, a pinching pair's fingertip links excepted, and
    the pinches still close where the hand can reach (<= 10 mm)."""
    from retarget.pinch import tip_gaps
    from retarget.retargeter import PINCH_OPEN, Retargeter, human_tip_vectors

    if not shared_path("data", "urdf").is_dir():
        pytest.skip("shared URDFs not present")
    rt = Retargeter(HANDS / f"{name}.yaml", cutoff_hz=0)
    assert rt.collision is not None  # on by default for the shipped hands
    h = rt.robot
    cc = CollisionChecker(h)
    t = h.human_fingers.index("thumb")
    reach = {"inspire_right": {"middle": 0.013, "ring": 0.033, "pinky": 0.053}}.get(name, {})  # the kinematics' least gaps
    for label, th, finger in _postures():
        rt.q_raw = rt.targets.open_q.copy()
        for _ in range(3):
            q, _ = rt.solve(th)
            rt.q_raw = q
        v = human_tip_vectors(rt.human, th, h.human_fingers)  # pinch contact as the benchmark defines it
        contact = [(t, j) for j in range(len(v)) if j != t and np.linalg.norm(v[j] - v[t]) < PINCH_OPEN]
        pen = cc.penetration(q, contact=contact)
        assert pen.depth_mm <= 1.0, (label, pen.pairs)
        if finger in h.human_fingers:
            gap = tip_gaps(h.fingertips(q), h.human_fingers)[finger]
            assert gap <= max(0.010, reach.get(finger, 0) + 0.001), (label, gap)


def test_pinching_fingertips_are_exempt_from_the_collision_rows():
    h = _hand("allegro_right")
    caps = CapsuleSet.build(h)
    from retarget.retargeter import Pinch

    assert not caps.exempt(None).any()
    t, i = h.finger_names.index("thumb"), h.finger_names.index("index")
    ex = caps.exempt(Pinch(np.array([t]), np.array([i]), np.array([12.0]), np.zeros((1, 3))))
    tip_joint = {f: h.model.frames[tid].parentJoint for f, tid in enumerate(h.tip_ids)}
    names = {tuple(sorted((caps.capsules[a].finger, caps.capsules[b].finger))) for a, b in caps.pairs[ex]}
    assert ex.any() and names == {tuple(sorted((t, i)))}
    assert all(caps.capsules[a].joint == tip_joint[caps.capsules[a].finger] and
               caps.capsules[b].joint == tip_joint[caps.capsules[b].finger] for a, b in caps.pairs[ex])
