"""The figures that judge the tracker on held-out data (tracker.fit.evaluation.evaluate_sequences),
checked with a scripted stand-in for the tracker whose every answer is known, and the held-out
suites through `teleop eval` (one key per suite)."""
import json

import numpy as np

from tracker.camera import KINECT_V1
from tracker.fit.evaluation import evaluate_sequences
from tracker.frame import Frame, GroundTruth
from tracker.hand_state import HandState

KP = np.tile([0.0, 0.0, 0.7], (21, 1))


def _frames():
    """Two sequences of 6 frames: the hand absent for the first 2 of each."""
    out = []
    for seq in range(2):
        for k in range(6):
            i = 6 * seq + k
            gt = GroundTruth(None, KP.copy(), visible=k >= 2)
            out.append(Frame(i, np.zeros((480, 640), np.float32), KINECT_V1, t_ns=i, groundtruth=gt,
                             meta={"sequence": seq}))
    return out


class Scripted:
    """Answers from a script keyed by frame index: (status, error in mm along x)."""
    made = 0

    def __init__(self, script):
        Scripted.made += 1
        self.script = script

    def step(self, fr):
        status, err = self.script[fr.index]
        kp = None if err is None else KP + np.array([err / 1000, 0, 0])
        return HandState(fr.index, fr.t_ns, status, kp, None if kp is None else np.zeros(28),
                         ms={"init": 10.0} if status == "init" else {})


def test_status_honesty_entry_and_no_hand_frames_are_counted():
    script = {0: ("lost", None), 1: ("tracking", 5.0),  # a hand claimed where there is none
              2: ("init", 40.0), 3: ("tracking", 5.0), 4: ("tracking", 30.0), 5: ("tracking", 100.0),
              6: ("lost", None), 7: ("lost", None), 8: ("init", 50.0), 9: ("init", 50.0), 10: ("lost", None),
              11: ("lost", None)}
    Scripted.made = 0
    out, records = evaluate_sequences(_frames(), lambda: Scripted(script))
    assert Scripted.made == 2  # a cold start per sequence
    assert out["frames_with_hand"] == 8 and out["no_hand_frames"] == 4
    assert out["no_hand_frames_reported_tracking"] == 1
    assert out["tracking_fraction"] == round(3 / 8, 4)
    assert out["tracking_over_25mm"] == round(2 / 3, 4)  # 30 mm and 100 mm of the three tracked
    assert out["tracking_elsewhere"] == round(1 / 3, 4)  # 100 mm: not the hand at all
    assert sum(out["tracking_over_25mm_kinds"].values()) == 2  # each frame over 25 mm has its kind
    assert out["keypoint_error_mm"]["mean"] == round((5 + 30 + 100) / 3, 3)
    assert out["sequences_with_hand"] == 2 and out["sequences_never_tracking"] == 1
    assert out["frames_to_tracking_after_entry"] == {"n": 1, "median": 1.0, "max": 1.0}
    assert out["init_ms"]["median"] == 10.0


def test_teleop_eval_reports_each_held_out_suite_apart(capsys):
    import pytest

    from teleop.cli import main
    from tracker.sim.motion import real_motion_available

    if not real_motion_available():
        pytest.skip("the real motion of the motion suite lives in ../shared, which is absent")
    assert main(["eval", "heldout:split=test,sequences=1,frames=12", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert set(out) == {"motion", "gestures", "scenes"}
    for suite, figures in out.items():
        assert figures["source"].startswith(f"heldout:suite={suite},split=test")
        assert figures["frames"] == 12 and "tracking_over_25mm" in figures


def test_teleop_eval_tracks_the_hand_the_held_out_suites_show(capsys, caplog):
    from teleop.cli import main

    assert main(["eval", "heldout:suite=gestures,split=test,sequences=1,frames=8,side=left", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["source"].endswith("side=left") and out["frames"] == 8
    # a left-hand suite and a right-hand tracker: refused by name, not silently run
    assert main(["eval", "heldout:split=test,sequences=1,frames=8,side=left", "--side", "right"]) == 2
    assert "shows a left hand but --side says right" in caplog.text
    # the same for tracking a held-out source, and for a synthetic one
    assert main(["track", "heldout:suite=gestures,split=test,sequences=1,frames=2,side=left", "--side", "right",
                 "--out", "/dev/null"]) == 2
    assert main(["track", "synthetic:frames=2,side=left", "--side", "right", "--out", "/dev/null"]) == 2
    assert caplog.text.count("shows a left hand but --side says right") == 3
    # a side the suites do not know: named, not run
    assert main(["eval", "heldout:split=test,sequences=1,frames=2,side=middle"]) == 2
    assert "side must be right or left, got 'middle'" in caplog.text


def test_wrong_fits_are_told_apart_by_kind():
    from tracker.fit.evaluation import wrong_fit_kind
    from tracker.model.hand_model import HandModel
    from tracker.model.rotations import exp_so3

    truth = HandModel().keypoints(np.r_[0.0, 0.0, 0.7, 0.2, -0.3, 0.1, np.zeros(22)])
    c = truth[[0, 5, 9, 13, 17]].mean(axis=0)
    axis = (truth[9] - truth[0]) / np.linalg.norm(truth[9] - truth[0])
    normal = np.cross(truth[5] - truth[0], truth[17] - truth[0])
    normal /= np.linalg.norm(normal)
    turn = lambda R: (truth - c) @ R.T + c  # noqa: E731
    assert wrong_fit_kind(truth, truth) == "posture"  # (none of the others: the caller asks only of fits > 25 mm off)
    assert wrong_fit_kind(turn(exp_so3(np.pi * axis)), truth) == "palm_flipped"
    assert wrong_fit_kind(truth + [0.0, 0.05, 0.0], truth) == "palm_misplaced"
    assert wrong_fit_kind(turn(exp_so3(np.radians(45) * normal)), truth) == "rotated"
    # the fingers one slot towards the thumb: the model's index on the data's middle finger, ...
    chains = [list(range(5 + 4 * i, 9 + 4 * i)) for i in range(4)]
    slot = truth.copy()
    for i in range(3):
        slot[chains[i]] = truth[chains[i + 1]]
    slot[chains[3]] = 2 * truth[chains[3]] - truth[chains[2]]
    assert wrong_fit_kind(slot, truth) == "finger_slot"
    bent = truth.copy()
    bent[[7, 8]] = truth[6] + (truth[[7, 8]] - truth[6]) @ exp_so3(np.radians(80) * np.cross(axis, normal)).T
    assert wrong_fit_kind(bent, truth) == "posture"


def test_tracking_from_the_truth_starts_there_and_measures_what_tracking_loses():
    """``evaluate_from_truth``: a held-out sequence started at the model's fit of its true keypoints
    is tracked from its first frame (no initialisation), near the truth; the floor is the fit's own error."""
    from tracker.fit.evaluation import evaluate_from_truth
    from tracker.fit.tracker import HandTracker
    from tracker.sim.heldout import HeldoutSource

    made = []

    def make():
        made.append(HandTracker())
        return made[-1]

    src = HeldoutSource(suite="gestures", split="test", sequences=2, frames=24)
    out = evaluate_from_truth(src, make)
    assert len(made) == 2 and out["sequences"] == 2
    with_hand = sum(fr.groundtruth.visible for fr in src)
    assert 0 < out["frames"] < with_hand  # the frames after each start (past the entry)
    assert 0 < out["ik_floor_mm"]["mean"] < 8.0
    # started at the truth: tracked from the first frame on, not initialised, and near it at first
    assert out["frames_until_first_loss"]["min"] >= 1
    assert out["error_by_quarter_mm"][0] < 15.0
    assert out["keypoint_error_mm"]["mean"] >= out["ik_floor_mm"]["mean"] - 1.0
    assert all(t.reraces == 0 for t in made)


def test_start_at_refuses_a_pose_or_size_it_cannot_use():
    import pytest

    from tracker.errors import InputError
    from tracker.fit.tracker import HandTracker

    tr = HandTracker()
    with pytest.raises(InputError, match="theta must be 28 finite numbers"):
        tr.start_at(np.zeros(27))
    with pytest.raises(InputError, match="theta must be 28 finite numbers"):
        tr.start_at(np.full(28, np.nan))
    with pytest.raises(InputError, match=r"scale must be a number in the tracker's scale_range \[0.8, 1.25\]"):
        tr.start_at(np.zeros(28), scale=2.0)
    assert tr.theta is None and not tr.tracking  # nothing taken from a refused start
    theta = np.r_[0.0, 0.0, 0.7, np.zeros(25)]
    theta[6] = 10.0  # beyond the joint's limit: clipped
    tr.start_at(theta, scale=1.1)
    assert tr.tracking and tr.scale == 1.1 and tr.model.within_limits(tr.theta)
