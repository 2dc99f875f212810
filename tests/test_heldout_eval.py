"""The figures that judge the tracker on held-out data (tracker.fit.evaluation.evaluate_sequences),
checked with a scripted stand-in for the tracker whose every answer is known, and the held-out
suites through `teleop eval` (one key per suite)."""
import json

import numpy as np
import pytest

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
    """Answers from a script keyed by frame index: (status, error in mm along x[, reason])."""
    made = 0

    def __init__(self, script):
        Scripted.made += 1
        self.script = script

    def step(self, fr):
        status, err, *reason = self.script[fr.index]
        kp = None if err is None else KP + np.array([err / 1000, 0, 0])
        return HandState(fr.index, fr.t_ns, status, kp, None if kp is None else np.zeros(28),
                         ms={"init": 10.0} if status == "init" else {}, reason=reason[0] if reason else "")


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
    # sequence 0's tracked frames with the hand (5, 30, 100 mm); sequence 1 never tracked: left out
    assert out["keypoint_error_mm_by_sequence"] == [45.0]
    assert out["init_held_back"] == {"image_edge": {"fits": 0, "over_25mm": 0}, "arm_end": {"fits": 0, "over_25mm": 0},
                                     "piece": {"fits": 0, "over_25mm": 0}}
    assert out["dropped_by_check"] == {"not_a_hand": {"estimates": 0, "over_25mm": 0},
                                       "piece": {"estimates": 0, "over_25mm": 0}}


def test_estimates_dropped_by_the_whole_frame_check_are_counted_by_its_rule():
    """``dropped_by_check``: the frames the tracker reports ``lost`` with the reason of the check's
    rule that dropped its estimate (on a region the segmentation rejects, ``NOT_A_HAND`` and the
    segmentation's reason; on a piece, ``LOST_ON_A_PIECE``), and how many of the dropped estimates
    were more than 25 mm off (or had no hand in view); other losses are not counted."""
    from tracker.fit.tracker import LOST_ON_A_PIECE, NOT_A_HAND

    script = {0: ("tracking", 5.0), 1: ("lost", 300.0, f"{NOT_A_HAND}: a convex blob"),  # no hand in view
              2: ("tracking", 5.0), 3: ("lost", 10.0, LOST_ON_A_PIECE), 4: ("lost", 90.0, LOST_ON_A_PIECE),
              5: ("lost", 90.0, "residual 12.0 mm, 4% unexplained points"),
              6: ("tracking", 5.0), 7: ("lost", None), 8: ("lost", 20.0, f"{NOT_A_HAND}: wider than a palm"),
              9: ("init", 90.0, LOST_ON_A_PIECE), 10: ("lost", None), 11: ("lost", None)}
    out, _ = evaluate_sequences(_frames(), lambda: Scripted(script))
    assert out["dropped_by_check"] == {"not_a_hand": {"estimates": 2, "over_25mm": 1},
                                       "piece": {"estimates": 2, "over_25mm": 1}}

    class Deferred(Scripted):
        """A tracker whose check runs in idle(): its drops carry no reason, so none are counted."""
        from types import SimpleNamespace
        config = SimpleNamespace(defer_verify=True)

    out, _ = evaluate_sequences(_frames(), lambda: Deferred(script))
    assert out["dropped_by_check"] is None


def test_fresh_fits_held_back_are_counted_by_their_check():
    """``init_held_back``: the fresh fits the tracker reports ``init`` with the reason of the image
    edge's, the arm's-end or the piece check (``HELD_AT_IMAGE_EDGE``, ``HELD_OFF_ARM_END``,
    ``HELD_ON_A_PIECE``), and how many of them were more than 25 mm off; other ``init`` frames are
    not counted."""
    from tracker.fit.tracker import HELD_AT_IMAGE_EDGE, HELD_OFF_ARM_END, HELD_ON_A_PIECE

    script = {0: ("lost", None), 1: ("lost", None), 2: ("init", 60.0, HELD_AT_IMAGE_EDGE),
              3: ("init", 10.0, HELD_AT_IMAGE_EDGE), 4: ("init", 200.0, HELD_OFF_ARM_END), 5: ("tracking", 5.0),
              6: ("lost", None), 7: ("lost", None), 8: ("init", 300.0, HELD_ON_A_PIECE), 9: ("init", 12.0, HELD_OFF_ARM_END),
              10: ("init", 90.0), 11: ("init", 90.0, "something else")}
    out, _ = evaluate_sequences(_frames(), lambda: Scripted(script))
    assert out["init_held_back"] == {"image_edge": {"fits": 2, "over_25mm": 1}, "arm_end": {"fits": 2, "over_25mm": 1},
                                     "piece": {"fits": 1, "over_25mm": 1}}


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
    """``evaluate_from_truth``: a held-out sequence started at the keypoint fit of its true
    keypoints is tracked from its first frame (no initialisation), near the truth."""
    from tracker.fit.evaluation import evaluate_from_truth
    from tracker.fit.tracker import HandTracker
    from tracker.sim.heldout import HeldoutSource

    made = []

    def make():
        made.append(HandTracker())
        return made[-1]

    src = HeldoutSource(suite="gestures", split="test", sequences=2, frames=24)
    out = evaluate_from_truth(src, make)
    assert len(made) == 4 and out["sequences"] == 2  # per sequence: one started at the truth, one cold
    with_hand = sum(fr.groundtruth.visible for fr in src)
    assert 0 < out["frames"] < with_hand  # the frames after each start (past the entry)
    assert 0 < out["ik_floor_mm"]["mean"] < 8.0 and out["start_fit_mm"]["max"] < 8.0
    # started at the truth: tracked from the first frame on, not initialised, and near it at first
    assert out["sequences_never_lost"] + out["frames_until_first_loss"]["n"] == 2
    assert out["frames_until_first_loss"]["min"] is None or out["frames_until_first_loss"]["min"] >= 1
    assert out["error_by_quarter_mm"][0] < 15.0
    assert 0 < out["cold_start"]["tracking_fraction"] <= 1 and out["cold_start"]["keypoint_error_mm"]["mean"] > 0


class _Scripted:
    """A real tracker whose steps answer from a script: (status, offset of the keypoints from the
    truth in mm along x), one per frame after the start."""

    def __init__(self, script):
        from tracker.fit.tracker import HandTracker

        self.real = HandTracker()
        self.script = list(script)
        self.started = None

    def __getattr__(self, name):
        return getattr(self.real, name)

    def start_at(self, theta, scale=None):
        self.started = (theta, scale)
        self.real.start_at(theta, scale)

    def step(self, fr):
        status, off = self.script.pop(0)
        kp = fr.groundtruth.keypoints_m + [off / 1000, 0, 0] if fr.groundtruth.visible else None
        return HandState(fr.index, fr.t_ns, status, kp, np.zeros(28))


def test_from_the_truth_figures_count_what_happened_after_the_start():
    from tracker.fit.evaluation import evaluate_from_truth
    from tracker.model.hand_model import HandModel

    model = HandModel()
    frames = []
    for seq in range(2):
        for k in range(9):  # 8 frames with the hand; the start is the third (skip 0.25)
            th = np.r_[0.0, 0.0, 0.7, 0.1 * k, 0.0, 0.0, np.zeros(22)]
            gt = GroundTruth(th, model.keypoints(th), visible=k != 5 if seq == 1 else k != 0)
            frames.append(Frame(9 * seq + k, np.zeros((480, 640), np.float32), KINECT_V1, t_ns=k,
                                groundtruth=gt, meta={"sequence": seq}))
    # sequence 0: hand in frames 1-8, start at frame 3; then 5 frames: tracked throughout
    # sequence 1: hand in frames 0-4 and 6-8, start at frame 2; 6 frames after, frame 5 without the
    # hand; the first frame with the hand not tracked is frame 6 (init), after 2 tracked
    scripts = [[("tracking", 5.0), ("tracking", 10.0), ("tracking", 30.0), ("tracking", 10.0), ("tracking", 5.0)],
               [("tracking", 2.0), ("tracking", 2.0), ("lost", 0.0), ("init", 40.0), ("tracking", 4.0), ("tracking", 4.0)]]
    made = []

    cold = [("lost", 0.0)] * 3 + [("init", 50.0), ("tracking", 20.0), ("tracking", 30.0), ("tracking", 20.0),
                                   ("tracking", 20.0), ("tracking", 20.0)]

    def make():  # each sequence: the scripted start at the truth, then a cold start over all its frames
        made.append(_Scripted(scripts[len(made) // 2] if len(made) % 2 == 0 else cold))
        return made[-1]

    out = evaluate_from_truth(frames, make)
    assert out["sequences"] == 2 and out["frames"] == 5 + 5  # the frame without the hand not counted
    assert all(not t.script for t in made)  # every frame after the start stepped, the start not
    assert out["start_fit_mm"]["max"] < 2.0  # the model's own keypoints: fitted (nearly) exactly
    assert out["sequences_never_lost"] == 1
    assert out["frames_until_first_loss"] == {"n": 1, "median": 2.0, "min": 2.0}
    assert out["tracking_fraction"] == round(9 / 10, 4)  # frame 5's "lost" shows no hand: not counted
    assert out["tracking_over_25mm"] == round(1 / 9, 4)  # 30 mm (40 mm is init, not tracking)
    # quarters: each sequence's frames with an estimate split in four, the sequences' means averaged
    assert out["error_by_quarter_mm"][0] == round((7.5 + 2.0) / 2, 2)
    assert out["error_by_quarter_mm"][1] == round((30 + 40) / 2, 2)
    assert out["keypoint_error_mm"]["mean"] == round((5 + 10 + 30 + 10 + 5 + 2 + 2 + 40 + 4 + 4) / 10, 3)
    # the cold starts on the same frames (after each start, with the hand): seq 0 frames 4-8, seq 1
    # frames 3, 4, 6, 7, 8 (its frame 5 shows no hand)
    c = out["cold_start"]
    assert c["keypoint_error_mm"]["mean"] == round((20 + 30 + 20 + 20 + 20 + 50 + 20 + 20 + 20 + 20) / 10, 3)
    assert c["tracking_fraction"] == round(9 / 10, 4) and c["tracking_over_25mm"] == round(1 / 9, 4)


@pytest.mark.parametrize("skip", [1.0, -0.1, "a quarter", True])
def test_from_the_truth_refuses_a_skip_it_cannot_use(skip):
    from tracker.errors import InputError
    from tracker.fit.evaluation import evaluate_from_truth

    with pytest.raises(InputError, match=r"skip must be a share in \[0, 1\)"):
        evaluate_from_truth([], lambda: None, skip=skip)


def test_start_at_refuses_a_pose_or_size_it_cannot_use():
    import pytest

    from tracker.errors import InputError
    from tracker.fit.tracker import HandTracker

    tr = HandTracker()
    for bad, what in ((np.zeros(27), "got shape"), (np.full(28, np.nan), "NaN or inf"), ("pose", "numbers")):
        with pytest.raises(InputError, match=f"theta must be 28 .*{what}"):
            tr.start_at(bad)
    with pytest.raises(InputError, match=r"scale must be a number in the tracker's scale_range \[0.8, 1.25\]"):
        tr.start_at(np.zeros(28), scale=2.0)
    assert tr.theta is None and not tr.tracking and tr.scale == 1.0  # nothing taken from a refused start
    theta = np.r_[0.0, 0.0, 0.7, np.zeros(25)]
    theta[6] = 10.0  # beyond the joint's limit: clipped
    tr.start_at(theta, scale=1.1)
    assert tr.tracking and tr.scale == 1.1 and tr.model.within_limits(tr.theta)
    tr.start_at(theta)  # None: the size as it is
    assert tr.tracking and tr.scale == 1.1


def test_evaluation_runs_a_deferred_trackers_idle_work_after_each_frame():
    """``evaluate`` calls ``idle()`` after each frame, as a pipeline does: a deferred tracker's
    search again runs there (about as often as an inline tracker's, which runs in the step)."""
    from tracker.fit.evaluation import evaluate
    from tracker.fit.tracker import HandTracker, TrackerConfig
    from tracker.sim.source import SyntheticSource

    src = SyntheticSource(frames=45, seed=0, motion="gestures")
    frames = [src.frame(j) for j in range(45)]
    inline, deferred = HandTracker(), HandTracker(config=TrackerConfig(defer_verify=True))
    evaluate(frames, inline)
    evaluate(frames, deferred)
    assert inline.reraces >= 3 and inline.reraces - 1 <= deferred.reraces <= inline.reraces
    # ... and the held-out suites' evaluation (the benchmark's live line)
    made = []

    def make():
        made.append(HandTracker(config=TrackerConfig(defer_verify=True)))
        return made[-1]

    evaluate_sequences(frames, make)
    assert len(made) == 1 and made[0].reraces == deferred.reraces


def test_the_segmentation_is_judged_by_the_renderers_labels():
    """``evaluate_segmentation`` with a scripted segmenter whose every answer is known: label
    image of a hand (100 px), its forearm (200 px) and a head (the rest)."""
    from types import SimpleNamespace

    from tracker.fit.evaluation import evaluate_segmentation
    from tracker.model.hand_model import palm_centre

    H, W = 480, 640
    label = np.full((H, W), 4, np.int16)  # head
    hand = np.zeros((H, W), bool)
    hand[0:10, 0:10] = True
    arm = np.zeros((H, W), bool)
    arm[0:10, 10:30] = True
    head = np.zeros((H, W), bool)
    head[20:40, 0:20] = True
    label[hand], label[arm] = 1, 2
    names = {1: "hand", 2: "arm", 4: "head"}
    palm = palm_centre(KP)
    off = palm + np.array([0.1, 0.0, 0.0])  # 100 mm off the palm
    mixed = np.zeros((H, W), bool)
    mixed[0:10, 0:5] = mixed[20:40, 0:2] = mixed[0:10, 10:12] = True  # hand 50 px, head 40, arm 20: none holds half
    script = [("hand", hand, palm), ("hand", hand | arm, off), ("hand", head, palm),
              ("none", np.zeros((H, W), bool), None), ("hand", hand, palm), ("none", np.zeros((H, W), bool), None),
              ("hand", hand, palm)]
    no_hand = np.full((H, W), 4, np.int16)  # the frames without the hand: a head only
    depth = np.ones((H, W), np.float32)
    depth[0:10, 5:10] = 0.0  # half of the hand has no depth: no segmentation can cover it
    frames = [Frame(i, depth, KINECT_V1, t_ns=i, groundtruth=GroundTruth(None, KP.copy(), visible=i < 4),
                    meta={"label": label if i < 4 or i == 6 else no_hand}) for i in range(7)]
    calls = []

    def segmenter(fr, far=False):
        calls.append(far)
        status, mask, centre = script[fr.index]
        return SimpleNamespace(status=status, mask=mask, palm_center=centre)

    seen = []
    out = evaluate_segmentation(frames, segmenter, names, hand_label=1,
                                on_frame=lambda fr, seg, mm: seen.append((fr.index, round(mm, 6))))
    assert calls == [True] * 7  # as the search for a lost hand calls it
    assert seen == [(0, 0.0), (1, 100.0), (2, 0.0)]  # the frames with the hand given one
    assert out["frames_with_hand"] == 4 and out["hand_given"] == 0.75
    assert out["hand_found"] == 0.5  # the head's region covers none of the hand
    assert out["mostly"]["hand"] == 0.25 and out["mostly"]["arm"] == 0.25 and out["mostly"]["head"] == 0.25
    assert out["mostly"]["mixed"] == 0.0
    # of the frames given a hand; the hand's 50 pixels without depth are not asked for
    assert out["hand_pixels_covered"]["mean"] == round(2 / 3, 3)
    assert out["palm_centre_error_mm"]["median"] == 0.0
    assert out["palm_centre_far_mm"] == 80.0 and out["palm_centre_far"] == round(1 / 3, 4)
    # frame 4 shows a head only and is given a hand: false; frame 6 shows part of the hand
    assert out["no_hand_frames"] == 2 and out["no_hand_frames_given_a_hand"] == 1
    assert out["partial_hand_frames"] == 1 and out["partial_hand_frames_given_a_hand"] == 1

    script[1] = ("hand", mixed, palm)
    out = evaluate_segmentation(frames, segmenter, names, hand_label=1)
    assert out["mostly"]["mixed"] == 0.25 and out["mostly"]["arm"] == 0.0
    assert out["hand_pixels_covered"]["mean"] == round((1 + 1 + 0) / 3, 3)  # its 50 hand pixels are those with depth

    from tracker.errors import InputError
    script[1] = ("hand", np.zeros((H, W), bool), palm)
    with pytest.raises(InputError, match="frame 1: the segmenter's hand"):
        evaluate_segmentation(frames, segmenter, names, hand_label=1)
    script[1] = ("hand", hand, palm)
    frames[2] = Frame(2, depth, KINECT_V1, t_ns=2, groundtruth=frames[2].groundtruth, meta={})
    with pytest.raises(InputError, match="frame 2: no per-pixel labels"):
        evaluate_segmentation(frames, segmenter, names, hand_label=1)
    frames[2] = Frame(2, depth, KINECT_V1, t_ns=2, meta={"label": label})
    with pytest.raises(InputError, match="frame 2: no ground truth"):
        evaluate_segmentation(frames, segmenter, names, hand_label=1)


def test_the_held_out_suites_segmentation_finds_the_hand():
    """The real segmentation on a held-out sequence, judged by the renderer's own labels."""
    from tracker.sim.heldout import segmentation_suites

    out = segmentation_suites("dev", sequences=1, every=6, suites=("motion",))["motion"]
    assert out["frames_with_hand"] > 0 and out["hand_found"] >= 0.9
    assert out["mostly"]["head"] == 0.0 and out["palm_centre_error_mm"]["median"] < 50
    assert out["no_hand_frames_given_a_hand"] == 0
    from tracker.errors import InputError
    for bad in (0, -2, 1.5, True):
        with pytest.raises(InputError, match="every must be"):
            segmentation_suites("dev", sequences=1, every=bad, suites=("motion",))


def test_a_segmentation_preview_shows_the_region_the_keypoints_and_the_palm_centre():
    from types import SimpleNamespace

    from tracker.preview import segmentation_preview, tile

    depth = np.full((480, 640), 1.5, np.float32)
    depth[200:280, 300:380] = 0.7
    fr = Frame(0, depth, KINECT_V1, t_ns=0)
    mask = depth < 1.0
    palm = np.array([0.0, 0.0, 0.7])  # on the optical axis: the image's centre
    img = segmentation_preview(fr, SimpleNamespace(status="hand", mask=mask), KP, palm)
    plain = segmentation_preview(fr, SimpleNamespace(status="none", mask=mask))
    assert img.shape == (480, 640, 3) and img.dtype == np.uint8
    u, v = (int(round(x)) for x in KINECT_V1.project(palm[None])[0])
    assert tuple(img[v, u]) == (255, 0, 255)  # the palm centre's disc
    assert not np.array_equal(img[250, 310], plain[250, 310])  # the region tinted
    assert np.array_equal(img[10, 10], plain[10, 10])  # elsewhere untouched
    grid = tile([img, plain, img], 2)
    assert grid.shape == (960, 1280, 3) and not grid[480:, 640:].any()  # the last row padded black
    assert np.array_equal(grid[:480, 640:], plain)
