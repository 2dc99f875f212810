"""The held-out suites (tracker.sim.heldout) and their independent keypoint renderer
(tracker.sim.keypoint_render): geometry against analytic answers, the real motion's bone lengths
and directions, splits, determinism, colours, no-hand frames, and the evaluation contract."""
import hashlib

import numpy as np
import pytest

from tests.conftest import shared_or_skip
from tracker.camera import KINECT_V1
from tracker.errors import InputError
from tracker.fit.segmentation import skin_mask
from tracker.hand_state import HandState
from tracker.sim import heldout as H
from tracker.sim.keypoint_render import (FINGERS, LABEL_BODY, LABEL_HAND, LABEL_HEAD, PARENT, HandGeometry,
                                         KeypointRenderer, Primitives, hand_primitives)
from tracker.sim.kinect_noise import KinectNoiseModel


def _rays(intr=KINECT_V1):
    rx, ry = intr.ray_grid()
    d = np.stack([rx, ry, np.ones_like(rx)], axis=-1).astype(np.float64)
    return d / np.linalg.norm(d, axis=-1, keepdims=True)


def _segment_distance(P, a, b):
    """Distance of points P (..., 3) to the segment ab."""
    ab = b - a
    s = np.clip(((P - a) @ ab) / (ab @ ab), 0.0, 1.0)
    return np.linalg.norm(P - (a + s[..., None] * ab), axis=-1)


def test_single_capsule_silhouette_matches_its_analytic_projection():
    a, b, r = np.array([-0.06, 0.03, 0.62]), np.array([0.07, -0.04, 0.78]), 0.018
    z, cos, lab = KeypointRenderer(noise=KinectNoiseModel(enabled=False)).geometry(
        Primitives().capsule(a, b, r, LABEL_HAND))
    # A pixel sees the capsule iff its ray passes within r of the segment: the minimum over the
    # segment of the distance to the ray's line, a quadratic in the segment parameter.
    e = _rays()
    ab = b - a
    ae, be = e @ a, e @ ab
    A = ab @ ab - be ** 2
    B = 2 * (a @ ab - ae * be)
    C = a @ a - ae ** 2
    s = np.clip(-B / (2 * A), 0.0, 1.0)
    inside = A * s ** 2 + B * s + C <= r * r
    drawn = lab == LABEL_HAND
    assert inside.sum() > 3000
    assert np.count_nonzero(drawn != inside) <= 0.002 * inside.sum()
    assert np.all(np.isinf(z[~drawn])) and np.all(np.isfinite(z[drawn]))
    # the depth of each drawn pixel is on the capsule's surface, and the cosine of the view angle
    # is that of the outward normal there (the grazing-angle dropouts depend on it)
    uv = np.argwhere(drawn)[::17]
    ray = e[uv[:, 0], uv[:, 1]]
    P = ray / ray[:, 2:3] * z[uv[:, 0], uv[:, 1], None]
    assert np.abs(_segment_distance(P, a, b) - r).max() < 1e-6
    s = np.clip(((P - a) @ ab) / (ab @ ab), 0.0, 1.0)
    n = (P - (a + s[:, None] * ab)) / r
    assert np.abs(cos[uv[:, 0], uv[:, 1]] - np.sum(-n * ray, axis=1)).max() < 1e-4
    assert cos[drawn].min() > 0


def _open_hand_facing_camera(z=0.7):
    p = H.gesture_params("spread")
    kp = H.gesture_keypoints(p)
    R = H.base_rotation("palm")
    return (R @ (kp - kp[[0, 5, 9, 13, 17]].mean(axis=0)).T).T + np.array([0.0, 0.0, z])


def _first_hit(e, segments, t0=0.3, t1=1.2, step=2e-5):
    """First distance along the unit ray e where it comes within radius of a segment (brute force)."""
    t = np.arange(t0, t1, step)
    P = t[:, None] * e
    sd = np.min([_segment_distance(P, a, b) - r for a, b, r in segments], axis=0)
    k = np.argmax(sd <= 0)
    assert sd[k] <= 0, "the ray misses the finger"
    return t[k]


def test_depth_at_finger_keypoints_is_the_capsules_front_surface():
    kp = _open_hand_facing_camera(0.7)
    g = HandGeometry()
    noise = KinectNoiseModel()
    rend = KeypointRenderer(noise=noise)
    res = rend.render(hand_primitives(kp, g, arm_label=None), {LABEL_HAND: (206, 150, 118)}, np.random.default_rng(3))
    checked = 0
    for name, chain in FINGERS.items():
        if name == "thumb":
            continue
        for k in (1, 2):  # the PIP and DIP: the capsules on either side of the joint
            j = chain[k]
            segs = [(kp[PARENT[j]], kp[j], g.radii[name][k - 1]), (kp[j], kp[j + 1], g.radii[name][k])]
            u, v = np.rint(KINECT_V1.project(kp[j:j + 1])[0]).astype(int)
            assert res.label[v, u] == LABEL_HAND
            e = np.array([(u - KINECT_V1.cx) / KINECT_V1.fx, (v - KINECT_V1.cy) / KINECT_V1.fy, 1.0])
            t = _first_hit(e / np.linalg.norm(e), segs)
            z_expected = t * (e / np.linalg.norm(e))[2]
            assert res.true_depth[v, u] == pytest.approx(z_expected, abs=1e-4)
            # the front surface lies about one radius in front of the joint centre
            assert 0.5 * segs[1][2] < kp[j, 2] - z_expected < 1.5 * segs[0][2]
            # and the sensor's depth is that surface within its noise and quantisation
            tol = 4 * noise.expected_std(z_expected) + noise.quantisation_step(z_expected)
            assert res.depth[v, u] == pytest.approx(z_expected, abs=tol)
            checked += 1
    assert checked == 8


def test_renderer_fills_the_hand_without_holes_and_with_the_skin_tone():
    kp = _open_hand_facing_camera(0.65)
    res = KeypointRenderer().render(hand_primitives(kp), {LABEL_HAND: (206, 150, 118), 2: (206, 150, 118)},
                                    np.random.default_rng(0))
    from scipy import ndimage

    hand = res.label == LABEL_HAND
    filled = ndimage.binary_fill_holes(hand)
    assert np.count_nonzero(filled & ~hand) < 10  # the palm slab and the fingers leave no gaps
    assert np.mean(res.depth[hand] > 0) > 0.95  # facing the camera: almost all measured
    assert skin_mask(res.color)[hand].mean() > 0.97


@pytest.fixture(scope="module")
def motion_source():
    shared_or_skip("data", "postures", "mediapipe_right_hand_621.npy")
    return H.HeldoutSource("motion", "dev", sequences=3, frames=40, noise=False)


def test_motion_bone_lengths_are_constant_and_directions_are_the_datas(motion_source):
    raw = H.load_motion()
    med = H.bone_lengths(raw)
    dirs = H.bone_directions(raw)
    for seq in motion_source.plans:
        kp, R = seq.keypoints, seq.rotation
        scale = seq.meta["hand_scale"]
        for j in range(1, 21):
            bone = kp[:, j] - kp[:, PARENT[j]]
            L = np.linalg.norm(bone, axis=1)
            assert np.ptp(L) < 1e-9
            assert L[0] == pytest.approx(med[j] * scale, rel=1e-3)
            # back in the data's wrist frame, each bone points where MediaPipe's did
            local = np.einsum("nji,nj->ni", R, bone) / L[:, None]
            cos = np.sum(local * dirs[seq.source_frame, j], axis=1)
            assert cos.min() > 0.999
    # MediaPipe's own bone lengths do vary: the re-chaining is what holds them
    assert np.ptp(np.linalg.norm(raw[:, 6] - raw[:, 5], axis=1)) > 0.004


def test_motion_frames_carry_the_plan_and_no_theta(motion_source):
    fr = motion_source.frame(39)
    seq = motion_source.plans[0]
    assert fr.groundtruth.theta is None
    assert np.array_equal(fr.groundtruth.keypoints_m, seq.keypoints[39])
    assert fr.meta["source_frame"] == seq.source_frame[39]
    lo, hi = H.MOTION_RANGES["dev"]
    assert all(lo <= s.source_frame.min() and s.source_frame.max() < hi for s in motion_source.plans)


def test_dev_and_test_splits_share_no_seeds_and_no_frames():
    for suite in ("gestures", "scenes"):
        dev = H.HeldoutSource(suite, "dev", sequences=4, frames=12)
        test = H.HeldoutSource(suite, "test", sequences=4, frames=12)
        assert not set(dev.sequence_seeds) & set(test.sequence_seeds)
        assert all(1000 <= s < 2000 for s in dev.sequence_seeds) and all(2000 <= s < 3000 for s in test.sequence_seeds)

        def digests(src):
            return {hashlib.sha1(src.frame(i).depth.tobytes()).hexdigest() for i in range(6, len(src), 12)}

        assert not digests(dev) & digests(test)
        kd = np.concatenate([p.keypoints[p.visible] for p in dev.plans]).reshape(-1, 63)
        kt = np.concatenate([p.keypoints[p.visible] for p in test.plans]).reshape(-1, 63)
        d = np.linalg.norm(kd[:, None] - kt[None], axis=2)
        assert d.min() > 1e-3
    # the real motion: disjoint frame ranges
    (a0, a1), (b0, b1) = H.MOTION_RANGES["dev"], H.MOTION_RANGES["test"]
    assert a1 <= b0 or b1 <= a0
    with pytest.raises(InputError):
        H.HeldoutSource("gestures", "dev", sequences=10, seed=995)


def test_the_same_spec_gives_bit_identical_frames():
    spec = "heldout:suite=scenes,split=test,sequences=2,frames=10,seed=5"
    a, b = H.open_heldout(spec), H.open_heldout(spec)
    for i in (0, 7, 13, 19):
        fa, fb = a.frame(i), b.frame(i)
        assert np.array_equal(fa.depth, fb.depth) and np.array_equal(fa.color, fb.color)
        assert np.array_equal(fa.groundtruth.keypoints_m, fb.groundtruth.keypoints_m, equal_nan=True)
        assert fa.groundtruth.visible == fb.groundtruth.visible
    c = H.open_heldout(spec.replace("seed=5", "seed=6"))
    assert not np.array_equal(a.frame(7).depth, c.frame(7).depth)  # another seed: another sequence
    # a sequence is its seed's: the seed option only picks where in the split's seeds to start
    assert c.sequence_seeds[0] == a.sequence_seeds[1] == 2006
    assert np.array_equal(a.frame(17).depth, c.frame(7).depth)


def test_open_heldout_options():
    src = H.open_heldout("heldout_gestures:split=test,sequences=2,frames=15,noise=0,entry=0")
    assert (src.suite, src.split, len(src)) == ("gestures", "test", 30)
    assert src.plans[0].visible.all()  # entry=0: the hand is in view from the first frame
    with pytest.raises(InputError):
        H.open_heldout("heldout_gestures:suite=scenes")
    with pytest.raises(InputError):
        H.open_heldout("heldout:suite=gestures,bogus=1")
    with pytest.raises(InputError):
        H.open_heldout("heldout:suite=nope")
    assert H.open_heldout("heldout:suite=gestures,sequences=1,frames=5", frames=8).frames == 8


def test_each_sequence_starts_without_the_hand_then_it_enters():
    src = H.HeldoutSource("gestures", "dev", sequences=2, frames=40)
    for k, seq in enumerate(src.plans):
        n0 = int(np.argmax(seq.rendered))
        assert 3 <= n0 <= 6 and not seq.visible[:n0].any()
        assert seq.visible[n0 + 12:].all()
        assert not np.any(src.frame(k * 40).meta["label"] == LABEL_HAND)
        assert np.any(src.frame(k * 40 + 39).meta["label"] == LABEL_HAND)
        # the hand slides in: its keypoints move from out of view to in view
        assert seq.in_view[n0 - 1] == 0 and seq.in_view[-1] == 21


def test_gestures_are_distinct_and_the_thumb_reaches_its_targets():
    kps = {g: H.gesture_keypoints(H.gesture_params(g)) for g in H.GESTURE_NAMES}
    names = list(kps)
    for i in range(len(names)):
        for j in range(i + 1, len(names)):
            assert np.linalg.norm(kps[names[i]] - kps[names[j]], axis=1).max() > 0.015, (names[i], names[j])
    for g in ("pinch", "ok"):  # thumb and index tips touch
        assert np.linalg.norm(kps[g][4] - kps[g][8]) < 0.025
    assert np.linalg.norm(kps["spread"][4] - kps["spread"][8]) > 0.07
    tips = [8, 12, 16, 20]
    assert np.linalg.norm(kps["fist"][tips], axis=1).max() < 0.1  # curled back towards the palm
    assert np.linalg.norm(kps["spread"][tips], axis=1).min() > 0.14


def test_scene_face_is_skin_coloured_and_a_glove_is_outside_the_skin_box():
    src = H.HeldoutSource("scenes", "dev", sequences=1, frames=30, color="glove")  # seed offset 0: "front"
    assert src.plans[0].meta["layout"] == "front"
    fr = src.frame(29)
    lab = fr.meta["label"]
    skin = skin_mask(fr.color)
    assert fr.groundtruth.visible and np.count_nonzero(lab == LABEL_HAND) > 300
    assert skin[lab == LABEL_HEAD].mean() > 0.9
    assert skin[lab == LABEL_HAND].mean() < 0.05
    assert skin[lab == LABEL_BODY].mean() < 0.05


def test_no_hand_scene_frames_are_not_visible():
    src = H.HeldoutSource("scenes", "dev", sequences=1, frames=10, seed=3)  # seed 1003: the no-hand layout
    assert src.plans[0].meta["layout"] == "nohand"
    for i in (0, 9):
        fr = src.frame(i)
        assert fr.groundtruth.visible is False and fr.groundtruth.theta is None
        assert np.isnan(fr.groundtruth.keypoints_m).all()
        lab = fr.meta["label"]
        assert not np.any(lab == LABEL_HAND)
        assert np.count_nonzero(lab == LABEL_HEAD) > 500 and np.count_nonzero(lab == LABEL_BODY) > 5000


class _GroundTruthPlus1mm:
    """A stand-in tracker: the ground truth shifted by 1 mm, 'lost' where the hand is not visible."""

    def step(self, fr):
        gt = fr.groundtruth
        if not gt.visible:
            return HandState(fr.index, fr.t_ns, "lost", None, None)
        return HandState(fr.index, fr.t_ns, "tracking", gt.keypoints_m + [0.001, 0.0, 0.0], np.zeros(28))


def test_evaluation_handles_no_theta_and_frames_without_a_hand():
    from tracker.fit.evaluation import evaluate

    frames = [f for s in (H.HeldoutSource("scenes", "dev", sequences=1, frames=12, seed=3, noise=False),
                          H.HeldoutSource("gestures", "dev", sequences=1, frames=24, noise=False)) for f in s]
    result, records, _ = evaluate(frames, _GroundTruthPlus1mm())
    assert result["keypoint_error_mm"]["mean"] == pytest.approx(1.0)
    assert result["joint_angle_error_deg"]["mean"] is None
    assert result["tracking_fraction"] == 1.0
    assert sum(r.visible is False for r in records) >= 12 + 3


def test_tracker_runs_on_a_heldout_frame():
    from tracker.fit.tracker import HandTracker

    fr = H.HeldoutSource("gestures", "dev", sequences=1, frames=20).frame(19)
    st = HandTracker().step(fr)
    assert st.status in ("tracking", "lost", "init")


def test_a_left_hand_suite_is_the_right_one_mirrored():
    from dataclasses import replace

    right = H.HeldoutSource("scenes", "test", sequences=1, frames=12)
    left = H.HeldoutSource("scenes", "test", sequences=1, frames=12, side="left")
    for i in (0, 6, 11):
        fr, fl = right.frame(i), left.frame(i)
        assert np.array_equal(fl.depth, fr.depth[:, ::-1]) and np.array_equal(fl.color, fr.color[:, ::-1])
        assert np.array_equal(fl.meta["label"], fr.meta["label"][:, ::-1])
        kr, kl = fr.groundtruth.keypoints_m, fl.groundtruth.keypoints_m
        np.testing.assert_array_equal(kl, kr * [-1, 1, 1])
        assert fl.groundtruth.visible == fr.groundtruth.visible and fl.meta["side"] == "left"
        if fr.groundtruth.visible:
            # each keypoint lands on the mirrored pixel
            np.testing.assert_allclose(fl.intrinsics.project(kl)[:, 0], 639 - fr.intrinsics.project(kr)[:, 0],
                                       atol=1e-9)
            # the rotation takes the mirrored data frame to the mirrored camera frame: a proper
            # rotation whose z is still the hand's distal axis (wrist -> middle knuckle) and whose x
            # is still its palmar axis, with y (radial for the right hand) mirrored
            R, Rr = fl.meta["rotation"], fr.meta["rotation"]
            assert np.isclose(np.linalg.det(R), 1.0) and np.allclose(R.T @ R, np.eye(3))
            for Rs, kp in ((Rr, kr), (R, kl)):
                distal = (kp[9] - kp[0]) / np.linalg.norm(kp[9] - kp[0])
                assert Rs[:, 2] @ distal > 0.9
            np.testing.assert_allclose(R[:, 0], Rr[:, 0] * [-1, 1, 1], atol=1e-12)
            np.testing.assert_allclose(R[:, 1], -Rr[:, 1] * [-1, 1, 1], atol=1e-12)
    # a principal point off the centre is mirrored with the image
    intr = replace(H.KINECT_V1, cx=330.0)
    off = H.HeldoutSource("gestures", "dev", sequences=1, frames=30, side="left", intrinsics=intr)
    on = H.HeldoutSource("gestures", "dev", sequences=1, frames=30, intrinsics=intr)
    fl, fr = off.frame(25), on.frame(25)
    assert fl.intrinsics.cx == 639 - 330.0 and np.array_equal(fl.depth, fr.depth[:, ::-1])
    np.testing.assert_allclose(fl.intrinsics.project(fl.groundtruth.keypoints_m)[:, 0],
                               639 - fr.intrinsics.project(fr.groundtruth.keypoints_m)[:, 0], atol=1e-9)
    with pytest.raises(InputError):
        H.HeldoutSource("gestures", "dev", side="middle")
    assert H.open_heldout("heldout:suite=gestures,sequences=1,frames=2,side=left").side == "left"
