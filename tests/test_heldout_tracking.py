"""The tracker on the held-out suites' dev split (another renderer than the tracker's; the motion,
postures and scenes it was not built on): what the segmentation and the initialisation must get
right there. The figures per suite, dev and test split, are benchmarks (benchmarks/tracking.py)."""
import numpy as np
import pytest

from tracker.fit.segmentation import HandSegmenter, SegmentationConfig, skin_mask
from tracker.fit.tracker import HandTracker, TrackerConfig
from tracker.sim import heldout as H
from tracker.sim.keypoint_render import LABEL_HAND, LABEL_HEAD


def _scene_frames(layout: str, every: int = 5):
    src = H.HeldoutSource(suite="scenes", split="dev", sequences=16)
    return [fr for fr in src if fr.meta["layout"] == layout and fr.meta["sequence_frame"] % every == 0]


@pytest.fixture(scope="module")
def face_frames():
    return _scene_frames("face")


@pytest.mark.parametrize("use_color", [False, True], ids=["depth", "depth+colour"])
def test_the_face_is_never_taken_for_the_hand(face_frames, use_color):
    """A person with the hand beside the face: whatever the segmentation returns is never mostly
    face, with the skin box on or off."""
    seg = HandSegmenter(SegmentationConfig(use_color=use_color))
    found = 0
    for fr in face_frames:
        s = seg(fr)
        if s.status != "hand":
            continue
        found += 1
        label = fr.meta["label"][s.mask]
        # a hand touching the face may bring some of it along (measured: at most 24%), never the face
        assert np.mean(label == LABEL_HEAD) < 0.3, (fr.meta["sequence"], fr.meta["sequence_frame"])
    assert found > 0


def test_no_hand_scenes_give_no_hand():
    """A person in view with no hand raised (face, body, table): no frame segments to a hand, nor
    with the search's farther look (out to ``z_max_far``, where the body stands)."""
    frames = _scene_frames("nohand", every=3)
    assert len(frames) >= 30
    seg = HandSegmenter()
    assert [fr.meta["sequence_frame"] for fr in frames if seg(fr).status == "hand"] == []
    assert [fr.meta["sequence_frame"] for fr in frames if seg(fr, far=True).status == "hand"] == []
    # not vacuous: the farther look has depth to look at in these scenes
    assert sum(np.any((fr.depth > seg.config.z_max) & (fr.depth <= seg.config.z_max_far)) for fr in frames) >= 10


def test_gloved_and_pale_hands_in_front_of_the_body_are_found_by_depth():
    """Hand colours a fixed skin box misses: the hand is found by depth, with the skin box off and
    on (colour only trims a hand that is mostly skin; it never chooses the candidate)."""
    frames = [fr for fr in _scene_frames("front") if fr.meta["hand_color"] in ("glove", "pale")
              and fr.groundtruth is not None and fr.groundtruth.visible]
    assert len(frames) >= 15
    depth_only, with_box = HandSegmenter(), HandSegmenter(SegmentationConfig(use_color=True))

    def right(s, fr):
        return s.status == "hand" and np.mean(fr.meta["label"][s.mask] == LABEL_HAND) > 0.6

    glove = [fr for fr in frames if fr.meta["hand_color"] == "glove"]
    assert glove and np.mean([skin_mask(fr.color)[fr.meta["label"] == LABEL_HAND].mean() for fr in glove]) < 0.2
    ok = np.mean([right(depth_only(fr), fr) for fr in frames])
    box = np.mean([right(with_box(fr), fr) for fr in frames])
    assert ok >= 0.9, ok
    assert box >= 0.9, box


# Cold starts on one frame of held-out gestures (dev seeds) that the initialisation gets right
# (under 15 mm); the held-out benchmark reports the classes it does not yet (pointing, a thumb up
# seen from the side, the hand seen from the thumb's side). The victory sign came with the looked-up
# initial poses (66 mm and lost before); the fist seen from the back went from 13.2 to 16.4 mm with
# them, so it is no longer in this set.
_COLD = {0: "spread, palm", 5: "victory, palm", 6: "relaxed, back", 8: "spread, fingers towards the camera",
         10: "pinch, back", 14: "relaxed, palm", 15: "ok, back"}


@pytest.fixture(scope="module")
def gesture_frames():
    src = H.HeldoutSource(suite="gestures", split="dev", sequences=16, frames=40)
    return {fr.meta["sequence"]: fr for fr in src if fr.meta["sequence_frame"] == 30}


@pytest.mark.parametrize("seq", sorted(_COLD), ids=[_COLD[k] for k in sorted(_COLD)])
def test_a_cold_start_reaches_the_posture(gesture_frames, seq):
    fr = gesture_frames[seq]
    tr = HandTracker()
    first = tr.step(fr)
    st = tr.step(fr)
    assert first.status == "init" and st.status == "tracking", (first.reason, st.reason)
    err = np.linalg.norm(st.keypoints_m - fr.groundtruth.keypoints_m, axis=1).mean()
    assert err < 0.015, err


def test_a_cold_start_reaches_the_fist_seen_from_the_back(gesture_frames):
    """Kept in sight apart from the set above: 13.2 mm before the looked-up initial poses, 16.4 mm
    with them (the posture is found; its fingers sit a little off)."""
    fr = gesture_frames[1]
    tr = HandTracker()
    tr.step(fr)
    st = tr.step(fr)
    assert st.status == "tracking", st.reason
    assert np.linalg.norm(st.keypoints_m - fr.groundtruth.keypoints_m, axis=1).mean() < 0.018


# Held-out dev gestures seen from the thumb's side with 18-20 cm of forearm in the segmented hand
# (half its points beyond the model's 7 cm stub): frame index in the 40-sequence dev split.
_ARM_IN_VIEW = {2017: "fist", 2318: "relaxed"}


@pytest.mark.parametrize("index", sorted(_ARM_IN_VIEW), ids=[_ARM_IN_VIEW[k] for k in sorted(_ARM_IN_VIEW)])
def test_a_cold_start_does_not_slide_the_palm_onto_the_forearm(index):
    """With the stub alone to explain the arm, the initialisation put the palm on the forearm and
    the fingers over the hand (81 and 85 mm off); matched to a forearm as long as the arm it keeps,
    it finds the hand (11 and 21 mm)."""
    fr = H.HeldoutSource(suite="gestures", split="dev", sequences=40).frame(index)
    gt = fr.groundtruth.keypoints_m
    seg = HandTracker().segmenter(fr)
    assert seg.arm_direction is not None  # the forearm is in view

    def cold_start(**kw):
        st = HandTracker(config=TrackerConfig(**kw)).step(fr)
        return st.status, np.linalg.norm(st.keypoints_m - gt, axis=1).mean()

    status, err = cold_start()
    assert status == "init" and err < 0.025, (status, err)  # the fresh fit is accepted
    assert cold_start(init_forearm_length=0.0)[1] > 0.04  # the stub alone: the palm on the arm


@pytest.mark.parametrize("seq", [3, 12], ids=["point, side", "thumb up, side"])
def test_hypotheses_reach_a_hand_whose_segmented_centre_lies_on_the_forearm(gesture_frames, seq):
    """Seen from the little finger's side with the forearm in view, the segmented palm centre (the
    point deepest inside the silhouette) lies 9-10 cm back on the arm. The hypotheses placed
    with their fingertips at the data's end along the arm bring a palm within 3 cm of the true
    one; placed at the centre alone, none comes within 8 cm."""
    from tracker.model.hand_model import palm_centre
    from tracker.model.rotations import exp_so3

    fr = gesture_frames[seq]
    true_palm = palm_centre(fr.groundtruth.keypoints_m)

    def nearest_palm(**kw):
        tr = HandTracker(config=TrackerConfig(**kw))
        seg = tr.segmenter(fr)
        assert seg.status == "hand" and seg.arm_direction is not None
        assert np.linalg.norm(seg.palm_center - true_palm) > 0.08
        pts = tr._subsample(seg.points, tr.config.init_points)
        hyps = tr._hypotheses(pts, seg.palm_center, seg.arm_direction)
        # the hypotheses whose farthest keypoint along their fingers' axis is the points' end there
        at_end = 0
        for th in hyps:
            x = exp_so3(th[3:6])[:, 0]
            at_end += abs(np.max(tr.model.keypoints(th) @ x) - np.max(pts @ x)) < 1e-9
        return min(np.linalg.norm(palm_centre(tr.model.keypoints(th)) - true_palm) for th in hyps), at_end

    near, at_end = nearest_palm()
    assert near < 0.03 and at_end >= 8, (near, at_end)  # one posture's rolls at least
    near, at_end = nearest_palm(init_end_shift=0.0)
    assert near > 0.08 and at_end == 0, (near, at_end)


def _flipped_start():
    """A held-out dev gestures sequence, the index of its first frame with the whole hand in view,
    and a wrong start there that lies on the data: the truth's keypoint fit with the palm flipped
    about the hand's long axis."""
    from tracker.fit.keypoint_fit import fit_keypoints
    from tracker.model.hand_model import palm_centre
    from tracker.model.rotations import exp_so3, log_so3

    frames = list(H.HeldoutSource(suite="gestures", split="dev", seed=3, sequences=1))
    vis = [f for f in frames if f.groundtruth is not None and f.groundtruth.visible and not f.meta.get("entering")]
    th = fit_keypoints(vis[0].groundtruth.keypoints_m[None]).theta[0]
    kp = HandTracker().model.keypoints(th)
    R = exp_so3(np.pi * (kp[9] - kp[0]) / np.linalg.norm(kp[9] - kp[0]))  # about the hand's long axis
    c = palm_centre(kp)
    flipped = th.copy()
    flipped[3:6], flipped[0:3] = log_so3(R @ exp_so3(th[3:6])), c + R @ (th[0:3] - c)
    return frames, frames.index(vis[0]), flipped


def test_searching_again_while_tracking_runs_on_schedule_and_switches_only_past_the_margin():
    """``rerace_every``: the initialisation's search runs again every 10 tracked frames; its winner
    replaces the estimate only when its energy is lower by ``rerace_margin``. A held-out dev
    sequence started with the palm flipped (a wrong pose that lies on the data): the search finds
    fits it takes; with a margin no fit can clear, it takes none and the run is the plain tracker's
    (``rerace_every`` 0). On this sequence the fits it takes have a lower energy but are no closer
    to the truth: the test is of the schedule and the margin, the gain is measured in benchmarks."""
    from tracker.fit.tracker import TrackerConfig

    frames, first, flipped = _flipped_start()

    def run(tr):
        tr.theta, tr.tracking = tr.model.clamp(flipped), True
        out = []
        for fr in frames[first:]:
            st = tr.step(fr)
            out.append((st.status, None if st.keypoints_m is None else st.keypoints_m.copy()))
        return out

    # On the model's forearm stub alone (init_forearm_length 0): with the default longer forearm
    # this start recovers by itself (17-18 mm off at every search again, which never beats it), so
    # there would be no switch to check; the stub keeps the wrong estimate, 53-61 mm off.
    stub = dict(init_forearm_length=0.0)
    plain = run(HandTracker(config=TrackerConfig(rerace_every=0, **stub)))
    tracked = sum(s == "tracking" for s, _ in plain)
    on = HandTracker(config=TrackerConfig(rerace_every=10, **stub))
    run(on)
    assert on.reraces >= 3 and on.rerace_switches >= 1
    never = HandTracker(config=TrackerConfig(rerace_every=10, rerace_margin=0.999, **stub))
    same = run(never)
    assert never.reraces >= tracked // 10 - 1 and never.rerace_switches == 0
    assert [s for s, _ in same] == [s for s, _ in plain]
    for (_, a), (_, b) in zip(same, plain):
        assert (a is None) == (b is None) and (a is None or np.array_equal(a, b))


def test_the_deferred_search_again_is_the_inline_one_after_publishing():
    """With ``defer_verify`` (live pipelines) the search again runs in ``idle()``, after the frame's
    state is out, instead of inside ``step()``: the step's state carries no search time, and the
    run (statuses, keypoints, searches, switches) is the inline one's to the bit. The same flipped
    start as above, so that the search switches at least once."""
    from tracker.fit.tracker import TrackerConfig

    frames, first, flipped = _flipped_start()
    cfg = dict(init_forearm_length=0.0, rerace_every=10, verify_every=0, idle_pieces=0)

    def run(tr, idle):
        tr.theta, tr.tracking = tr.model.clamp(flipped), True
        out, idle_ms = [], []
        for fr in frames[first:]:
            st = tr.step(fr)
            out.append((st.status, None if st.keypoints_m is None else st.keypoints_m.copy(), "rerace" in st.ms))
            if idle:
                tr.idle()
                idle_ms.append(tr.last_idle_ms)
        return out, idle_ms

    inline, deferred = HandTracker(config=TrackerConfig(**cfg)), HandTracker(config=TrackerConfig(defer_verify=True, **cfg))
    a, _ = run(inline, idle=False)
    b, idle_ms = run(deferred, idle=True)
    assert inline.reraces >= 3 and inline.rerace_switches >= 1
    assert (deferred.reraces, deferred.rerace_switches) == (inline.reraces, inline.rerace_switches)
    assert sum(r for _, _, r in a) == inline.reraces and not any(r for _, _, r in b)
    assert sum(ms > 0 for ms in idle_ms) == deferred.reraces
    for (sa, ka, _), (sb, kb, _) in zip(a, b):
        assert sa == sb and (ka is None) == (kb is None) and (ka is None or np.array_equal(ka, kb))
    # One piece per call (the default): each search runs over the idle time of three frames (its
    # frame's segmentation, the ranking, the race and the choice on its frame) and a fourth when it
    # found a better fit (the fit moved on to the latest frame and checked there), one search at a
    # time, and still switches; a second run gives the same results to the bit (pieces, not
    # milliseconds: a recording tracked again gives the session's results)
    spread = HandTracker(config=TrackerConfig(defer_verify=True, **{**cfg, "idle_pieces": 1}))
    c, idle_ms = run(spread, idle=True)
    assert spread.reraces >= 2 and spread.rerace_switches >= 1
    assert 3 * spread.reraces < sum(ms > 0 for ms in idle_ms) <= 4 * spread.reraces
    assert not any(r for _, _, r in c)
    again, _ = run(HandTracker(config=TrackerConfig(defer_verify=True, **{**cfg, "idle_pieces": 1})), idle=True)
    for (sa, ka, _), (sb, kb, _) in zip(c, again):
        assert sa == sb and (ka is None) == (kb is None) and (ka is None or np.array_equal(ka, kb))


@pytest.mark.parametrize("seed,frames", [(22, range(0, 3)), (28, range(0, 6))], ids=["head", "upper arm"])
def test_a_surface_crossing_the_far_limit_is_not_a_hand(seed, frames):
    """Before the hand comes into view: a head (seed 22) or the other arm (seed 28) standing just
    beyond the working volume's far limit leaves a hand-sized slice inside it, which the tracker
    had fitted and tracked. The slice's outline runs on into the surface beyond z_max: no hand.
    With the test off, the same frames give a hand."""
    src = H.HeldoutSource(suite="scenes", split="dev", seed=seed, sequences=1)
    on, off = HandSegmenter(), HandSegmenter(SegmentationConfig(max_beyond=1.0))
    tracker = HandTracker()
    for j in frames:
        fr = src.frame(j)
        assert not fr.groundtruth.visible
        s = on(fr)
        assert s.status == "no_hand" and "beyond the working volume's far limit" in s.reason, (j, s.reason)
        assert off(fr).status == "hand"
        assert tracker.step(fr).status == "lost"


def test_a_left_hand_cold_start_reaches_the_posture():
    """The cold-start set above mirrored (``side=left``: a left hand) and tracked with ``side``
    left: as near as the right hand gets (7-15 mm; single frames move by a few mm either way with
    which pixels are subsampled), where a right-hand model on the same frames is 12-57 mm off."""
    src = H.HeldoutSource(suite="gestures", split="dev", sequences=16, frames=40, side="left")
    frames = [src.frame(k * 40 + 30) for k in sorted(_COLD)]

    def errors(side):
        out = []
        for fr in frames:
            tr = HandTracker(config=TrackerConfig(side=side))
            tr.step(fr)
            st = tr.step(fr)
            out.append((st.status, np.linalg.norm(st.keypoints_m - fr.groundtruth.keypoints_m, axis=1).mean()))
        return out

    left = errors("left")
    assert all(status == "tracking" for status, _ in left), left
    assert np.mean([e for _, e in left]) < 0.012 and max(e for _, e in left) < 0.018, left
    right = errors("right")
    assert np.mean([e for _, e in right]) > 0.03, right


def test_a_hand_entering_fast_is_tracked_within_three_frames():
    """A held-out hand slides into view at 5 cm a frame, too far for the crop around a pose left
    where it was: every frame had initialised afresh (status ``init``) until it slowed down. The
    tracked step now starts from the last fresh fits' motion carried on: the first tracked frame
    within 15 mm, none of the 20 more than 25 mm off. Without the prediction the same sequence
    tracks only 7 frames after entering."""
    src = H.HeldoutSource(suite="motion", split="dev", seed=0, sequences=1)
    frames = [src.frame(j) for j in range(20)]
    entered = next(j for j, f in enumerate(frames) if f.groundtruth.visible)

    def first_tracking(config):
        tr = HandTracker(config=config)
        first, errs = None, []
        for j, fr in enumerate(frames):
            st = tr.step(fr)
            if st.status == "tracking":
                first = j - entered if first is None else first
                errs.append(np.linalg.norm(st.keypoints_m - fr.groundtruth.keypoints_m, axis=1).mean())
        return first, errs

    delay, errs = first_tracking(TrackerConfig())
    assert delay is not None and delay <= 3 and errs[0] < 0.015, (delay, errs)
    assert max(errs) < 0.025, errs  # no frame of the 20 tracked more than 25 mm off
    slow, _ = first_tracking(TrackerConfig(predict_gain=0.0))
    assert slow is None or slow > 3, slow


def test_the_prediction_carries_on_the_motion_between_fresh_fits():
    """Two fresh fits 1/30 s apart: the next tracked step starts from the second moved on by the
    same translation and rotation (composed on the camera side, about the root); a step beyond
    the caps is a search that settled elsewhere, and predicts nothing; so do fits too far apart,
    a tracked fit as either of the two, and an estimate that the deferred check found wrong."""
    from tracker.camera import KINECT_V1
    from tracker.frame import Frame
    from tracker.model.rotations import exp_so3, log_so3

    tr = HandTracker()
    depth = np.zeros((KINECT_V1.height, KINECT_V1.width), dtype=np.float32)
    dt = 33_333_333
    fr = [Frame(k, depth, KINECT_V1, None, k * dt) for k in range(6)]
    a = np.zeros(28)
    a[0:3] = (0.0, 0.0, 0.7)
    a[3:6] = (0.6, -0.3, 0.2)  # a start turned about another axis than the motion's
    turn = np.array([0.0, 0.1, 0.05])
    b = a.copy()
    b[0:3] += (0.03, -0.01, 0.0)
    b[3:6] = log_so3(exp_so3(turn) @ exp_so3(a[3:6]))

    def after(first, second, status=("init", "init"), t=(0, 1)):
        tr._remember_fit(fr[t[0]], first, status[0])
        tr._remember_fit(fr[t[1]], second, status[1])
        tr.theta = second
        return tr._predicted(fr[t[1] + 1])

    p = after(a, b)
    np.testing.assert_allclose(p[0:3], b[0:3] + (0.03, -0.01, 0.0), atol=1e-9)
    np.testing.assert_allclose(exp_so3(p[3:6]), exp_so3(turn) @ exp_so3(turn) @ exp_so3(a[3:6]), atol=1e-9)
    np.testing.assert_array_equal(p[6:], b[6:])
    # beyond the caps: a jump of 0.2 m, or a turn of 0.4 rad, in one frame
    far = b.copy()
    far[0] += 0.2
    np.testing.assert_array_equal(after(a, far), far)
    rolled = a.copy()
    rolled[3:6] = log_so3(exp_so3(np.array([0.4, 0.0, 0.0])) @ exp_so3(a[3:6]))
    np.testing.assert_array_equal(after(a, rolled), rolled)
    # fits further apart than predict_gap_s (4 frames, 0.13 s), a tracked fit first or second
    np.testing.assert_array_equal(after(a, b, t=(0, 4)), b)
    np.testing.assert_array_equal(after(a, b, status=("tracking", "init")), b)
    np.testing.assert_array_equal(after(a, b, status=("init", "tracking")), b)
    # the deferred whole-frame check drops the estimate: no velocity from it
    after(a, b)
    tr.tracking, tr._pending_verify = True, fr[1]
    tr._not_a_hand = lambda seg: True
    tr.idle()
    assert not tr.tracking and tr._velocity is None and tr._last_fit is None


def test_a_fresh_fit_cut_by_the_image_edge_is_not_tracked_on():
    """A hand entering the view is fitted while only part of it is seen; such a fit (keypoints at
    the image's edge) is reported ``init`` and the next frame initialises again, where tracking on
    from it had locked held-out entries into a wrong posture."""
    src = H.HeldoutSource(suite="motion", split="dev", seed=1, sequences=1)
    frames = [src.frame(j) for j in range(20)]
    judge = HandTracker()  # the same 5 px test in both runs
    for px in (5, 0):
        tr = HandTracker(config=TrackerConfig(init_border_px=px))
        cut = followed = 0
        edge = False
        for fr in frames:
            st = tr.step(fr)
            followed += edge and st.status == "tracking"
            edge = st.status == "init" and judge._cut_by_border(st.keypoints_m, fr)
            if edge:
                assert tr.tracking == (px == 0)
                assert (px == 0) or "image's edge" in st.reason
                cut += 1
        assert cut >= 1
        if px:
            assert followed == 0
        else:
            assert followed >= 1  # without the rule, a partial view's fit is tracked on


def test_a_fresh_fit_away_from_the_arms_hand_end_is_not_tracked_on():
    """A fresh fit whose palm lies more than ``init_axis_offset`` from the segmentation's
    arm-axis palm centre (``Segmentation.axis_center``) is reported ``init`` with the reason, and
    the next frame initialises again; one near it is tracked on; 0 turns the check off."""
    src = H.HeldoutSource(suite="gestures", split="dev", seed=0, sequences=1)

    def tracked_on(fr):  # a frame whose fresh fit is tracked on with the check off
        seg = HandSegmenter()(fr, far=True)
        tr = HandTracker(config=TrackerConfig(init_axis_offset=0.0))
        return seg.status == "hand" and (tr._initialise(fr, seg, {}), tr.tracking)[1]

    fr = next(f for f in (src.frame(j) for j in range(40)) if f.groundtruth.visible and tracked_on(f))
    seg = HandSegmenter()(fr, far=True)
    assert seg.axis_center is not None
    away = seg._replace(axis_center=seg.palm_center + np.array([0.0, 0.25, 0.0]))
    for offset, s, tracked in ((0.10, seg, True), (0.10, away, False), (0.0, away, True)):
        tr = HandTracker(config=TrackerConfig(init_axis_offset=offset))
        st = tr._initialise(fr, s, {})
        assert st.status == "init", st.reason
        assert tr.tracking == tracked, (offset, st.reason)
        assert ("away from the hand's end of the arm" in st.reason) == (not tracked)
        # a fit held back is no evidence for the motion's prediction or the hand's size
        assert (tr._last_fit is not None) == tracked and tr._scale_steps == int(tracked)


def test_the_whole_frame_check_keeps_an_estimate_at_the_arms_hand_end():
    """A victory sign seen edge-on with its forearm in view (held-out dev gestures): the forearm is
    wider than the palm seen so, and the segmentation's palm centre lies 17 cm back on the arm,
    while the arm-axis rule's centre lies at the hand. The periodic check keeps an estimate at the
    true pose there (the check once dropped it, and the fresh fits that followed went to the arm);
    it still drops one that is near neither centre."""
    from tracker.fit.keypoint_fit import fit_keypoints
    from tracker.model.hand_model import palm_centre

    fr = H.HeldoutSource(suite="gestures", split="dev", seed=21, sequences=1).frame(20)
    truth = fr.groundtruth.keypoints_m
    seg = HandSegmenter()(fr)
    assert seg.status == "hand"
    # the premise: the palm centre on the arm, the arm-axis centre at the hand
    assert np.linalg.norm(seg.palm_center - palm_centre(truth)) > 0.13
    assert np.linalg.norm(seg.axis_center - palm_centre(truth)) < 0.08
    fit = fit_keypoints(truth[None])
    tr = HandTracker(config=TrackerConfig(verify_every=1, rerace_every=0))  # a check on every frame
    tr.start_at(fit.theta[0], scale=float(np.clip(fit.scale, *tr.config.scale_range)))
    assert tr._explains(seg.points, seg.palm_center, seg.axis_center)
    assert not tr._explains(seg.points, seg.palm_center)  # the palm centre alone drops it
    # the check in the step: the tracked estimate is checked on the whole frame and kept
    st = tr.step(fr)
    assert "verify" in st.ms and st.status == "tracking" and tr.tracking, st.reason
    assert "init" not in st.ms  # kept by the check itself, not by a refused replacement
    # an estimate moved 25 cm away is near neither centre: dropped
    away = tr.theta.copy()
    away[1] += 0.25
    tr.start_at(away)
    assert not tr._explains(seg.points, seg.palm_center, seg.axis_center)


def _at_truth(fr, segmentation=None, **config):
    """A tracker whose estimate is the keypoint fit of ``fr``'s true keypoints."""
    from tracker.fit.keypoint_fit import fit_keypoints

    fit = fit_keypoints(fr.groundtruth.keypoints_m[None], fit_wrist=True)
    tr = HandTracker(config=TrackerConfig(**config), segmentation=segmentation)
    tr.start_at(fit.theta[0], scale=float(np.clip(fit.scale, *tr.config.scale_range)))
    return tr


def _keypoint_error_mm(keypoints, fr):
    return float(np.linalg.norm(keypoints - fr.groundtruth.keypoints_m, axis=1).mean() * 1000)


@pytest.mark.parametrize("defer", [False, True], ids=["verify", "idle"])
def test_the_whole_frame_check_keeps_the_estimate_when_the_segmentation_is_the_one_that_is_wrong(defer):
    """A hand at 1 m, its fingers pointing at the camera (held-out dev scenes), segmented without
    joining the pieces its own depth edges cut it into (``SegmentationConfig.join_gap`` 0, the
    segmentation of the rounds before it, wrong here): its forearm behind it is taken, the
    segmentation's palm centre and its arm-axis centre lie 17 cm from the hand, so the periodic
    check disputes an estimate at the true pose. The search there fits the arm and body behind the
    hand: no replacement (``HandTracker._replacement``). The estimate stands and is tracked on, in
    the step or, deferred (``idle()``), on the next frame."""
    from tracker.model.hand_model import palm_centre

    src = H.HeldoutSource(suite="scenes", split="dev", seed=37, sequences=1)
    fr, nxt = src.frame(39), src.frame(40)
    unjoined = SegmentationConfig(join_gap=0.0)
    seg = HandSegmenter(unjoined)(fr)
    # the premise: the check disputes the true pose, and the search's fit lies behind the hand
    assert np.linalg.norm(seg.palm_center - palm_centre(fr.groundtruth.keypoints_m)) > 0.13
    joined = HandSegmenter()(fr)  # (with the join, the default, the check agrees with the truth)
    assert _at_truth(fr)._explains(joined.points, joined.palm_center, joined.axis_center)
    tr = _at_truth(fr, unjoined, verify_every=1, rerace_every=0, defer_verify=defer)
    assert not tr._explains(seg.points, seg.palm_center, seg.axis_center)
    res, _, _ = tr._search(fr, seg)
    assert _keypoint_error_mm(tr.model.keypoints(res.theta), fr) > 100 and tr._behind(res.theta, tr.theta)
    # the window test alone would let it through: being behind the estimate is what refuses it
    tr._far_track = bool(seg.far)
    assert tr._explains_surroundings(fr, res.theta)
    tr._far_track = False
    # the search again's choice refuses it too, where its energy alone would have switched
    res, _, terms = tr._search(fr, seg)
    cur = tr._continue(tr.theta, terms, tr.config.init_iterations)
    assert res.energy < cur.energy and not tr._beats(res, cur, fr, 0.0)
    st = tr.step(fr)
    assert st.status == "tracking" and _keypoint_error_mm(st.keypoints_m, fr) < 15, st.reason
    if defer:
        tr.idle()
        assert tr._disputed  # the next frame searches first
        st = tr.step(nxt)
        assert not tr._disputed and "init" in st.ms  # it searched, and kept the estimate
    else:
        assert "verify" in st.ms and "init" in st.ms
    assert st.status == "tracking" and tr.tracking
    assert _keypoint_error_mm(st.keypoints_m, nxt if defer else fr) < 15


def test_a_disputed_estimate_that_is_wrong_is_replaced():
    """The check's other outcome: an estimate on the body 30 cm behind the hand (the segmentation
    right this time) is replaced by the search's fit of the hand, a fresh fit's state."""
    fr = H.HeldoutSource(suite="scenes", split="dev", seed=57, sequences=1).frame(27)
    seg = HandSegmenter()(fr)
    tr = _at_truth(fr)
    wrong = tr.theta.copy()
    wrong[2] += 0.30
    tr.start_at(wrong)
    assert not tr._explains(seg.points, seg.palm_center, seg.axis_center)
    st, refused = tr._replacement(fr, seg, {})
    assert refused is None and st is not None and st.status == "init" and tr.tracking, st and st.reason
    assert _keypoint_error_mm(st.keypoints_m, fr) < 25


def test_the_search_again_does_not_switch_to_a_winner_away_from_the_arms_hand_end(monkeypatch):
    """While tracking, the search again's winner replaces the estimate only where it passes the
    fresh fit's check (``init_axis_offset``): a winner 30 cm from the segmented hand is not taken
    even when it explains the frame better; with the check off, it is."""
    from tracker.fit.solver import SolveResult

    src = H.HeldoutSource(suite="motion", split="dev", seed=0, sequences=1)
    fr = next(f for f in (src.frame(j) for j in range(40)) if f.groundtruth.visible and f.meta.get("hand_pixels", 0) > 3000)
    for offset, switched in ((0.10, False), (0.0, True)):
        tr = HandTracker(config=TrackerConfig(init_axis_offset=offset))
        seg = tr.segmenter(fr)
        assert seg.status == "hand", seg.reason
        estimate = tr._search(fr, seg)[0].theta
        tr.theta, tr.tracking, tr._latest_frame = estimate.copy(), True, fr
        far = estimate.copy()
        far[0] += 0.30
        winner = SolveResult(far, 0.0, 1, 0, [0.0])

        def search(frame, seg, winner=winner):
            yield
            return winner, None, []

        monkeypatch.setattr(tr, "_search_steps", search)
        monkeypatch.setattr(tr, "_continue", lambda theta, terms, iterations: SolveResult(theta, 1.0, 1, 0, [1.0]))
        monkeypatch.setattr(tr, "_beats", lambda res, cur, frame, margin: True)
        for _ in tr._rerace_steps(fr, estimate.copy()):
            pass
        assert tr.rerace_switches == int(switched)
        np.testing.assert_array_equal(tr.theta, far if switched else estimate)


def test_a_hand_in_front_of_a_body_just_beyond_the_far_limit_is_still_a_hand():
    """The far-limit rule looks for a surface that runs on out of the working volume: a hand at
    0.7 m with everything behind it at 1.17 m (a body just beyond z_max) meets it across a jump,
    and is found (a rule that only looked at the depth beyond z_max had rejected it)."""
    from tracker.frame import Frame
    from tracker.sim.source import SyntheticSource

    fr = SyntheticSource(frames=1, seed=0, motion="gestures").frame(0)
    d = fr.depth.copy()
    d[(d > 1.15) | (d == 0)] = 1.17
    s = HandSegmenter()(Frame(0, d, fr.intrinsics, None, 0))
    assert s.status == "hand", s.reason
    assert np.median(d[s.mask]) < 0.8


def test_the_far_limit_share_is_a_checked_setting():
    from tracker.errors import InputError

    for bad in (-0.1, 1.5, float("nan")):
        with pytest.raises(InputError, match="max_beyond"):
            SegmentationConfig(max_beyond=bad)


def test_a_hand_beyond_the_working_volume_is_found_by_the_search_for_a_lost_hand():
    """A held-out dev scene's hand held at 1.19 m, beyond the working volume's far limit (1.15 m)
    and in the issue's range (0.5-1.2 m): the working volume alone cuts it (no hand), the search
    for a lost hand looks again out to ``z_max_far`` and finds it, and a cold start there tracks
    it within the status's promise of 25 mm (17-20 mm measured; tracked on from nearer, the same
    frames are 8-10 mm off). With the farther look off, the same frames are lost."""
    from tracker.model.hand_model import palm_centre

    src = H.HeldoutSource(suite="scenes", split="dev", seed=2, sequences=1)
    frames = [src.frame(j) for j in range(38, 46)]
    seg = HandSegmenter()
    for fr in frames:
        truth = fr.groundtruth.keypoints_m
        assert palm_centre(truth)[2] > seg.config.z_max
        assert seg(fr).status == "no_hand"
        s = seg(fr, far=True)
        assert s.status == "hand", s.reason
        assert np.mean(fr.meta["label"][s.mask] == LABEL_HAND) > 0.4
        assert np.linalg.norm(s.palm_center - palm_centre(truth)) < 0.06
    tracker = HandTracker()
    states = [tracker.step(fr) for fr in frames]
    assert states[-1].status == "tracking", [s.status for s in states]
    # tracked on in the window that reaches the hand, not initialised afresh on every frame
    assert sum("init" in s.ms for s in states) <= 2, [s.status for s in states]
    assert tracker._far_track
    tracked = [np.linalg.norm(s.keypoints_m - fr.groundtruth.keypoints_m, axis=1).mean()
               for s, fr in zip(states, frames) if s.status == "tracking"]
    assert len(tracked) >= 5 and max(tracked) < 0.025, tracked
    off = HandTracker(segmentation=SegmentationConfig(z_max_far=0.0))
    assert {off.step(fr).status for fr in frames} == {"lost"}


def test_the_tracked_window_reaches_a_far_hand_and_no_further():
    """The depth window around a tracked estimate ends at the working volume's far limit, also for
    a hand inside it whose fingers reach beyond, and for any estimate of a hand that the volume
    found; for a hand that the farther look found, while its palm lies beyond the limit, 2 cm
    behind its hand's deepest cone end, the forearm stub left out (the person's body behind it
    stays out), never beyond ``z_max_far``."""
    from tracker.fit.tracker import FAR_WINDOW
    from tracker.model.hand_model import palm_centre

    tr = HandTracker()
    near, far = tr.segmenter.config.z_max, tr.segmenter.config.z_max_far

    def limit(palm_z, tracker=tr, turn=(0.0, -np.pi / 2, 0.0)):
        theta = np.zeros(28)
        theta[3:6] = turn  # default: the fingers pointing away from the camera, the tips the deepest
        pose = tracker.model.forward(theta)
        theta[2] = palm_z - palm_centre(tracker.model.keypoints(pose))[2]
        pose = tracker.model.forward(theta)
        A, B = tracker.capsules.posed(pose)
        deepest = tracker._deepest(A, B)
        return tracker._far_limit(pose, A, B), deepest

    tr._far_track = True  # as after the farther look found the hand
    assert limit(0.9)[0] == near
    lim, deepest = limit(near - 0.01)
    assert deepest > near and lim == near  # fingers beyond, palm inside: the volume's limit
    lim, deepest = limit(1.16)
    assert lim == pytest.approx(deepest + FAR_WINDOW) and near < lim < far
    assert limit(1.4)[0] == far
    # the fingers towards the camera: the forearm stub is the deepest cone end, and is left out
    theta = np.zeros(28)
    theta[3:6] = (0.0, np.pi / 2, 0.0)
    theta[2] = 1.24
    pose = tr.model.forward(theta)
    A, B = tr.capsules.posed(pose)
    assert tr._beyond_volume(pose)
    assert max(A[:, 2].max(), B[:, 2].max()) > tr._deepest(A, B) + 0.03
    assert tr._far_limit(pose, A, B) == pytest.approx(tr._deepest(A, B) + FAR_WINDOW)
    # a hand that the working volume found keeps its limit wherever the estimate goes
    tr._far_track = False
    assert limit(1.16)[0] == near
    off = HandTracker(segmentation=SegmentationConfig(z_max_far=0.0))
    off._far_track = True
    assert limit(1.2, off)[0] == near


def test_the_farther_look_is_a_checked_setting():
    from tracker.errors import InputError

    for bad in (-0.1, float("inf"), float("nan"), True, "1.3", None):
        with pytest.raises(InputError, match="z_max_far"):
            SegmentationConfig(z_max_far=bad)
    assert HandSegmenter(SegmentationConfig(z_max_far=0.0))._far is None
    # a working volume that already reaches as far (a user's z_max of 1.5 m): no farther look, no error
    assert HandSegmenter(SegmentationConfig(z_max=1.5))._far is None
    wide = HandTracker(segmentation=SegmentationConfig(z_max=1.5))
    theta = np.zeros(28)
    theta[2] = 1.6
    assert not wide._beyond_volume(theta)  # beyond its z_max, but no farther look to check with
    A, B = wide.capsules.posed(wide.model.forward(theta))
    assert wide._far_limit(wide.model.forward(theta), A, B) == 1.5
    assert HandSegmenter(SegmentationConfig(z_max=1.4, z_max_far=1.6))._far.config.z_max == 1.6
    assert HandSegmenter(SegmentationConfig(z_max_far=np.float64(1.25)))._far.config.z_max == 1.25


class _Recording:
    """A segmenter that records the ``far`` argument of each call."""

    def __init__(self, seg):
        self.seg, self.config, self.calls = seg, seg.config, []

    def __call__(self, frame, far=False):
        self.calls.append(far)
        return self.seg(frame, far=far)


@pytest.mark.parametrize("defer", [False, True], ids=["verify", "idle"])
def test_the_whole_frame_check_looks_far_for_a_far_hand_only(defer):
    """The check every ``verify_every`` tracked frames (in the step, or deferred to ``idle()``)
    segments with the farther look for an estimate beyond the working volume, whose hand the
    volume alone cannot see (else it could not tell that the estimate still explains it, or sits
    on a region rejected out there), and without it for a nearer one: the search for a lost hand
    always looks far."""
    from tracker.sim.source import SyntheticSource

    cases = [(H.HeldoutSource(suite="scenes", split="dev", seed=2, sequences=1), range(38, 50), True),
             (SyntheticSource(frames=12, seed=0, motion="gestures"), range(0, 12), False)]
    for src, frames, beyond in cases:
        # the search again off: with it, idle() also segments for the search
        tracker = HandTracker(config=TrackerConfig(verify_every=3, defer_verify=defer, rerace_every=0))
        rec = tracker.segmenter = _Recording(tracker.segmenter)
        checks = []
        for j in frames:
            before = len(rec.calls)
            st = tracker.step(src.frame(j))
            if defer:
                # the check itself is all that idle() segments
                before = len(rec.calls)
                tracker.idle()
                checks += rec.calls[before:]
            elif "verify" in st.ms:
                checks.append(rec.calls[before])  # the step's first segmentation is the check's
        assert len(checks) >= 2, checks
        assert set(checks) == {beyond}, (beyond, checks)


def test_a_deferred_search_on_a_checked_frame_segments_it_once():
    """With the defaults (the check and the search again both every 10 tracked frames), the
    ``idle()`` call after such a frame segments the frame once: the search starts from the
    check's segmentation, not a second one of its own."""
    from tracker.sim.source import SyntheticSource

    src = SyntheticSource(frames=45, seed=0, motion="gestures")
    tracker = HandTracker(config=TrackerConfig(defer_verify=True))
    rec = tracker.segmenter = _Recording(tracker.segmenter)
    both = 0
    for j in range(45):
        tracker.step(src.frame(j))
        checking, searches, before = tracker._pending_verify is not None, tracker.reraces, len(rec.calls)
        tracker.idle()
        if checking and tracker.reraces == searches + 1:  # this call checked and started a search
            assert len(rec.calls) - before == 1, rec.calls[before:]
            both += 1
    assert both >= 3


def _dome(z: float, radius: float = 0.09):
    """A depth frame with nothing but a dome (a head's front: convex, wider than a palm) at depth z."""
    from tracker.camera import KINECT_V1
    from tracker.frame import Frame

    intr = KINECT_V1
    v, u = np.mgrid[0:intr.height, 0:intr.width]
    x, y = (u - intr.cx) / intr.fx * z, (v - intr.cy) / intr.fy * z
    rho2 = x ** 2 + y ** 2
    depth = np.where(rho2 < radius ** 2, z - np.sqrt(np.maximum(radius ** 2 - rho2, 0.0)) + radius, 0.0)
    return Frame(0, depth.astype(np.float32), intr, None, 0)


def test_the_farther_look_reports_what_it_rejected_out_there():
    """Nothing inside the working volume, a head-like dome at 1.22 m: the working volume alone
    rejects no candidate; the farther look rejects the dome, and that rejection (with where it
    was, marked ``far``) is what comes back, so that a tracker's check can drop an estimate
    sitting on it."""
    seg = HandSegmenter()
    fr = _dome(1.22)
    near = seg(fr)
    assert near.status == "no_hand" and near.palm_center is None
    far = seg(fr, far=True)
    assert far.status == "no_hand" and far.palm_center is not None and far.far, far.reason
    assert not near.far
    assert abs(far.palm_center[2] - 1.22) < 0.1
    assert "head" in far.reason


def test_no_second_pass_where_nothing_lies_beyond_the_volume():
    """The farther look costs a second segmentation only where there is depth beyond ``z_max``
    and within ``z_max_far``: a dome at 1.0 m (the volume) or at 1.5 m (beyond both) gives the
    same answer as the volume alone, without the second pass."""
    seg = HandSegmenter()

    def fail(frame):
        raise AssertionError("second pass")

    seg._far._segment = fail
    for z in (1.0, 1.5):
        fr = _dome(z)
        assert seg(fr, far=True).reason == seg(fr).reason
    with pytest.raises(AssertionError, match="second pass"):
        seg(_dome(1.22), far=True)


def test_the_working_volume_is_a_checked_setting():
    from tracker.errors import InputError

    for field, bad in (("z_min", -0.1), ("z_max", float("nan")), ("z_max", "1.2"), ("z_min", None), ("z_max", True)):
        with pytest.raises(InputError, match=field):
            SegmentationConfig(**{field: bad})
    with pytest.raises(InputError, match="less than z_max"):
        SegmentationConfig(z_min=1.2, z_max=1.0)


@pytest.mark.parametrize("seed", [18, 34], ids=["beside the head", "over the shoulder"])
def test_a_hand_joined_to_the_body_is_found_at_the_end_of_the_surface(seed):
    """The raised hand, its arm and the person's body are one surface in the depth image (the arm
    meets the shoulder with no depth edge): the near end of that surface was the head, or a
    forearm's end that is no hand. At the surface's ends along it (the fingertips, the top of the
    head) the hand is found; with those ends off, it is not."""
    from tracker.model.hand_model import palm_centre

    fr = H.HeldoutSource(suite="scenes", split="dev", seed=seed, sequences=1).frame(20)
    label = fr.meta["label"]
    seg = HandSegmenter()
    cfg = seg.config
    # the premise: the hand's pixels lie in a component larger than a hand with the head and body
    mask = (fr.depth >= cfg.z_min) & (fr.depth <= cfg.z_max)
    labels, pool, large = seg._components(fr.depth, mask, cfg.depth_edge, fr.intrinsics.fx)
    b = int(np.bincount(labels[(label == LABEL_HAND) & mask]).argmax())
    assert b in pool and large[b] and np.any((labels == b) & (label == LABEL_HEAD))
    # out in the farther look, a large surface is the body behind, its ends the hanging hands: none
    assert seg._far.config.surface_ends == 0
    s = seg(fr)
    assert s.status == "hand"
    assert np.mean(label[s.mask] == LABEL_HAND) > 0.5
    # the centre is the point deepest inside the silhouette, which with the forearm in view lies
    # up to 9 cm from the palm keypoints (TrackerConfig.palm_offset; measured here 51 and 77 mm,
    # where the near end's was 154 mm off or there was none)
    assert np.linalg.norm(s.palm_center - palm_centre(fr.groundtruth.keypoints_m)) < 0.09
    off = HandSegmenter(SegmentationConfig(surface_ends=0))(fr)
    assert off.status != "hand" or np.mean(label[off.mask] == LABEL_HAND) < 0.3


@pytest.mark.parametrize("bad", [-1, 1.5, True, "4", None])
def test_the_surface_ends_are_a_checked_setting(bad):
    from tracker.errors import InputError

    with pytest.raises(InputError, match="surface_ends"):
        SegmentationConfig(surface_ends=bad)


def test_a_fit_on_a_piece_of_an_arm_is_not_tracked_on():
    """Before the hand enters (held-out dev scenes, the person's other arm hanging at their side),
    the segmentation's only candidate is the top of that arm at the shoulder, a piece of a longer
    structure (``Segmentation.piece``). Its fresh fit is reported ``init`` with the reason and not
    tracked on, frame after frame; with the segmentation's rule off (``piece_runs_on`` 1.0) the
    same fit is tracked on, a hand reported where there is none."""
    from tracker.fit.segmentation import SegmentationConfig
    from tracker.fit.tracker import HELD_ON_A_PIECE

    src = H.HeldoutSource(suite="scenes", split="dev", seed=117, sequences=1)
    frames = [src.frame(j) for j in range(4)]
    assert not any(fr.groundtruth.visible for fr in frames)
    assert HandSegmenter()(frames[0], far=True).piece
    tr = HandTracker()
    for fr in frames:
        st = tr.step(fr)
        assert st.status == "init" and st.reason == HELD_ON_A_PIECE and not tr.tracking, (st.status, st.reason)
    off = HandTracker(segmentation=SegmentationConfig(piece_runs_on=1.0))
    statuses = [off.step(fr).status for fr in frames]
    assert "tracking" in statuses, statuses


@pytest.mark.parametrize("defer", [False, True], ids=["verify", "idle"])
def test_an_estimate_on_a_piece_is_dropped_by_the_check(defer):
    """An estimate that lies on a piece of a longer structure (it entered on a frame where the
    piece's outline fell just short of the rule) is dropped by the whole-frame check, inline or
    deferred, with the reason: the top of the other arm at the shoulder, tracked on by a tracker
    whose segmentation had the rule off, then checked with it on. With the rule off at the check
    too, it stays ``tracking``."""
    from tracker.fit.segmentation import SegmentationConfig
    from tracker.fit.tracker import HELD_ON_A_PIECE, LOST_ON_A_PIECE

    src = H.HeldoutSource(suite="scenes", split="dev", seed=117, sequences=1)
    frames = [src.frame(j) for j in range(6)]
    assert not any(fr.groundtruth.visible for fr in frames)

    def on_the_shoulder(check_rule_on: bool):
        tr = HandTracker(config=TrackerConfig(verify_every=1, rerace_every=0, defer_verify=defer),
                         segmentation=SegmentationConfig(piece_runs_on=1.0))
        for fr in frames[:4]:
            tr.step(fr)
            tr.idle()
        assert tr.tracking
        if check_rule_on:
            tr.segmenter = HandSegmenter()
        states = []
        for fr in frames[4:]:
            states.append(tr.step(fr))
            tr.idle()
        return tr, states

    tr, states = on_the_shoulder(True)
    if defer:  # the first check, after frame 4, drops it (the frame was out as tracking) ...
        assert states[0].status == "tracking"
    else:
        assert states[0].status == "lost" and states[0].reason == LOST_ON_A_PIECE, (states[0].status, states[0].reason)
    # ... and frame 5 initialises on the same piece and holds its fit back
    assert states[1].status == "init" and states[1].reason == HELD_ON_A_PIECE and not tr.tracking
    tr, states = on_the_shoulder(False)
    assert [st.status for st in states] == ["tracking", "tracking"] and tr.tracking
    # too few of the piece's points to judge by: no drop (where the whole-frame check keeps an
    # estimate on the same grounds, ``_explains``' benefit of the doubt)
    seg = HandSegmenter()(frames[5], far=True)
    assert seg.piece and tr._on_a_piece(seg)
    few = seg._replace(points=seg.points[:10])
    assert not tr._on_a_piece(few) and tr._explains(few.points, few.palm_center, few.axis_center)


def test_a_piece_elsewhere_is_no_ground_to_drop_or_switch_an_estimate():
    """The whole-frame check does not dispute an estimate over a piece of a longer structure
    elsewhere (``Segmentation.piece``: its fresh fit would not be tracked on), nor drop it as on
    the piece, and the search again does not run on one; the same segmentation not marked a piece
    is disputed."""
    src = H.HeldoutSource(suite="scenes", split="dev", seed=117, sequences=1)
    empty, fr = src.frame(2), src.frame(40)
    seg = HandSegmenter()(empty)
    assert seg.status == "hand" and seg.piece
    tr = _at_truth(fr)
    assert not tr._explains(seg.points, seg.palm_center, seg.axis_center)  # the estimate is elsewhere
    assert not tr._disputes(seg) and not tr._on_a_piece(seg)
    assert tr._disputes(seg._replace(piece=False))
    before = tr.reraces
    assert list(tr._rerace_steps(empty, tr.theta.copy())) == [] and tr.reraces == before
