"""Pinch fidelity: when the human thumb tip meets another fingertip, the robot's tips meet too,
and open postures are untouched by the pinch term."""
import numpy as np
import pytest

from retarget.pinch import human_pinch, tip_gaps
from retarget.retargeter import PINCH_OPEN, Retargeter, human_tip_vectors
from tracker.model.hand_model import HandModel
from tracker.model.postures import GESTURES
from tracker.paths import REPO_ROOT, shared_path

HANDS = REPO_ROOT / "configs" / "hands"
SHIPPED = ["default", "allegro_right", "inspire_right", "shadow_right"]


def _need(name):
    if name != "default" and not shared_path("data", "urdf").is_dir():
        pytest.skip("shared URDFs not present")


def _settle(rt, theta, frames=3):
    rt.q_raw = rt.targets.open_q.copy()
    for _ in range(frames):
        q, _ = rt.solve(theta)
        rt.q_raw = q
    return q


def test_human_pinch_posture_has_the_asked_gap():
    m = HandModel()
    for f in ("index", "middle", "ring", "pinky"):
        th = human_pinch(f, 0.005)
        v = human_tip_vectors(m, th, ["thumb", f])
        assert np.linalg.norm(v[0] - v[1]) == pytest.approx(0.005, abs=5e-4), f
        assert m.within_limits(th)
    with pytest.raises(ValueError, match="thumb"):
        human_pinch("thumb")


@pytest.mark.parametrize("name", SHIPPED)
def test_thumb_index_pinch_closes_on_every_shipped_hand(name):
    _need(name)
    th = human_pinch("index", 0.005)
    on = Retargeter(HANDS / f"{name}.yaml", cutoff_hz=0)
    off = Retargeter(HANDS / f"{name}.yaml", cutoff_hz=0, pinch=False)
    q_on, q_off = _settle(on, th), _settle(off, th)
    gap_on = tip_gaps(on.robot.fingertips(q_on), on.robot.human_fingers)["index"]
    gap_off = tip_gaps(off.robot.fingertips(q_off), off.robot.human_fingers)["index"]
    # the fingertip surfaces meet (their collision geometry <= 2 mm apart, no deeper than 1 mm into
    # each other), or the tip frames are within 10 mm (Inspire's tip frames lie off its geometry)
    from retarget.collision import CollisionChecker

    h = on.robot
    cc = CollisionChecker(h)
    t, i = h.human_fingers.index("thumb"), h.human_fingers.index("index")
    surface, surface_off = cc.tip_gap_mm(q_on, t, i), cc.tip_gap_mm(q_off, t, i)
    assert -1.0 <= surface <= 2.0 or gap_on <= 0.010, (gap_on, surface)
    # closer than without the pinch term, unless without it the tips pass into each other
    assert gap_on < gap_off or surface_off < -1.0, (gap_on, gap_off, surface_off)


@pytest.mark.parametrize("name", SHIPPED)
def test_open_postures_are_untouched_by_the_pinch_term(name):
    _need(name)
    on = Retargeter(HANDS / f"{name}.yaml", cutoff_hz=0)
    off = Retargeter(HANDS / f"{name}.yaml", cutoff_hz=0, pinch=False)
    m = HandModel()
    for g in ("open", "spread", "point", "victory"):
        th = np.zeros(28)
        th[6:] = GESTURES[g]
        v = human_tip_vectors(m, th, ["thumb", "index", "middle", "ring", "pinky"])
        assert np.linalg.norm(v[1:] - v[0], axis=1).min() > PINCH_OPEN  # not a pinch
        np.testing.assert_allclose(_settle(on, th, 1), _settle(off, th, 1), atol=1e-12)
