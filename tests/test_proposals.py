"""The table of initial poses (tracker.fit.proposals): its geometry, its look-up on renders, its
file's errors, and the shipped table."""
from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from tracker.camera import KINECT_V1
from tracker.errors import InputError
from tracker.fit.proposals import (DEFAULT_TABLE, VERSION, DescriptorConfig, ProposalTable, canonical_frame,
                                   describe, long_axis, pose_from_frame, pose_to_frame)
from tracker.fit.segmentation import HandSegmenter
from tracker.frame import Frame
from tracker.model.hand_model import N_POSE, HandModel, palm_centre
from tracker.model.postures import GESTURES


def test_a_pose_survives_the_trip_through_a_hand_frame():
    rng = np.random.default_rng(0)
    for _ in range(20):
        th = np.concatenate([rng.uniform(-0.3, 0.3, 3) + [0, 0, 0.7], Rotation.random(random_state=rng).as_rotvec(),
                             rng.uniform(-0.5, 0.5, 22)])
        fr = canonical_frame(rng.uniform(-0.2, 0.2, 3) + [0, 0, 0.7], rng.standard_normal(3))
        assert np.allclose(fr.R.T @ fr.R, np.eye(3)) and np.linalg.det(fr.R) > 0
        back = pose_from_frame(pose_to_frame(th, fr), fr)
        assert np.allclose(back[:3], th[:3]) and np.allclose(back[N_POSE:], th[N_POSE:])
        assert np.allclose(Rotation.from_rotvec(back[3:6]).as_matrix(), Rotation.from_rotvec(th[3:6]).as_matrix())


def test_the_descriptor_reads_depth_relative_to_the_palm_and_turns_with_the_axis():
    cfg = DescriptorConfig(grid=8, half=0.08, clip=0.05)
    origin = np.array([0.0, 0.0, 0.8])
    # a patch 4 cm in front of the palm centre's depth, off to +x
    xs, ys = np.meshgrid(np.linspace(0.01, 0.07, 20), np.linspace(-0.01, 0.01, 5))
    pts = np.stack([xs.ravel(), ys.ravel(), np.full(xs.size, 0.76)], axis=1)
    fr = canonical_frame(origin, np.array([1.0, 0.0, 0.0]))
    d = describe(pts, fr, cfg).reshape(8, 8)
    assert np.isclose(d.min(), -0.04, atol=1e-4) and np.isclose(d.max(), 0.05)
    assert (d[:, 4:] < 0).any() and not (d[:, :4] < 0).any()  # on the +x side only
    flipped = describe(pts, canonical_frame(origin, np.array([-1.0, 0.0, 0.0])), cfg).reshape(8, 8)
    assert np.array_equal(flipped, d[::-1, ::-1])  # the other direction of the axis: turned by 180°
    assert np.isclose(describe(pts + [0, 0, 0.5], fr, cfg).max(), 0.05)  # far behind: clipped


def _render(model, renderer, th, seed):
    r = renderer.render(th, np.random.default_rng(seed))
    return HandSegmenter()(Frame(0, r.depth, KINECT_V1, r.color))


def test_a_render_finds_its_own_pose_among_other_postures():
    """Look-up on renders of the model: each of three gestures, in a pose of its own, is found
    again (other sensor noise) before the other two in the same pose."""
    from tracker.sim.kinect_noise import KinectNoiseModel
    from tracker.sim.render import SyntheticKinect

    model = HandModel()
    renderer = SyntheticKinect(model, KINECT_V1, KinectNoiseModel(enabled=True))
    R = Rotation.from_euler("xyz", [180, 10, 80], degrees=True).as_rotvec()  # palm towards the camera
    entries = []
    names = ("open", "fist", "point")
    for name in names:
        th = np.concatenate([np.zeros(3), R, GESTURES[name]])
        th[0:3] = np.array([0.02, -0.01, 0.7]) - palm_centre(model.keypoints(th))
        s = _render(model, renderer, th, 1)
        assert s.status == "hand"
        fr = canonical_frame(s.palm_center, long_axis(s.points))
        entries.append((describe(s.points, fr), pose_to_frame(th, fr), th))
    table = ProposalTable(np.array([e[0] for e in entries]), np.array([e[1] for e in entries]), DescriptorConfig())
    for k, name in enumerate(names):
        th = entries[k][2]
        s = _render(model, renderer, th, 99)
        best = table.propose(s.points, s.palm_center, 1)[0]
        assert np.abs(best[N_POSE:] - th[N_POSE:]).max() < 1e-4, name  # the right posture
        assert np.linalg.norm(best[:3] - th[:3]) < 0.02, name  # and nearly the right place
        dR = Rotation.from_rotvec(best[3:6]).inv() * Rotation.from_rotvec(th[3:6])
        assert dR.magnitude() < np.radians(15), name


def test_a_table_file_that_is_missing_or_malformed_is_a_clear_error(tmp_path):
    with pytest.raises(InputError, match="not found.*make proposals"):
        ProposalTable.load(tmp_path / "none.npz")
    bad = tmp_path / "bad.npz"
    bad.write_bytes(b"not a zip")
    with pytest.raises(InputError, match="bad.npz: not an initial-pose table"):
        ProposalTable.load(bad)
    t = ProposalTable(np.zeros((3, 256)), np.zeros((3, 28)), DescriptorConfig())
    t.save(tmp_path / "t.npz")
    assert len(ProposalTable.load(tmp_path / "t.npz")) == 3
    np.savez(tmp_path / "v.npz", **{**dict(np.load(tmp_path / "t.npz")), "version": VERSION + 1})
    with pytest.raises(InputError, match="field 'version'"):
        ProposalTable.load(tmp_path / "v.npz")
    np.savez(tmp_path / "s.npz", **{**dict(np.load(tmp_path / "t.npz")), "poses": np.zeros((2, 28))})
    with pytest.raises(InputError, match="'descriptors'.*'poses'"):
        ProposalTable.load(tmp_path / "s.npz")
    np.savez(tmp_path / "w.npz", **{**dict(np.load(tmp_path / "t.npz")), "poses": np.zeros((3, 27))})
    with pytest.raises(InputError, match="w.npz: field 'poses' has 27 columns"):
        ProposalTable.load(tmp_path / "w.npz")
    np.savez(tmp_path / "side.npz", **{**dict(np.load(tmp_path / "t.npz")), "side": "up"})
    with pytest.raises(InputError, match="field 'side'"):
        ProposalTable.load(tmp_path / "side.npz")
    z = dict(np.load(tmp_path / "t.npz"))
    del z["grid"]
    np.savez(tmp_path / "g.npz", **z)
    with pytest.raises(InputError, match="no field 'grid'"):
        ProposalTable.load(tmp_path / "g.npz")
    cut = tmp_path / "cut.npz"
    cut.write_bytes(DEFAULT_TABLE.read_bytes()[:100_000])  # a copy cut short
    with pytest.raises(InputError, match="cut.npz: not an initial-pose table"):
        ProposalTable.load(cut)
    with pytest.raises(ValueError, match="init_proposals"):
        from tracker.fit.tracker import HandTracker, TrackerConfig

        HandTracker(config=TrackerConfig(init_proposals=-1))


def test_the_shipped_table_loads_and_was_built_by_this_builder():
    from tracker.sim.proposal_table import signature

    t = ProposalTable.load(DEFAULT_TABLE)
    assert t.side == "right" and len(t) >= 1000
    z = np.load(DEFAULT_TABLE)
    assert str(z["signature"]) == signature(int(z["renders"]), int(z["seed"]), t.config)


def test_a_left_hand_is_looked_up_as_its_mirror_image():
    """A table of right hands proposes for a left hand: the render of a left hand in a pose gets
    that pose back (the table holds the right hand's render of the mirrored scene)."""
    from tracker.sim.kinect_noise import KinectNoiseModel
    from tracker.sim.render import SyntheticKinect

    right, left = HandModel(side="right"), HandModel(side="left")
    F, S = np.diag([-1.0, 1.0, 1.0]), np.diag([1.0, -1.0, 1.0])
    th_l = np.concatenate([np.zeros(3), Rotation.from_euler("xyz", [170, -15, -70], degrees=True).as_rotvec(),
                           GESTURES["point"]])
    th_l[0:3] = np.array([-0.03, 0.0, 0.7]) - palm_centre(left.keypoints(th_l))
    # the mirrored scene: a right hand with R' = F R S, t' = F t
    th_r = th_l.copy()
    th_r[3:6] = Rotation.from_matrix(F @ Rotation.from_rotvec(th_l[3:6]).as_matrix() @ S).as_rotvec()
    th_r[0:3] = F @ th_l[0:3]
    assert np.allclose(right.keypoints(th_r), left.keypoints(th_l) @ F)
    s = _render(right, SyntheticKinect(right, KINECT_V1, KinectNoiseModel(enabled=True)), th_r, 1)
    fr = canonical_frame(s.palm_center, long_axis(s.points))
    table = ProposalTable(describe(s.points, fr)[None], pose_to_frame(th_r, fr)[None], DescriptorConfig())
    s_l = _render(left, SyntheticKinect(left, KINECT_V1, KinectNoiseModel(enabled=True)), th_l, 5)
    got = table.propose(s_l.points, s_l.palm_center, 1, side="left")[0]
    assert np.linalg.norm(left.keypoints(got) - left.keypoints(th_l), axis=1).mean() < 0.015


def test_a_negative_rerace_interval_is_an_error(caplog):
    from teleop.cli import main
    from tracker.fit.tracker import HandTracker, TrackerConfig

    assert main(["track", "synthetic:frames=2", "--rerace-every", "-1", "--out", "/dev/null"]) == 2
    assert "--rerace-every must be >= 0" in caplog.text
    with pytest.raises(ValueError, match="rerace_margin"):
        HandTracker(config=TrackerConfig(rerace_margin=1.0))
