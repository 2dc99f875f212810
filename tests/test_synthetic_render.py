import numpy as np
import pytest

from tracker.camera import KINECT_V1
from tracker.sim.source import RENDER_SHAPE, SyntheticSource
from tracker.model.hand_model import HandModel
from tracker.sim.kinect_noise import RAW_INVALID, KinectNoiseModel
from tracker.sim.motion import make_motion
from tracker.sim.render import LABEL_HAND, SyntheticKinect


@pytest.fixture(scope="module")
def source():
    return SyntheticSource(frames=40, seed=7, motion="gestures")


def test_groundtruth_keypoints_project_onto_the_hand(source):
    hits, total = 0, 0
    for i in range(0, 40, 4):
        fr = source.frame(i)
        r = source.renderer.render(fr.groundtruth.theta, np.random.default_rng(0))
        kp = fr.groundtruth.keypoints_m
        uv = np.rint(KINECT_V1.project(kp)).astype(int)
        for (u, v), p in zip(uv, kp):
            total += 1
            if r.label[v, u] != LABEL_HAND:
                continue  # hidden behind another finger
            # keypoints lie inside the finger: the surface is at most a finger's thickness in front
            dz = p[2] - r.true_depth[v, u]
            if -0.004 < dz < 0.03:
                hits += 1
    assert hits / total > 0.8


def test_render_shape_differs_from_tracker_default():
    a = HandModel().keypoints(np.zeros(28))
    b = HandModel(RENDER_SHAPE).keypoints(np.zeros(28))
    assert np.max(np.linalg.norm(a - b, axis=1)) > 0.005


@pytest.mark.parametrize("z", [0.6, 1.2])
def test_noise_statistics_match_the_model(z):
    nm = KinectNoiseModel()
    zt = np.full((480, 640), z)
    raw = nm.measure_raw(zt, np.ones_like(zt, dtype=bool), np.random.default_rng(1))
    depth = nm.raw_to_depth(raw)
    levels = np.unique(depth)
    steps = np.diff(levels)
    # the quantisation step is |a| z^2 (to first order) around z
    assert np.median(steps) == pytest.approx(nm.quantisation_step(z), rel=0.05)
    assert np.std(depth) == pytest.approx(nm.expected_std(z), rel=0.1)
    assert abs(np.mean(depth) - z) < 0.25 * nm.quantisation_step(z)
    # spread grows with the square of distance
    assert nm.expected_std(1.2) / nm.expected_std(0.6) == pytest.approx(4.0)


def test_no_depth_below_minimum_range_and_invalid_code():
    nm = KinectNoiseModel()
    zt = np.full((10, 10), 0.3)
    valid = nm.valid_mask(zt, np.ones_like(zt), None)
    assert not valid.any()
    raw = nm.measure_raw(zt, valid, np.random.default_rng(0))
    assert np.all(raw == RAW_INVALID) and np.all(nm.raw_to_depth(raw) == 0)


def test_projector_shadow_and_grazing_dropouts():
    sk = SyntheticKinect(HandModel())
    th = make_motion(1, seed=0, kind="gestures").theta[0]
    r = sk.render(th, np.random.default_rng(0))
    missing = (r.depth == 0) & np.isfinite(r.true_depth) & (r.true_depth > 0.5)
    assert missing.sum() > 500  # the shadow of hand and arm on the body and wall
    # the shadow falls on the side away from the projector (it sits to the right): left of the hand
    hand = r.label == LABEL_HAND
    cols = np.nonzero(hand.any(axis=0))[0]
    left = missing[:, : cols.mean().astype(int)].sum()
    right = missing[:, cols.mean().astype(int):].sum()
    assert left > right
    # noise off: every surface in range is measured
    sk0 = SyntheticKinect(HandModel(), noise=KinectNoiseModel(enabled=False))
    r0 = sk0.render(th, np.random.default_rng(0))
    inr = np.isfinite(r0.true_depth) & (r0.true_depth >= 0.45)
    assert np.all(r0.depth[inr] > 0)


def test_colour_is_skin_on_hand_only(source):
    fr = source.frame(0)
    r = source.renderer.render(fr.groundtruth.theta, np.random.default_rng(0))
    hand = r.color[r.label == LABEL_HAND].astype(float).mean(axis=0)
    assert hand[0] > hand[1] > hand[2]  # skin: red > green > blue


def test_frames_are_repeatable(source):
    a, b = source.frame(5), source.frame(5)
    np.testing.assert_array_equal(a.depth, b.depth)
    np.testing.assert_array_equal(a.color, b.color)
    c = SyntheticSource(frames=6, seed=7, motion="gestures").frame(5)
    np.testing.assert_array_equal(a.depth, c.depth)


def test_hand_leaves_and_returns():
    src = SyntheticSource(frames=30, seed=1, motion="gestures", exit_every=10, exit_frames=5)
    vis = src.motion_data.visible
    assert not vis[10:15].any() and vis[15:20].all()
    fr = src.frame(12)
    assert not fr.groundtruth.visible
