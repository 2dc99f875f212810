import json

import numpy as np
import pytest
import trimesh

from teleop.cli import main
from tracker.camera import KINECT_V1
from tracker.fit.correspondences import CapsuleSet, mesh_closest_points
from tracker.fit.energies import DataTerm, NormalEquations
from tracker.fit.evaluation import evaluate, recovery_frames
from tracker.frame import Frame
from tracker.sim.source import SyntheticSource
from tracker.model.hand_mesh import build_hand_mesh
from tracker.model.hand_model import N_PARAMS, HandModel
from tracker.model.postures import GESTURES
from tracker.sim.motion import base_orientation
from tracker.model.rotations import log_so3
from tracker.fit.solver import DampedLeastSquares, SolverConfig
from tracker.fit.tracker import HandTracker

from .test_hand_model import random_theta


def _posed(model, gesture="relaxed", z=0.6):
    th = np.zeros(N_PARAMS)
    th[0:3] = (0.0, 0.0, z)
    th[3:6] = log_so3(base_orientation())
    th[6:] = GESTURES[gesture]
    return model.clamp(th)


def test_jacobian_along_and_to_local(rng):
    for side in ("right", "left"):
        m = HandModel(side=side)
        for _ in range(5):
            pose = m.forward(random_theta(m, rng))
            b = rng.integers(0, 17, 50)
            loc = rng.normal(0, 0.02, (50, 3))
            d = rng.normal(0, 1, (50, 3))
            np.testing.assert_allclose(m.jacobian_along(pose, b, loc, d),
                                       np.einsum("ni,nik->nk", d, m.jacobian(pose, b, loc)), atol=1e-12)
            np.testing.assert_allclose(m.to_local(pose, b, m.points(pose, b, loc)), loc, atol=1e-12)


def test_exact_closest_points_on_simple_meshes():
    sphere = trimesh.creation.icosphere(subdivisions=5, radius=0.1)
    pts = np.array([[0.3, 0, 0], [0, -0.25, 0], [0.02, 0.01, 0.0]])
    cp, d = mesh_closest_points(sphere.vertices, sphere.faces, pts)
    np.testing.assert_allclose(d, [0.2, 0.15, 0.1 - np.linalg.norm([0.02, 0.01])], atol=2e-4)
    box = trimesh.creation.box(extents=(1, 1, 1))
    cp, d = mesh_closest_points(box.vertices, box.faces, np.array([[2.0, 0.2, 0.1], [0.1, 0.1, 0.9]]))
    np.testing.assert_allclose(cp, [[0.5, 0.2, 0.1], [0.1, 0.1, 0.5]], atol=1e-6)
    np.testing.assert_allclose(d, [1.5, 0.4], atol=1e-6)


def test_round_cone_closest_points_are_exact_for_a_capsule():
    m = HandModel()
    cs = CapsuleSet(m)
    pose = m.forward(_posed(m, "open"))
    A, B = cs.posed(pose)
    rng = np.random.default_rng(3)
    P = (A[8] + B[8]) / 2 + rng.normal(0, 0.03, (200, 3))
    c = cs.closest(pose, P, front_only=False)
    # the distance field of the union of round cones is the minimum over cones (checked by brute force)
    from tracker.model.hand_mesh import round_cone_sdf
    sd = np.min([round_cone_sdf(P, A[i], B[i], cs.r0[i], cs.r1[i]) for i in range(len(A))], axis=0)
    np.testing.assert_allclose(c.distance, sd, atol=1e-12)
    # outside points: the matched point is on the surface, at that distance, along the normal
    out = c.distance > 0
    np.testing.assert_allclose(np.linalg.norm(P[out] - c.model_points[out], axis=1), c.distance[out], atol=1e-12)
    np.testing.assert_allclose(P[out], c.model_points[out] + c.distance[out, None] * c.normals[out], atol=1e-12)


def test_round_cones_depart_little_from_the_exact_mesh():
    m = HandModel()
    cs = CapsuleSet(m)
    pose = m.forward(_posed(m, "relaxed"))
    mesh = build_hand_mesh(m)
    V = mesh.rigid(pose)
    rng = np.random.default_rng(0)
    P = V[rng.choice(len(V), 400, replace=False)] + rng.normal(0, 0.008, (400, 3))
    _, d_exact = mesh_closest_points(V, mesh.faces, P)
    d_caps = np.abs(cs.closest(pose, P, front_only=False).distance)
    diff = np.abs(d_exact - d_caps) * 1000
    assert np.median(diff) < 0.5 and np.percentile(diff, 95) < 2.5, (np.median(diff), np.percentile(diff, 95))


def test_back_faces_are_not_matched():
    m = HandModel()
    cs = CapsuleSet(m)
    pose = m.forward(_posed(m, "open"))
    A, B = cs.posed(pose)
    behind = (A[9] + B[9]) / 2 + np.array([0, 0, 0.03])  # behind the middle finger, seen from the camera
    c = cs.closest(pose, behind[None])
    n = c.normals[0]
    assert c.valid[0]
    # the matched point faces the camera or lies on the rim, never on the far side
    sp = c.model_points[0]
    c_all = cs.closest(pose, behind[None], front_only=False)
    assert c_all.normals[0] @ c_all.model_points[0] > 0  # the plain closest point is a back face
    assert sp[2] < c_all.model_points[0][2]
    assert np.isfinite(n).all()


def _surface_points(model, theta, step=8):
    mesh = build_hand_mesh(model)
    V = mesh.rigid(model.forward(theta))
    tm = trimesh.Trimesh(V, mesh.faces, process=False)
    vis = np.einsum("ij,ij->i", tm.vertex_normals, V) < 0
    return V[vis][::step]


def test_dls_step_decreases_the_error():
    m = HandModel()
    gt = _posed(m, "open")
    P = _surface_points(m, gt)
    start = gt.copy()
    start[6:] = GESTURES["relaxed"]
    start[0:3] += (0.005, -0.004, 0.006)
    solver = DampedLeastSquares(m, SolverConfig(iterations=1))
    data = DataTerm(P, CapsuleSet(m))
    E0 = solver.energy(start, [data])
    res = solver.solve(start, [data])
    assert res.energy < 0.5 * E0 and res.iterations == 1
    res = DampedLeastSquares(m, SolverConfig(iterations=40)).solve(start, [DataTerm(P, CapsuleSet(m))])
    err = np.linalg.norm(m.keypoints(res.theta) - m.keypoints(gt), axis=1).mean()
    assert err < 1e-3
    assert all(b < a for a, b in zip(res.energies, res.energies[1:]))


class _Overshoot:
    """A quadratic energy whose Jacobian is reported 4x too small: the Gauss-Newton step overshoots."""

    def __init__(self, target):
        self.target = target

    def energy(self, model, pose, theta):
        return float(np.sum((self.target - theta) ** 2))

    def accumulate(self, model, pose, theta, ne: NormalEquations):
        # residual r = target - θ with true Jacobian I; reported as I/4, so the step is 4 r
        ne.add(0.25 * np.eye(N_PARAMS), self.target - theta, 1.0)


def test_step_halving_kicks_in_on_an_overshooting_step():
    m = HandModel()
    target = _posed(m, "relaxed")
    start = target.copy()
    start[6:] += 0.1
    start[0:3] += 0.02
    res = DampedLeastSquares(m, SolverConfig(iterations=1, damping_posture=0.0)).solve(start, [_Overshoot(target)])
    # 4 r raises the energy 9-fold, 2 r keeps it, r reaches the minimum: two halvings
    assert res.halvings == 2 and res.iterations == 1
    assert res.energy < 1e-20
    np.testing.assert_allclose(res.theta, target, atol=1e-12)


def test_tracking_a_short_sequence_converges():
    src = SyntheticSource(frames=45, seed=5, motion="gestures")
    summary, records, states = evaluate(src, HandTracker(), keep_states=True)
    assert records[0].status == "init"
    assert summary["tracking_fraction"] > 0.95
    assert summary["keypoint_error_mm"]["mean"] < 6.0, summary
    m = HandModel()
    assert all(m.within_limits(s.theta) for s in states if s.theta is not None)


def test_loss_and_recovery():
    src = SyntheticSource(frames=60, seed=2, motion="gestures", exit_every=25, exit_frames=6)
    summary, records, _ = evaluate(src, HandTracker())
    away = [r for r in records if r.visible is False]
    assert away and all(r.status == "lost" for r in away)
    rec = recovery_frames(records)
    assert rec and max(rec) <= 3
    assert summary["tracking_fraction"] > 0.9


def test_the_initialisation_race_finds_what_refining_every_candidate_finds():
    """The race (many candidates a few iterations, then fewer with more) lands where refining
    twice as many candidates twice as long does, within a millimetre or two, and as close to the truth."""
    from tracker.fit.tracker import TrackerConfig

    for seed in (0, 4, 9):
        fr = next(iter(SyntheticSource(frames=1, seed=seed, motion="mixed")))
        out = {}
        for name, race in (("race", TrackerConfig().init_race), ("wide", ((16, 8), (8, 12), (4, 16)))):
            st = HandTracker(config=TrackerConfig(init_race=race)).step(fr)
            assert st.status == "init", (seed, name, st.reason)
            out[name] = st.keypoints_m
        gt = fr.groundtruth.keypoints_m
        err = {k: np.linalg.norm(v - gt, axis=1).mean() for k, v in out.items()}
        assert np.linalg.norm(out["race"] - out["wide"], axis=1).mean() < 0.002, (seed, err)
        assert err["race"] < 0.01 and err["race"] <= err["wide"] + 0.001, (seed, err)


def test_frames_without_a_usable_hand_are_a_status():
    tr = HandTracker()
    empty = Frame(0, np.zeros((480, 640), dtype=np.float32), KINECT_V1)
    nan = Frame(1, np.full((480, 640), np.nan, dtype=np.float32), KINECT_V1)
    few = np.zeros((480, 640), dtype=np.float32)
    few[200:204, 300:304] = 0.6
    for fr in (empty, nan, Frame(2, few, KINECT_V1)):
        st = tr.step(fr)
        assert st.status == "lost" and st.reason
        js = st.to_json()
        assert js["keypoints_m"] is None and js["status"] == "lost"


def test_track_cli_writes_the_hand_state_contract(tmp_path, capsys):
    out = tmp_path / "s.jsonl"
    assert main(["track", "synthetic:frames=5,seed=1,motion=gestures", "--out", str(out)]) == 0
    lines = [json.loads(x) for x in out.read_text().splitlines()]
    assert len(lines) == 5
    for rec in lines:
        assert set(rec) >= {"frame", "t_ns", "status", "keypoints_m", "theta", "alpha", "residual_mm", "iterations", "ms"}
        assert rec["status"] in ("tracking", "lost", "init")
        assert len(rec["keypoints_m"]) == 21 and len(rec["theta"]) == 28
    assert lines[0]["status"] == "init" and lines[-1]["status"] == "tracking"


def test_eval_cli_json_contract(tmp_path, capsys):
    assert main(["eval", "synthetic:frames=8,seed=1,motion=gestures", "--json", "--plot", str(tmp_path / "e.png")]) == 0
    out = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    for key in ("frames", "keypoint_error_mm", "fingertip_error_mm", "joint_angle_error_deg", "tracking_fraction",
                "ms_per_frame", "fps"):
        assert key in out
    assert set(out["keypoint_error_mm"]) == {"mean", "p95"} and set(out["ms_per_frame"]) == {"median", "p95"}
    assert (tmp_path / "e.png").stat().st_size > 10000


def test_initial_hypotheses_for_a_hand_pointing_at_the_camera_are_finite():
    """A long blob along the view ray (fingers towards the camera, not compact): every hypothesis
    is a valid pose (the roll's reference axis once came out as 0/0 there and crashed the fit)."""
    tr = HandTracker()
    z = np.linspace(0.55, 0.70, 200)  # four lines of points along the optical axis
    pts = np.concatenate([np.stack([np.full(200, d), np.zeros(200), z], 1) for d in (-0.005, 0.005)]
                         + [np.stack([np.zeros(200), np.full(200, d), z], 1) for d in (-0.004, 0.004)])
    hyps = tr._hypotheses(pts, np.array([0.0, 0.0, 0.55]))
    assert hyps and all(np.all(np.isfinite(h)) for h in hyps)


def _scale_after(shape, frames=60, seed=3):
    """The tracker's size calibration after tracking, from the true start, a hand of ``shape``."""
    from tracker.sim.render import SyntheticKinect

    src = SyntheticSource(frames=frames, seed=seed, motion="gestures", shape="default")
    src.model = HandModel(shape)
    src.renderer = SyntheticKinect(src.model, src.intrinsics, src.renderer.noise)
    tr = HandTracker()
    first = src.frame(0)
    tr.theta, tr.tracking = first.groundtruth.theta.copy(), True
    for fr in src:
        tr.step(fr)
    return tr.scale


@pytest.mark.parametrize("true_scale", [0.9, 1.12])
def test_size_calibration_moves_towards_the_hands_size(true_scale):
    from tracker.model.hand_model import HandShape

    s = _scale_after(HandShape().variant(scale=true_scale))
    assert abs(s - true_scale) < abs(1.0 - true_scale) / 2, s  # at least half way there
    assert abs(s - true_scale) < 0.05, s


def test_size_calibration_holds_on_another_renderers_hands():
    """Held-out hands (capsules around real keypoints, not the model's surface): tracked from the
    true start, the size settles near the hand's own (its wrist to middle-knuckle length against
    the model's). The residuals along the normals, mostly depth, had run it to 1.25 on the first
    hand here (1.04) and to 1.09 on the second (0.91)."""
    from tests.conftest import shared_or_skip
    from tracker.fit.keypoint_fit import fit_keypoints
    from tracker.sim.heldout import HeldoutSource

    shared_or_skip("data", "postures", "mediapipe_right_hand_621.npy")
    kp0 = HandModel().keypoints(np.zeros(N_PARAMS))
    src = HeldoutSource(suite="motion", split="dev", sequences=5)
    by_seq = {}
    for fr in src:
        by_seq.setdefault(fr.meta["sequence"], []).append(fr)
    for seq in (3, 4):
        frames = [f for f in by_seq[seq] if f.groundtruth is not None and f.groundtruth.visible
                  and not f.meta.get("entering")]
        kps = np.array([f.groundtruth.keypoints_m for f in frames])
        true_scale = np.median(np.linalg.norm(kps[:, 9] - kps[:, 0], axis=1)) / np.linalg.norm(kp0[9] - kp0[0])
        tr = HandTracker()
        tr.theta, tr.tracking = tr.model.clamp(fit_keypoints(kps[:1]).theta[0]), True
        for fr in frames:
            tr.step(fr)
        assert abs(tr.scale - true_scale) < 0.12, (seq, tr.scale, true_scale)  # measured: 0.00, 0.09
        assert abs(tr.scale - true_scale) < abs(1.25 - true_scale) / 2, (seq, tr.scale, true_scale)
    # (that the size moves at all, towards a hand's own, is the synthetic tests' above: here a
    # scale held at 1 would pass too)


def test_size_calibration_does_not_creep_over_re_initialisations():
    """The hand leaves the view and comes back, four times: each return initialises afresh, but
    the size is the sequence's, calibrated once (each fresh window had started from the last
    one's drift: 1.04 -> 1.10 -> 1.14 -> 1.21). ``reset()`` starts it again at 1."""
    import dataclasses

    from tests.conftest import shared_or_skip
    from tracker.sim.heldout import HeldoutSource

    shared_or_skip("data", "postures", "mediapipe_right_hand_621.npy")
    src = HeldoutSource(suite="motion", split="dev", sequences=4)
    frames = [f for f in src if f.meta["sequence"] == 3]
    blank = [dataclasses.replace(frames[0], depth=np.zeros_like(frames[0].depth), color=None, groundtruth=None)] * 3
    tr = HandTracker()
    after = []
    for _ in range(4):
        for fr in frames + blank:
            tr.step(fr)
        after.append(tr.scale)
    assert max(after) - min(after) < 0.01, after
    tr.reset()
    assert tr.scale == 1.0 and tr.model.shape.scale == tr.base_shape.scale


@pytest.mark.parametrize("field, value", [("init_race", ()), ("init_race", ((0, 4),)), ("init_rolls", 0),
                                          ("init_compact", -1.0), ("explained_fraction", 0.0),
                                          ("init_race", ((2.5, 4),)), ("iterations", True),
                                          ("lost_outlier_fraction", 1.5), ("palm_offset", -0.1),
                                          ("scale_range", (1.1, 1.25)), ("init_gestures", ("wave",)),
                                          ("max_points", 0), ("side", "both"), ("init_proposals", 2.5),
                                          ("init_proposal_slots", -1), ("rerace_every", True), ("idle_pieces", -1),
                                          ("rerace_margin", 1.0), ("predict_gain", -0.5),
                                          ("predict_gap_s", 0.0), ("init_border_px", 2.5),
                                          ("predict_max_m", -0.1), ("predict_max_rad", float("nan")),
                                          ("init_forearm_length", -0.2), ("init_forearm_length", 0.03),
                                          ("init_forearm_length", float("inf")), ("init_forearm_length", True),
                                          ("init_end_shift", -0.01), ("init_end_shift", float("inf")),
                                          ("init_end_shift", True), ("init_axis_offset", -0.1),
                                          ("init_axis_offset", float("nan"))])
def test_a_setting_the_tracker_cannot_work_with_is_refused_by_name(field, value):
    from tracker.fit.tracker import TrackerConfig

    from tracker.errors import InputError

    with pytest.raises(InputError, match=f"TrackerConfig.{field} must be"):
        HandTracker(config=TrackerConfig(**{field: value}))


def test_numpy_integers_and_a_zero_compactness_are_settings_it_takes():
    from tracker.fit.tracker import TrackerConfig

    HandTracker(config=TrackerConfig(iterations=np.int64(3), init_race=((np.int64(4), 3), (2, 5)), init_compact=0.0))


def test_the_command_line_names_a_bad_tracker_setting(tmp_path, caplog):
    assert main(["track", "synthetic:frames=2", "--out", str(tmp_path / "t.jsonl"), "--iterations", "-1"]) != 0
    assert "TrackerConfig.iterations must be an integer >= 0" in caplog.text


def test_a_fit_moved_on_by_the_estimates_motion_moves_rigidly():
    """``moved_on``: the deferred search's winner, found on an older frame, moved by the root's
    rigid motion of the estimate since then: its keypoints move by exactly that motion, its
    posture stays; no motion leaves it where it was."""
    from tracker.fit.tracker import moved_on
    from tracker.model.rotations import exp_so3, log_so3

    model = HandTracker().model
    rng = np.random.default_rng(4)

    def pose(t, r):
        th = np.zeros(28)
        th[0:3], th[3:6] = t, r
        th[6:] = rng.uniform(model.lower[6:], model.upper[6:]) * 0.5
        return th

    then = pose([0.02, -0.05, 0.7], [0.3, -1.1, 0.4])
    winner = pose([0.03, -0.04, 0.72], [2.6, 0.2, -0.5])
    R_d, t_d = exp_so3(np.array([0.2, 0.5, -0.3])), np.array([0.04, 0.01, -0.06])
    now = then.copy()
    now[3:6] = log_so3(R_d @ exp_so3(then[3:6]))
    now[0:3] = R_d @ then[0:3] + t_d
    moved = moved_on(winner, then, now)
    np.testing.assert_allclose(model.keypoints(moved), model.keypoints(winner) @ R_d.T + t_d, atol=1e-9)
    assert np.array_equal(moved[6:], winner[6:])
    np.testing.assert_allclose(moved_on(winner, then, then), winner, atol=1e-12)
