import numpy as np
import pytest
from scipy import ndimage

from tracker.camera import Intrinsics, KINECT_V1
from tracker.frame import Frame
from tracker.sim.source import SyntheticSource
from tracker.sources.frames_dir import FramesDirSource
from tracker.paths import REPO_ROOT
from tracker.pointcloud import depth_to_points, depth_to_points_open3d, register_color_to_depth
from tracker.fit.segmentation import HandSegmenter, skin_mask
from tracker.sim.render import LABEL_HAND, SyntheticKinect
from tracker.model.hand_model import HandModel
from tracker.sim.motion import make_motion

from .conftest import shared_or_skip


def test_synthetic_segmentation_finds_the_hand():
    src = SyntheticSource(frames=60, seed=3, motion="gestures")
    seg = HandSegmenter()
    for i in range(0, 60, 6):
        fr = src.frame(i)
        r = src.renderer.render(fr.groundtruth.theta, np.random.default_rng([3, i]))
        s = seg(fr)
        assert s.status == "hand"
        hand = (r.label == LABEL_HAND) & (fr.depth > 0)
        # most of the segmented pixels are hand (the rest: wrist and forearm start), most of the hand is found
        precision = (s.mask & hand).sum() / s.mask.sum()
        recall = (s.mask & hand).sum() / hand.sum()
        assert precision > 0.7 and recall > 0.85, (i, precision, recall)
        # the palm centre (the initialisation's anchor) is a point of the hand's own surface
        u, v = np.rint(fr.intrinsics.project(s.palm_center[None])[0]).astype(int)
        assert r.label[v, u] == LABEL_HAND and abs(r.true_depth[v, u] - s.palm_center[2]) < 0.01


def test_head_is_cut_by_the_working_volume():
    src = SyntheticSource(frames=1, seed=0, motion="gestures")
    fr = src.frame(0)
    skin = skin_mask(fr.color)
    s = HandSegmenter()(fr)
    assert (skin & (fr.depth > 1.2)).sum() > 1000  # the face is skin-coloured too...
    assert not (s.mask & (fr.depth > 1.2)).any()  # ...but outside the working volume


def test_no_hand_frame_is_a_status():
    src = SyntheticSource(frames=12, seed=0, motion="gestures", exit_every=5, exit_frames=5)
    s = HandSegmenter()(src.frame(6))
    assert s.status == "no_hand" and s.reason


def test_depth_to_points_matches_open3d():
    src = SyntheticSource(frames=1, seed=0, motion="gestures")
    fr = src.frame(0)
    ours = depth_to_points(fr.depth, fr.intrinsics)
    theirs = depth_to_points_open3d(fr.depth, fr.intrinsics)
    assert ours.shape == theirs.shape
    np.testing.assert_allclose(ours, theirs, atol=1e-6)


def test_colour_registration_recovers_registered_colour():
    # render colour from a camera 2.5 cm to the left, register it to depth, compare on the hand
    sk = SyntheticKinect(HandModel())
    th = make_motion(1, seed=0, kind="gestures").theta[0]
    r = sk.render(th, np.random.default_rng(0))
    T = np.eye(4)
    T[0, 3] = -0.025
    V, F, L = sk.scene_mesh(th)
    from tracker.model.raster import rasterize
    color_intr = Intrinsics(640, 480, 525.0, 525.0, 320.0, 240.0)
    zc, lab_c, cos_c = rasterize(V + T[:3, 3], F, L, color_intr)
    color_cam = sk._shade(lab_c, cos_c, np.random.default_rng(1))
    reg = register_color_to_depth(r.depth, KINECT_V1, color_cam, color_intr, T)
    hand = (r.label == LABEL_HAND) & (r.depth > 0)
    hand_core = ndimage.binary_erosion(hand, iterations=3)
    skin = skin_mask(reg)
    assert skin[hand_core].mean() > 0.95


def _sr305_dirs():
    root = shared_or_skip("data", "depth", "sr305", "datasets", "custom")
    return sorted(p for p in root.iterdir() if p.is_dir())


def test_sr305_frames_load_and_segment_to_one_hand():
    cam = REPO_ROOT / "configs" / "cameras" / "sr305.yaml"
    seg = HandSegmenter()
    n = 0
    for d in _sr305_dirs():
        src = FramesDirSource(d, camera=cam)
        for fr in src:
            n += 1
            assert fr.depth.shape == (480, 640) and fr.depth.max() < 1.6
            s = seg(fr)
            assert s.status == "hand", fr.meta["path"]
            labels, k = ndimage.label(s.mask, structure=np.ones((3, 3)))
            sizes = np.bincount(labels.ravel())[1:]
            assert sizes.max() >= 0.9 * s.mask.sum(), fr.meta["path"]  # one component
            # hand-sized: the visible surface of one hand (with a little wrist)
            area = s.pixel_count * (np.median(s.points[:, 2]) / fr.intrinsics.fx) ** 2
            assert 0.004 < area < 0.03, (fr.meta["path"], area)
            ext = np.ptp(s.points, axis=0)
            assert ext.max() < 0.33, fr.meta["path"]
    assert n == 19


def test_a_convex_blob_is_not_a_hand_but_a_fist_is():
    """The rounded end of a forearm (or a head) fills its convex hull; a hand's outline, even a
    fist's, has knuckles and a thumb. Frames of the held-out renderer, which the tracker was not
    built on."""
    from tracker.camera import KINECT_V1
    from tracker.fit.segmentation import solidity
    from tracker.frame import Frame as F
    from tracker.sources import open_source

    yy, xx = np.mgrid[:480, :640]
    depth = np.where((yy - 240) ** 2 + (xx - 320) ** 2 < 45 ** 2, 0.7, 1.8).astype(np.float32)
    s = HandSegmenter()(F(0, depth, KINECT_V1))
    assert s.status == "no_hand" and "convex blob" in s.reason
    fists = [fr for fr in open_source("heldout:suite=gestures,split=dev,sequences=8,frames=30")
             if fr.meta.get("gesture") == "fist" and fr.groundtruth.visible and fr.meta.get("hand_pixels", 0) > 1500]
    assert fists
    for fr in fists[:5]:
        seg = HandSegmenter()(fr)
        assert seg.status == "hand", seg.reason
        assert solidity(seg.mask) < HandSegmenter().config.max_solidity


def test_a_nearer_object_that_is_no_hand_does_not_hide_the_hand():
    """A table's edge nearer to the camera than the hand, a convex slab of a hand's area: the
    segmentation tries the next component and finds the hand behind it; tried alone (one
    candidate, as before) the slab hides it."""
    from dataclasses import replace

    src = SyntheticSource(frames=1, seed=3, motion="gestures")
    fr = src.frame(0)
    depth = fr.depth.copy()
    gt = fr.groundtruth.keypoints_m
    u, v = fr.intrinsics.project(gt).mean(axis=0).astype(int)
    z = float(gt[:, 2].min()) - 0.12
    assert z > 0.4
    vs, us = np.mgrid[0:depth.shape[0], 0:depth.shape[1]]
    slab = ((us - (u + 150)) / 70.0) ** 2 + ((vs - min(v + 120, 440)) / 40.0) ** 2 <= 1.0
    depth[slab] = z
    frame = Frame(fr.index, depth, fr.intrinsics, None, fr.t_ns)
    seg = HandSegmenter()
    s = seg(frame)
    assert s.status == "hand", s.reason
    palm = gt[[0, 5, 9, 13, 17]].mean(axis=0)
    assert np.linalg.norm(s.palm_center - palm) < 0.06
    alone = HandSegmenter(replace(seg.config, max_candidates=1))(frame)
    assert alone.status == "no_hand" and "convex" in alone.reason


def test_a_rejected_region_keeps_its_centre_after_a_rejection_without_one(monkeypatch):
    """The tracker drops an estimate that sits on a region the segmentation rejected (a head);
    that region's centre must come back even when a nearer candidate was rejected first for a
    reason that has no centre ('hand candidate too small')."""
    from tracker.fit import segmentation as S

    depth = np.zeros((KINECT_V1.height, KINECT_V1.width), dtype=np.float32)
    depth[100:160, 100:160] = 0.6  # two separate blobs: two candidates
    depth[300:380, 400:480] = 0.9
    head = np.array([0.1, 0.1, 0.9])
    answers = iter(["hand candidate too small",
                    S._Candidate(np.zeros(depth.shape, bool), np.zeros((0, 3)), head, 0.99, None, 0.06)])
    monkeypatch.setattr(S.HandSegmenter, "_candidate", lambda self, *a: next(answers))
    seg = HandSegmenter(S.SegmentationConfig(max_candidates=2))(Frame(0, depth, KINECT_V1))
    assert seg.status == "no_hand" and seg.reason == "hand candidate too small"
    assert seg.palm_center is not None and np.array_equal(seg.palm_center, head)


@pytest.mark.slow
def test_the_hand_at_an_end_of_the_arm_axis_when_the_elbow_is_nearer():
    """Held-out frames (a renderer the tracker was not built on) whose forearm's elbow end lies
    5 cm or more nearer to the camera than the palm: the default palm centre, deepest inside the
    silhouette near the component's nearest point, lies on the forearm in most; with the arm's
    axis (``axis_length``) it lies on the hand in more than half of them."""
    from tracker.fit.segmentation import SegmentationConfig
    from tracker.model.hand_model import palm_centre
    from tracker.sim.keypoint_render import forearm_end
    from tracker.sources import open_source

    default, axis = HandSegmenter(), HandSegmenter(SegmentationConfig(axis_length=0.28))
    unchecked = HandSegmenter(SegmentationConfig(check_axis_length=0.0))
    off, on, second = [], [], []
    for fr in open_source("heldout:suite=gestures,split=dev,sequences=12,frames=30"):
        if not fr.groundtruth.visible or fr.meta.get("hand_pixels", 0) < 1500:
            continue
        kp = fr.groundtruth.keypoints_m
        palm = palm_centre(kp)
        if forearm_end(kp)[2] > palm[2] - 0.05:
            continue
        by_default = default(fr)
        for seg, out in ((by_default, off), (axis(fr), on)):
            out.append(np.linalg.norm(seg.palm_center - palm) if seg.status == "hand" else np.inf)
        # the default's second opinion (check_axis_length): the arm-axis rule's centre, while its
        # palm centre stays the one without it
        plain = unchecked(fr)
        assert plain.status == by_default.status
        if plain.status == "hand":
            np.testing.assert_array_equal(plain.palm_center, by_default.palm_center)
            assert plain.axis_center is plain.palm_center or np.array_equal(plain.axis_center, plain.palm_center)
        second.append(np.linalg.norm(by_default.axis_center - palm) if by_default.status == "hand" else np.inf)
    off, on, second = np.array(off), np.array(on), np.array(second)
    assert len(off) >= 20
    assert np.mean(off > 0.08) > 0.7, np.round(off * 1000)
    for near in (on, second):
        assert np.mean(near < 0.06) > 0.5 and np.mean(near > 0.08) < 0.5, np.round(near * 1000)
        # and on none of these frames farther off than the default (where the axis rule does not
        # apply, a component no longer than a hand with a short forearm, it is the default's centre)
        assert np.all(near <= off + 1e-9), (np.round(off * 1000), np.round(near * 1000))


def _palm_and_fingers(us, vs, px, top, fingers, half_width):
    """An upright hand's pixels above the wrist's row ``top``: a palm 9 x 10 cm and four fingers
    ((offset across, length) in metres, ``half_width`` metres wide each side); ``px``: pixels per
    metre at its depth."""
    hand = (np.abs(us - 320) <= 0.045 * px) & (vs < top) & (vs >= top - 0.10 * px)
    for u0, length in fingers:
        hand |= ((np.abs(us - (320 + u0 * px)) <= half_width * px) & (vs < top - 0.10 * px)
                 & (vs >= top - (0.10 + length) * px))
    return hand


def test_the_hand_at_the_end_of_the_arm_the_image_edge_does_not_cut():
    """A forearm (a convex slab, nearer to the camera towards the image's lower edge, which cuts
    it) with a hand of an adult's size at its upper end (a palm 9 x 10 cm and four fingers 2 cm
    wide, 6-8 cm long, 0.72 m away): with ``axis_length`` the palm centre lies on the hand, at the
    end the image's edge does not cut; by default the hand is not found."""
    from tracker.fit.segmentation import SegmentationConfig

    intr = KINECT_V1
    px = intr.fx / 0.72  # pixels per metre at the hand's depth
    vs, us = np.mgrid[0:intr.height, 0:intr.width]
    depth = np.full((intr.height, intr.width), 1.6, dtype=np.float32)
    top = 260  # the wrist's row
    arm = (np.abs(us - 320) <= 0.03 * px) & (vs >= top)
    depth[arm] = (0.72 - 0.15 * (vs[arm] - top) / (intr.height - top)).astype(np.float32)
    hand = _palm_and_fingers(us, vs, px, top, ((-0.034, 0.06), (-0.011, 0.075), (0.011, 0.08), (0.034, 0.065)), 0.01)
    depth[hand] = 0.72
    frame = Frame(0, depth, intr)
    by_axis = HandSegmenter(SegmentationConfig(axis_length=0.28))(frame)
    assert by_axis.status == "hand", by_axis.reason
    u, v = np.rint(intr.project(by_axis.palm_center[None])[0]).astype(int)
    assert hand[v, u], (u, v)
    # by default the search starts at the forearm's nearer end, a convex slab: no hand, its
    # rejected centre on the forearm
    default = HandSegmenter()(frame)
    assert default.status == "no_hand" and default.palm_center is not None
    u, v = np.rint(intr.project(default.palm_center[None])[0]).astype(int)
    assert arm[v, u], (u, v)


def test_the_hand_at_the_less_convex_end_of_the_arm_axis():
    """The whole arm in view (nothing cut by the image's edge): a forearm whose rounded elbow end
    is nearer to the camera (0.57 m) than the hand at its other end (0.72 m; a palm 9 x 10 cm, four
    fingers 1.6 cm wide with gaps between them). With ``axis_length`` the hand's end of the axis is
    the less convex one (on a lead of ``axis_end_margin``; without the lead the nearer, elbow end)
    and the palm centre lies on the hand; the default finds it too (the elbow's rounded end is a
    convex blob, so it tries the far end)."""
    from tracker.fit.segmentation import SegmentationConfig

    intr = KINECT_V1
    px = intr.fx / 0.72
    vs, us = np.mgrid[0:intr.height, 0:intr.width]
    depth = np.full((intr.height, intr.width), 1.6, dtype=np.float32)
    top, elbow, half = 250, 430, 0.03 * px  # the wrist's and the elbow's rows; the forearm's half-width
    arm = (np.abs(us - 320) <= half) & (vs >= top) & (vs <= elbow)
    arm |= (us - 320) ** 2 + (vs - elbow) ** 2 <= half ** 2  # the rounded elbow end
    assert not arm[intr.height - 5:].any()
    depth[arm] = (0.72 - 0.15 * np.clip(vs[arm] - top, 0, None) / (elbow + half - top)).astype(np.float32)
    hand = _palm_and_fingers(us, vs, px, top, ((-0.0345, 0.06), (-0.0115, 0.075), (0.0115, 0.08), (0.0345, 0.065)), 0.008)
    depth[hand] = 0.72
    frame = Frame(0, depth, intr)
    rx, ry = intr.ray_grid()
    comp = depth < 1.0
    for margin, where in ((0.12, hand), (1.0, arm)):
        end = HandSegmenter(SegmentationConfig(axis_length=0.28, axis_end_margin=margin))._axis_end(depth, comp, rx, ry)
        assert end is not None and end.sum() > 250 and np.all(where[end]), margin
    by_axis = HandSegmenter(SegmentationConfig(axis_length=0.28, axis_cut_length=0.0))(frame)
    assert by_axis.status == "hand", by_axis.reason
    u, v = np.rint(intr.project(by_axis.palm_center[None])[0]).astype(int)
    assert hand[v, u], (u, v)
    default = HandSegmenter()(frame)
    assert default.status == "hand", default.reason
    u, v = np.rint(intr.project(default.palm_center[None])[0]).astype(int)
    assert hand[v, u], (u, v)
    # the arm-axis rule's second opinion agrees: the default's own centre
    assert np.array_equal(default.axis_center, default.palm_center)


def test_the_second_opinion_lies_at_the_hand_where_the_default_took_the_elbow():
    """The whole arm in view, its elbow end nearer to the camera and not convex enough to be
    rejected (a frayed cuff: the forearm's end cut square, with four notches 8 mm wide and 4 cm
    deep), a hand with thin fingers (8 mm) at the far end: the default takes the near end, while
    the arm-axis rule's second opinion (``check_axis_length``), whose end regions are the last 12
    cm along the axis, is the hand, as is the palm centre with ``axis_length`` on."""
    from tracker.fit.segmentation import SegmentationConfig

    intr = KINECT_V1
    px = intr.fx / 0.72
    vs, us = np.mgrid[0:intr.height, 0:intr.width]
    depth = np.full((intr.height, intr.width), 1.6, dtype=np.float32)
    top, elbow, half = 250, 440, 0.03 * px
    arm = (np.abs(us - 320) <= half) & (vs >= top) & (vs <= elbow)
    for du in np.linspace(-0.018, 0.018, 4):  # the cuff's notches
        arm &= ~((np.abs(us - (320 + du * px)) <= 0.004 * px) & (vs >= elbow - 0.04 * px))
    assert not arm[intr.height - 5:].any()
    depth[arm] = (0.72 - 0.15 * (vs[arm] - top) / (elbow - top)).astype(np.float32)
    hand = _palm_and_fingers(us, vs, px, top, ((-0.0345, 0.06), (-0.0115, 0.075), (0.0115, 0.08), (0.0345, 0.065)), 0.004)
    depth[hand] = 0.72
    frame = Frame(0, depth, intr)

    def on(point, where):
        u, v = np.rint(intr.project(point[None])[0]).astype(int)
        return bool(where[v, u])

    default = HandSegmenter()(frame)
    assert default.status == "hand", default.reason
    assert on(default.palm_center, arm)
    assert on(default.axis_center, hand)
    off = HandSegmenter(SegmentationConfig(check_axis_length=0.0))(frame)
    np.testing.assert_array_equal(off.palm_center, default.palm_center)
    assert np.array_equal(off.axis_center, off.palm_center)
    by_axis = HandSegmenter(SegmentationConfig(axis_length=0.28))(frame)
    assert on(by_axis.palm_center, hand)


@pytest.mark.parametrize("field, value", [("axis_length", -0.1), ("axis_cut_length", float("nan")),
                                          ("axis_end_length", 0.0), ("axis_end_margin", float("nan")),
                                          ("check_axis_length", -0.2), ("check_axis_length", float("inf"))])
def test_the_arm_axis_settings_are_checked(field, value):
    from tracker.errors import InputError
    from tracker.fit.segmentation import SegmentationConfig

    with pytest.raises(InputError, match=field):
        SegmentationConfig(**{"axis_length": 0.28, field: value})
    # the second opinion needs an end region too, with the option itself off
    with pytest.raises(InputError, match="axis_end_length"):
        SegmentationConfig(axis_end_length=0.0)
    SegmentationConfig(axis_end_length=0.0, check_axis_length=0.0)  # both off: nothing needs it


def test_the_hand_found_within_its_reach_window_is_the_whole_windows(monkeypatch):
    """``_hand_near`` works inside the rows and columns a hand's radius can reach from the
    component (``_reach_window``): on held-out frames with a body, a face and a forearm, the same
    segmentation bit for bit as on the whole working window, and the windows are smaller."""
    from tracker.fit.segmentation import solidity
    from tracker.sim.heldout import HeldoutSource

    # the dev scenes' third sequence (seed 0): a hand well inside the body's working window
    frames = [fr for fr in HeldoutSource(suite="scenes", split="dev", sequences=3, seed=0)
              if fr.meta["sequence"] == 2 and fr.meta["sequence_frame"] % 5 == 4]
    frames += [fr for fr in HeldoutSource(suite="gestures", split="dev", sequences=1, frames=24, seed=5)
               if fr.meta["sequence_frame"] % 4 == 3]
    seg = HandSegmenter()
    sizes = []
    reach = HandSegmenter._reach_window

    def recorded(self, d, comp, rx, ry):
        win = reach(self, d, comp, rx, ry)
        sizes.append((win[0].stop - win[0].start) * (win[1].stop - win[1].start) / comp.size)
        return win

    monkeypatch.setattr(HandSegmenter, "_reach_window", recorded)
    cropped = [seg(fr, far=True) for fr in frames]
    monkeypatch.setattr(HandSegmenter, "_reach_window", lambda self, d, comp, rx, ry: (slice(0, d.shape[0]), slice(0, d.shape[1])))
    whole = [seg(fr, far=True) for fr in frames]
    assert sum(s.status == "hand" for s in whole) >= len(frames) // 2
    for a, b in zip(cropped, whole):
        assert (a.status, a.reason, a.far) == (b.status, b.reason, b.far)
        assert np.array_equal(a.mask, b.mask) and np.array_equal(a.points, b.points)
        for x, y in ((a.palm_center, b.palm_center), (a.arm_direction, b.arm_direction), (a.axis_center, b.axis_center)):
            assert (x is None) == (y is None) and (x is None or np.array_equal(x, y))
    assert min(sizes) < 0.5
    # the outline's solidity of a crop, at its origin, is the whole mask's
    m = next(s.mask for s in whole if s.status == "hand")
    ys, xs = np.nonzero(m)
    y0, x0 = max(ys.min() - 3, 0), max(xs.min() - 3, 0)
    crop = m[y0:ys.max() + 4, x0:xs.max() + 4]
    assert solidity(crop, (y0, x0)) == solidity(m)


def test_an_arms_far_end_well_behind_a_hand_is_not_taken_for_it():
    """A hand held in front of the body at 0.8 m with its arm going back to the body (held-out dev
    scenes): the far end of the component, the elbow against the body 24 cm behind the hand, is
    less convex than the hand (its cut outline) and won by that alone. It lies beyond
    ``end_max_behind`` behind the near end, which is a hand's outline: the near end is the hand.
    With the limit off (0) the elbow is taken, as before."""
    from tracker.fit.segmentation import SegmentationConfig
    from tracker.model.hand_model import palm_centre
    from tracker.sim.heldout import HeldoutSource

    fr = HeldoutSource(suite="scenes", split="dev", seed=64, sequences=1).frame(10)
    truth = palm_centre(fr.groundtruth.keypoints_m)
    seg = HandSegmenter()(fr)
    assert seg.status == "hand" and np.linalg.norm(seg.palm_center - truth) < 0.05
    off = HandSegmenter(SegmentationConfig(end_max_behind=0.0))(fr)
    assert off.status == "hand" and np.linalg.norm(off.palm_center - truth) > 0.15
    assert off.palm_center[2] - seg.palm_center[2] > SegmentationConfig().end_max_behind


@pytest.mark.parametrize("value", [-0.1, float("nan"), True, "0.14", None])
def test_the_far_ends_depth_limit_is_checked(value):
    from tracker.errors import InputError
    from tracker.fit.segmentation import SegmentationConfig

    with pytest.raises(InputError, match="end_max_behind"):
        SegmentationConfig(end_max_behind=value)


def test_runs_on_counts_where_a_surface_continues_beyond_a_mask():
    """A flat surface: a piece cut from the middle of a bar runs on at both its ends, a piece at
    the bar's end at one, a blob on its own (a depth jump all round) at none."""
    from tracker.fit.segmentation import runs_on

    d = np.zeros((60, 120))
    d[20:40, 10:110] = 1.0  # a bar 20 px wide at 1 m
    middle = np.zeros(d.shape, dtype=bool)
    middle[20:40, 40:70] = True
    share, exits, ends = runs_on(middle, d, 0.025)
    assert exits == 2 and share == pytest.approx(0.4)  # 2 x 20 of the 100 pixels just outside
    assert ends == pytest.approx(1.0)  # all of it at the two ends
    end = np.zeros(d.shape, dtype=bool)
    end[20:40, 10:40] = True
    share, exits, _ = runs_on(end, d, 0.025)
    assert exits == 1 and 0.1 < share < 0.3
    far = d.copy()
    far[20:40, 40:70] = 0.9  # the same piece 10 cm in front of the bar: cut by depth jumps
    assert runs_on(middle, far, 0.025) == (0.0, 0, 0.0)
    holes = d.copy()
    holes[20:40, 70] = 0.0  # no depth beside one end: that end does not run on
    assert runs_on(middle, holes, 0.025)[1] == 1
    short = d.copy()
    short[26:40, 70] = 0.0  # 6 px of the end left: a stretch shorter than min_exit_px
    assert runs_on(middle, short, 0.025)[1] == 1 and runs_on(middle, short, 0.025, min_exit_px=5)[1] == 2
    assert runs_on(np.zeros(d.shape, dtype=bool), d, 0.025) == (0.0, 0, 0.0)
    edge = np.zeros(d.shape, dtype=bool)
    edge[20:40, 0:30] = True  # at the array's edge: only the ring inside it
    edge_d = d.copy()
    edge_d[20:40, 0:10] = 1.0
    assert runs_on(edge, edge_d, 0.025)[1] == 1


def test_a_piece_of_the_other_arm_at_the_shoulder_does_not_hide_the_hand():
    """A person with their other arm hanging at their side and the hand raised beside the face
    (held-out dev scenes): the nearest hand-sized structure is the top of the hanging arm where it
    meets the shoulder, whose outline runs on into the arm below and the shoulder beside it (a
    piece of a longer structure, ``piece_runs_on``). The hand is taken instead; with the rule off
    (1.0) the shoulder was. With no hand in view, the piece is still the only candidate."""
    from tracker.fit.segmentation import SegmentationConfig, runs_on
    from tracker.model.hand_model import palm_centre
    from tracker.sim.heldout import HeldoutSource

    src = HeldoutSource(suite="scenes", split="dev", seed=117, sequences=1)
    fr = src.frame(40)
    truth = palm_centre(fr.groundtruth.keypoints_m)
    seg = HandSegmenter()(fr)
    assert seg.status == "hand" and np.linalg.norm(seg.palm_center - truth) < 0.06 and not seg.piece
    off = HandSegmenter(SegmentationConfig(piece_runs_on=1.0))(fr)
    assert off.status == "hand" and np.linalg.norm(off.palm_center - truth) > 0.4
    r = runs_on(off.mask, fr.depth, SegmentationConfig().depth_edge)
    assert r.share > SegmentationConfig().piece_runs_on and r.exits >= 2 and r.ends_share >= SegmentationConfig().piece_ends
    empty = src.frame(2)  # before the hand enters
    assert not empty.groundtruth.visible
    alone = HandSegmenter()(empty)
    assert alone.status == "hand" and alone.piece and np.linalg.norm(alone.palm_center - off.palm_center) < 0.03
    assert not HandSegmenter(SegmentationConfig(piece_runs_on=1.0))(empty).piece


def test_runs_on_tells_a_surface_met_all_round_from_one_met_at_two_ends():
    """A blob cut from a flat surface by depth jumps all round, except at six short gaps (fingers
    lying against the body): it runs on at six stretches, and its two largest hold a third of
    what runs on; a piece of a bar holds all of it at its two ends (above)."""
    from tracker.fit.segmentation import runs_on

    d = np.full((80, 80), 1.0)
    mask = np.zeros(d.shape, dtype=bool)
    mask[25:55, 25:55] = True
    ring = np.zeros(d.shape, dtype=bool)
    ring[24:56, 24:56] = True
    ring &= ~mask
    d[ring] = 0.9  # a jump of 10 cm all round ...
    for r0 in (27, 40):  # ... but for 12 px at six places (two on the left, top and right sides)
        d[r0:r0 + 12, 24] = 1.0
        d[24, r0:r0 + 12] = 1.0
        d[r0:r0 + 12, 55] = 1.0
    share, exits, ends = runs_on(mask, d, 0.025)
    assert exits == 6 and share == pytest.approx(72 / 120)
    assert ends == pytest.approx(2 / 6)
    # A few pixels of contact beside a piece's two ends are no place where it runs on: stretches
    # shorter than min_exit_px count neither as exits nor in the ends' share.
    bar = np.zeros((60, 120))
    bar[20:40, 10:110] = 1.0
    piece = np.zeros(bar.shape, dtype=bool)
    piece[20:40, 40:70] = True
    bar[19, 40:70] = 0.9  # a jump along the top ...
    for c0 in (44, 52, 60):
        bar[19, c0:c0 + 3] = 1.0  # ... but for three 3-px bumps of contact
    share, exits, ends = runs_on(piece, bar, 0.025)
    assert exits == 2 and ends == pytest.approx(1.0) and share == pytest.approx(49 / 100)


def test_a_hand_lying_against_the_body_is_no_piece():
    """A hand held flat in front of the torso, its fingers spread against it (held-out dev
    scenes): its outline runs on into the torso in many short stretches around the fingers, over
    more than ``piece_runs_on`` of it and at more than two places, so the share alone called it a
    piece (and its right fits were held back); the two largest stretches hold a small part of it
    (``piece_ends``), so it is a hand. With ``piece_ends`` 0 it is a piece again."""
    from tracker.fit.segmentation import SegmentationConfig, runs_on
    from tracker.model.hand_model import palm_centre
    from tracker.sim.heldout import HeldoutSource

    fr = HeldoutSource(suite="scenes", split="dev", seed=32, sequences=1).frame(14)
    truth = palm_centre(fr.groundtruth.keypoints_m)
    seg = HandSegmenter()(fr)
    assert seg.status == "hand" and not seg.piece and np.linalg.norm(seg.palm_center - truth) < 0.03
    r = runs_on(seg.mask, fr.depth, SegmentationConfig().depth_edge)
    assert r.share > SegmentationConfig().piece_runs_on and r.exits > 2 and r.ends_share < SegmentationConfig().piece_ends
    was = HandSegmenter(SegmentationConfig(piece_ends=0.0))(fr)
    assert was.status == "hand" and was.piece and np.linalg.norm(was.palm_center - truth) < 0.03


@pytest.mark.parametrize("field", ["piece_runs_on", "piece_ends"])
@pytest.mark.parametrize("value", [-0.1, 1.5, float("nan"), True, "0.3", None])
def test_the_piece_shares_are_checked(field, value):
    from tracker.errors import InputError
    from tracker.fit.segmentation import SegmentationConfig

    with pytest.raises(InputError, match=field):
        SegmentationConfig(**{field: value})


def _pieces(*pieces, shape=(60, 140)):
    """A depth image of rectangular pieces (rows, columns, depth in metres) and its labels (in
    the order given, 1, 2, ...) and pixel counts, as ``HandSegmenter._components`` hands them on."""
    d = np.zeros(shape)
    labels = np.zeros(shape, dtype=np.int32)
    for k, (rows, cols, z) in enumerate(pieces, start=1):
        d[rows, cols] = z
        labels[rows, cols] = k
    sizes = np.bincount(labels.ravel(), minlength=len(pieces) + 1)
    sizes[0] = 0
    return labels, sizes, d


def _two_pieces(step: float, gap_px: int = 2, rows: int = 20):
    """Two pieces of ``rows`` x 30 px side by side, ``gap_px`` apart (2: the pixels a depth edge
    marks on both its sides), at 0.9 m and ``step`` metres further: below a hand's area at fx 500
    (20 x 30 px at 1.05 m: 26 cm^2)."""
    R = slice(10, 10 + rows)
    return _pieces((R, slice(10, 40), 0.9), (R, slice(40 + gap_px, 70 + gap_px), 0.9 + step))


def _groups(labels):
    return len(np.unique(labels[labels > 0]))


def test_pieces_smaller_than_a_hand_that_meet_are_joined():
    from tracker.fit.segmentation import join_pieces

    labels, sizes, d = _two_pieces(0.06)  # a finger's side in front of the palm
    joined, counts = join_pieces(labels, sizes, d, 500.0, 0.0035, 0.10)
    assert _groups(joined) == 1 and counts.max() == 1200 and counts[1] == 1200
    far, counts = join_pieces(*_two_pieces(0.15), 500.0, 0.0035, 0.10)  # a body behind
    assert _groups(far) == 2 and counts.max() == 600
    # the gap decides: the same pieces at 4 and 6 cm, with a 5 cm gap
    assert _groups(join_pieces(*_two_pieces(0.04), 500.0, 0.0035, 0.05)[0]) == 1
    assert _groups(join_pieces(*_two_pieces(0.06), 500.0, 0.0035, 0.05)[0]) == 2
    # they meet within JOIN_REACH (3 px: a depth edge's two marked pixels between them), not farther
    assert _groups(join_pieces(*_two_pieces(0.0, gap_px=3), 500.0, 0.0035, 0.10)[0]) == 2


def test_a_piece_of_a_hands_area_is_never_joined():
    from tracker.fit.segmentation import join_pieces

    # two small pieces, each beside a large one (40 x 60 px at 0.9 m and fx 500: 78 cm^2) and not
    # beside each other: the large one keeps its label, and so do they
    labels, sizes, d = _pieces((slice(10, 30), slice(10, 40), 0.9), (slice(5, 45), slice(42, 102), 0.92),
                               (slice(10, 30), slice(104, 134), 0.9))
    joined, counts = join_pieces(labels, sizes, d, 500.0, 0.0035, 0.10)
    assert joined is labels and counts is sizes
    # nor are pieces under min_pixels (noise along an edge)
    labels, sizes, d = _two_pieces(0.06)
    assert join_pieces(labels, sizes, d, 500.0, 0.0035, 0.10, min_pixels=1000)[0] is labels


def test_pieces_that_meet_in_a_chain_are_one():
    """Pieces 1-4 laid out as 1, 4, 3, 2 from left to right: each meets the next, and every label
    ends under the smallest (2 under 1 through 3 and 4: the relabelling follows the chain)."""
    from tracker.fit.segmentation import join_pieces

    R = slice(10, 30)
    labels, sizes, d = _pieces((R, slice(0, 20), 0.9), (R, slice(66, 86), 0.9), (R, slice(44, 64), 0.9),
                               (R, slice(22, 42), 0.9))
    joined, counts = join_pieces(labels, sizes, d, 500.0, 0.0035, 0.10)
    assert set(np.unique(joined)) == {0, 1} and counts[1] == 4 * 400 and counts[2:].sum() == 0


def test_a_hand_pointing_at_the_camera_is_found_though_its_own_edges_cut_it():
    """Held-out dev scenes, the fingers towards the camera: the hand's depth edges cut it into
    two pieces, each below a hand's area, so the nearest hand-sized candidate was its forearm
    (and the tracker fitted and tracked it, 280-310 mm off); joined, the segmentation is the
    hand. With ``join_gap`` 0 the forearm again."""
    from tracker.fit.segmentation import SegmentationConfig
    from tracker.sim.heldout import HeldoutSource
    from tracker.sim.keypoint_render import LABEL_HAND

    fr = HeldoutSource(suite="scenes", split="dev", seed=37, sequences=1).frame(39)
    hand = fr.meta["label"] == LABEL_HAND
    seg = HandSegmenter()(fr)
    assert seg.status == "hand" and np.mean(hand[seg.mask]) > 0.95 and (seg.mask & hand).sum() > 0.7 * hand.sum()
    was = HandSegmenter(SegmentationConfig(join_gap=0.0))(fr)
    assert was.status == "hand" and np.mean(hand[was.mask]) < 0.1


@pytest.mark.parametrize("value", [-0.1, float("nan"), True, "0.1", None])
def test_the_join_gap_is_checked(value):
    from tracker.errors import InputError
    from tracker.fit.segmentation import SegmentationConfig

    with pytest.raises(InputError, match="join_gap"):
        SegmentationConfig(join_gap=value)
