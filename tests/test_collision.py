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
    # the open hand is free: no geometry pair penetrating
    q = h.clamp(np.zeros(h.n))
    assert cc.penetration(q).depth_mm == 0.0


@pytest.mark.parametrize("name", ["allegro_right", "shadow_right", "inspire_right"])
def test_capsules_overlap_in_the_open_hand_only_between_neighbouring_fingers(name):
    """Bounding capsules are rounder than the links they hold: in the open hand (the calibration's)
    some overlap where the exact geometry does not (side-by-side knuckles or fingertips), and the
    solve keeps those no closer than there. Only neighbouring fingers (not the thumb) may do so;
    fingers further apart, and the thumb, are clear of each other by more than the margin."""
    from retarget.calibration import calibrate
    from retarget.retargeter import COLLISION_MARGIN

    h = _hand(name)
    open_q = calibrate(h).open_q
    caps = CapsuleSet.build(h, open_q)
    assert CollisionChecker(h).penetration(open_q).depth_mm == 0.0
    d = caps.distances(open_q)
    thumb = h.finger_names.index("thumb")
    fa, fb = (np.array([caps.capsules[i].finger for i in caps.pairs[:, c]]) for c in (0, 1))
    neighbours = (np.abs(fa - fb) == 1) & (fa != thumb) & (fb != thumb)
    assert (d[~neighbours] > COLLISION_MARGIN).all(), [
        (h.finger_names[a], h.finger_names[b], round(x * 1000, 1)) for a, b, x in
        zip(fa[~neighbours], fb[~neighbours], d[~neighbours]) if x <= COLLISION_MARGIN]
    # and the solve's floor for a pair is what it has there, never more overlap
    np.testing.assert_allclose(np.minimum(caps.arrays.rest, COLLISION_MARGIN)[~neighbours], COLLISION_MARGIN)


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
    thr = np.sort(d0)[5] + 1e-9
    rows, d, J = caps.near(q, thr)  # the 6 closest pairs (more on a tie: a fingertip's slices)
    assert len(rows) == int((d0 < thr).sum()) >= 6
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
    penetrates by more than 1 mm in any gesture (the fingertips of a pair the human pinches within
    PINCH_CLOSE may touch, at most CONTACT_TOLERANCE_MM deep), and the pinches close where the hand
    can reach: the fingertip surfaces <= 2 mm apart or the tip frames <= 10 mm."""
    from retarget.pinch import tip_gaps
    from retarget.retargeter import PINCH_CLOSE, Retargeter, human_tip_vectors

    if not shared_path("data", "urdf").is_dir():
        pytest.skip("shared URDFs not present")
    rt = Retargeter(HANDS / f"{name}.yaml", cutoff_hz=0)
    assert rt.collision is not None  # on by default for the shipped hands
    h = rt.robot
    cc = CollisionChecker(h)
    t = h.human_fingers.index("thumb")
    reach = {"inspire_right": {"middle": 0.013, "ring": 0.033, "pinky": 0.053}}.get(name, {})  # the kinematics' least gaps
    # (+2 mm over them: a pinch aims at the fingertips touching, ``calibrate_contact``; Inspire pinky's 1.2 mm)
    # (+2 mm: a pinch aims at the fingertips touching, ``calibrate_contact``: Inspire pinky 1.2 mm apart)
    for label, th, finger in _postures():
        rt.q_raw = rt.targets.open_q.copy()
        for _ in range(3):
            q, _ = rt.solve(th)
            rt.q_raw = q
        v = human_tip_vectors(rt.human, th, h.human_fingers)  # pinch contact as the benchmark defines it
        contact = [(t, j) for j in range(len(v)) if j != t and np.linalg.norm(v[j] - v[t]) < PINCH_CLOSE]
        pen = cc.penetration(q, contact=contact)
        assert pen.depth_mm <= 1.0 and pen.contact_mm <= 2.0, (label, pen)
        if finger in h.human_fingers:
            j = h.human_fingers.index(finger)
            gap = tip_gaps(h.fingertips(q), h.human_fingers)[finger]
            surface = cc.tip_gap_mm(q, t, j)
            assert surface <= 2.0 or gap <= max(0.010, reach.get(finger, 0) + 0.002), (label, gap, surface)


def test_pinching_fingertips_are_exempt_from_the_collision_rows():
    """Only a pair the human is actually pinching (closure 1: within PINCH_CLOSE) puts its fingertip
    capsules in contact mode (allowed to touch, ``rest_for``); half-closed, they are held part of
    the way to the margin; every other pair keeps its usual floor."""
    h = _hand("allegro_right")
    caps = CapsuleSet.build(h)
    from retarget.retargeter import COLLISION_MARGIN, Pinch

    assert not caps.exempt(None).any()
    t, i = h.finger_names.index("thumb"), h.finger_names.index("index")

    def pinch(closure):
        return Pinch(np.array([t]), np.array([i]), np.array([12.0]), np.zeros((1, 3)), np.array([closure]))

    ex = caps.exempt(pinch(1.0))
    tip_joint = {f: h.model.frames[tid].parentJoint for f, tid in enumerate(h.tip_ids)}
    names = {tuple(sorted((caps.capsules[a].finger, caps.capsules[b].finger))) for a, b in caps.pairs[ex]}
    assert ex.any() and names == {tuple(sorted((t, i)))}
    assert all(caps.capsules[a].joint == tip_joint[caps.capsules[a].finger] and
               caps.capsules[b].joint == tip_joint[caps.capsules[b].finger] for a, b in caps.pairs[ex])
    assert not caps.exempt(pinch(0.5)).any()  # not pinching yet: not exempt
    rest = caps.rest_for(pinch(1.0), COLLISION_MARGIN)
    np.testing.assert_allclose(rest[ex], np.minimum(caps.arrays.rest[ex], -caps.touch[t, i]))
    np.testing.assert_array_equal(rest[~ex], caps.arrays.rest[~ex])
    half = caps.rest_for(pinch(0.5), COLLISION_MARGIN)[ex]
    assert (half > rest[ex]).all() and (half < COLLISION_MARGIN).all()
    np.testing.assert_array_equal(caps.rest_for(pinch(0.0), COLLISION_MARGIN)[ex],
                                  np.minimum(caps.arrays.rest[ex], COLLISION_MARGIN))


def test_penetration_is_the_same_each_time_it_is_asked():
    """coal through Pinocchio's shared GeometryData gave a different penetration for the same
    posture on each call (cached GJK/EPA state); the checker's distances must not depend on history."""
    h = _hand("shadow_right")
    cc = CollisionChecker(h)
    rng = np.random.default_rng(3)
    qs = [rng.uniform(h.lower, h.upper) for _ in range(6)]
    first = [cc._distances(q, range(cc.n_pairs)) for q in qs]
    again = [cc._distances(q, range(cc.n_pairs)) for q in reversed(qs)][::-1]
    for a, b in zip(first, again):
        np.testing.assert_array_equal(a, b)


@pytest.mark.xfail(strict=True, reason="known defect: a bistable pinch on the Shadow hand (docs/architecture.md, "
                                       "retarget decisions); remove this mark when it is mended")
def test_a_pinch_does_not_depend_on_the_rounding_of_its_input(monkeypatch):
    """The same human pinch (ring to thumb, 5 mm), its fingertip vectors perturbed by one part in
    1e12, must give the same robot pinch: today two of Shadow's knuckle pairs sit exactly at their
    collision floor, rounding decides whether the solve gets its extra iterations, and the ring
    ends either touching or 8 mm apart."""
    import retarget.retargeter as R
    from retarget.pinch import human_pinch

    if not shared_path("data", "urdf").is_dir():
        pytest.skip("shared URDFs not present")
    rt = R.Retargeter(HANDS / "shadow_right.yaml", cutoff_hz=0)
    h = rt.robot
    cc = CollisionChecker(h)
    t, j = h.human_fingers.index("thumb"), h.human_fingers.index("ring")
    th = human_pinch("ring", 0.005)
    exact = R.human_tip_vectors
    rng = np.random.default_rng(0)
    monkeypatch.setattr(R, "human_tip_vectors",
                        lambda *a: exact(*a) * (1.0 + 1e-12 * rng.standard_normal((len(h.human_fingers), 3))))
    gaps = []
    for _ in range(16):
        rt.q_raw = rt.targets.open_q.copy()
        for _ in range(3):
            q, _ = rt.solve(th)
            rt.q_raw = q
        gaps.append(cc.tip_gap_mm(q, t, j))
    assert max(gaps) - min(gaps) < 0.5, np.round(gaps, 2)
