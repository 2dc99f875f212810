"""The compiled per-frame kernels against plain numpy / scipy references, at random inputs."""
import numpy as np
import pytest
from scipy import ndimage
from scipy.spatial import cKDTree

from tracker.camera import KINECT_V1
from tracker.fit.correspondences import CapsuleSet
from tracker.fit.energies import CollisionTerm, Silhouette, SilhouetteTerm
from tracker.frame import Frame
from tracker.sim.source import SyntheticSource
from tracker.model.hand_model import HandModel, HandShape
from tracker.fit.segmentation import SegmentationConfig, skin_mask, window_candidates
from tracker.fit.solver import DampedLeastSquares

from .test_hand_model import random_theta


@pytest.mark.parametrize("side", ["right", "left"])
def test_closest_points_carry_their_bone_frame_coordinates(side, rng):
    m = HandModel(side=side)
    cs = CapsuleSet(m)
    for _ in range(5):
        pose = m.forward(random_theta(m, rng))
        P = pose.t + rng.normal(0, 0.06, (300, 3))
        for front_only in (True, False):
            c = cs.closest(pose, P, front_only=front_only)
            np.testing.assert_allclose(m.points(pose, c.bones[c.valid], c.local[c.valid]), c.model_points[c.valid],
                                       atol=1e-12)


@pytest.mark.parametrize("front_only", [True, False])
def test_cones_beyond_the_best_match_are_skipped_without_changing_it(front_only, rng):
    """``closest_on_cones`` skips a cone whose bounding sphere lies beyond the best match so far:
    the same match, bit for bit, as the pass that skips none (bounding spheres too large to skip
    anything, the same compiled function); of two identical cones (an exact tie) the lower index
    wins; and the compiled pass over all the points (``CapsuleSet.closest``) gives those matches."""
    from tracker.fit.correspondences import closest_on_cones, cone_terms

    m = HandModel()
    cs = CapsuleSet(m)
    o = np.zeros(3)
    for _ in range(3):
        pose = m.forward(random_theta(m, rng))
        A, B = (np.array(x) for x in cs.posed(pose))
        r0, r1 = cs.r0.copy(), cs.r1.copy()
        # an exact copy of cone 7 at the end: every point nearest to it ties
        A2, B2, r02, r12 = (np.concatenate([x, x[7:8]]) for x in (A, B, r0, r1))
        P = np.concatenate([pose.t + rng.normal(0, 0.05, (150, 3)), pose.t + rng.normal(0, 0.3, (50, 3))])
        U, Ls, slope, dr, mid, reach = cone_terms(A2, B2, r02, r12)
        skipped = 0
        for p in P:
            got = closest_on_cones(p[0], p[1], p[2], A2, U, Ls, slope, dr, mid, reach, r02, o, front_only)
            plain = closest_on_cones(p[0], p[1], p[2], A2, U, Ls, slope, dr, mid, np.full_like(reach, 1e6), r02, o,
                                     front_only)
            assert got == plain and got[1] != len(A2) - 1
            skipped += int(np.sum(np.linalg.norm(p - mid, axis=1) - reach > got[0] + 1e-9))
        assert skipped > 2 * len(P)  # the bound does skip cones
        U, Ls, slope, dr, mid, reach = cone_terms(A, B, r0, r1)
        want = [closest_on_cones(p[0], p[1], p[2], A, U, Ls, slope, dr, mid, reach, r0, o, front_only) for p in P]
        c = cs.closest(pose, P, front_only=front_only)
        assert np.array_equal(np.where(c.valid, c.bones, -1), [cs.bone[w[1]] if w[1] >= 0 else -1 for w in want])
        np.testing.assert_allclose(c.distance, [w[0] for w in want], rtol=0, atol=1e-12)


def test_posed_end_points_are_shared_per_pose_and_read_only(rng):
    m = HandModel()
    cs = CapsuleSet(m)
    pose = m.forward(random_theta(m, rng))
    A, B = cs.posed(pose)
    np.testing.assert_allclose(A, m.points(pose, cs.bone, cs.p0), atol=1e-15)
    np.testing.assert_allclose(B, m.points(pose, cs.bone, cs.p1), atol=1e-15)
    assert cs.posed(pose)[0] is A and not A.flags.writeable
    other = m.forward(random_theta(m, rng))
    assert not np.allclose(cs.posed(other)[0], A)


def test_a_longer_forearm_reaches_back_along_the_arm_and_changes_nothing_else():
    """``CapsuleSet(model, forearm_length)``: the forearm's round cone runs that far back from the
    wrist (at the model's scale); the other cones are the model's. A point on the arm 15 cm back
    is on its surface there, and 4 cm or more off the stub's end."""
    m = HandModel(HandShape(scale=1.1))
    stub, long = CapsuleSet(m), CapsuleSet(m, forearm_length=0.2)
    assert stub.bone[0] == 0 and long.bone[0] == 0
    np.testing.assert_allclose(long.p0[0], [-0.22, 0.0, 0.0])
    np.testing.assert_allclose(long.p0[1:], stub.p0[1:])
    np.testing.assert_allclose(long.p1, stub.p1)
    np.testing.assert_allclose(long.r0, stub.r0)
    np.testing.assert_allclose(long.r1, stub.r1)
    pose = m.forward(np.zeros(len(m.lower)))
    r = stub.r0[0]
    p = (pose.M @ np.array([-0.15, 0.0, -r]) + pose.t)[None]  # on the arm's surface
    d_long = long.distances(pose, p)[0]
    d_stub = stub.distances(pose, p)[0]
    assert abs(d_long) < 0.002, d_long
    assert d_stub > 0.04, d_stub
    with pytest.raises(ValueError, match="forearm_length"):
        CapsuleSet(m, forearm_length=0.0)


def _random_mask(rng, h=70, w=90):
    m = ndimage.binary_opening(rng.random((h, w)) < 0.6, iterations=2)
    m[:, :3] = False  # partly open to the window's edge, partly not
    return m


def test_silhouette_residuals_match_a_kd_tree_over_the_boundary(rng):
    for _ in range(10):
        mask = _random_mask(rng)
        u0, v0 = int(rng.integers(0, 300)), int(rng.integers(0, 200))
        sil = Silhouette(mask, u0, v0)
        # reference boundary: mask pixels with a 4-neighbour outside (the window's edge is outside)
        padded = np.pad(mask, 1)
        inner = ndimage.binary_erosion(padded, structure=ndimage.generate_binary_structure(2, 1))[1:-1, 1:-1]
        vs, us = np.nonzero(mask & ~inner)
        ref = np.stack([us + u0, vs + v0], axis=1).astype(float)
        assert sorted(map(tuple, sil.pix)) == sorted(map(tuple, ref))
        # points in front of the camera that project over and around the window
        n = 200
        z = rng.uniform(0.4, 1.0, n)
        u = rng.uniform(u0 - 20, u0 + mask.shape[1] + 20, n)
        v = rng.uniform(v0 - 20, v0 + mask.shape[0] + 20, n)
        # and some at whole and half pixels, where two boundary pixels can be exactly as near
        u[:60], v[:60] = np.round(u[:60] * 2) / 2, np.round(v[:60] * 2) / 2
        intr = KINECT_V1
        p = np.stack([(u - intr.cx) / intr.fx * z, (v - intr.cy) / intr.fy * z, z], axis=1)
        m = HandModel()
        term = SilhouetteTerm(sil, CapsuleSet(m), intr)
        term.bones = np.zeros(n, dtype=np.int64)
        # a pose whose bone 0 is the camera frame: the samples are the points themselves
        pose = m.forward(np.zeros(28))
        term.local = (p - pose.t) @ pose.M @ pose.root_frames[0, :3, :3]
        _, zz, eu, ev, out = term._residuals(m, pose)
        uu, vv = intr.fx * p[:, 0] / z + intr.cx, intr.fy * p[:, 1] / z + intr.cy
        ui, vi = np.rint(uu).astype(int) - u0, np.rint(vv).astype(int) - v0
        ok = (ui >= 0) & (ui < mask.shape[1]) & (vi >= 0) & (vi < mask.shape[0])
        inside = np.zeros(n, bool)
        inside[ok] = mask[vi[ok], ui[ok]]
        np.testing.assert_array_equal(out, ~inside)
        dist, _ = cKDTree(ref).query(np.stack([uu, vv], axis=1))
        np.testing.assert_allclose(np.hypot(eu * intr.fx / zz, ev * intr.fy / zz)[out], dist[out], atol=1e-9)
        assert np.all(eu[~out] == 0) and np.all(ev[~out] == 0)
        # the search out from the query's row picks the same pixel as a pass over all of them,
        # of equals the first: the same offsets bit for bit
        pu, pv = sil.pix[:, 0], sil.pix[:, 1]
        for i in np.nonzero(out)[0]:
            qu = intr.fx * p[i, 0] / zz[i] + intr.cx
            qv = intr.fy * p[i, 1] / zz[i] + intr.cy
            k = int(np.argmin((pu - qu) * (pu - qu) + (pv - qv) * (pv - qv)))
            assert eu[i] == (pu[k] - qu) * zz[i] / intr.fx and ev[i] == (pv[k] - qv) * zz[i] / intr.fy


def test_window_candidates_match_the_numpy_cut(rng):
    fr = next(iter(SyntheticSource(frames=1, seed=0)))
    colour = fr.color.copy()
    colour[::3] = rng.integers(0, 256, colour[::3].shape, dtype=np.uint8)  # every kind of colour
    depth = fr.depth.copy()
    depth[5, :] = np.nan
    frame = Frame(fr.index, depth, fr.intrinsics, colour, fr.t_ns)
    cfg = SegmentationConfig(use_color=True)  # the colour cut is what is compared
    for (v0, v1, u0, u1, lo, hi) in [(0, 480, 0, 640, 0.35, 1.15), (100, 300, 200, 420, 0.5, 0.7), (3, 9, 0, 640, 0.0, 9.0)]:
        mask, vs, us = window_candidates(frame, v0, v1, u0, u1, lo, hi, cfg)
        d = depth[v0:v1, u0:u1]
        ref = (d >= lo) & (d <= hi) & skin_mask(colour[v0:v1, u0:u1], cfg.cr_range, cfg.cb_range)
        np.testing.assert_array_equal(mask, ref)
        rv, ru = np.nonzero(ref)
        np.testing.assert_array_equal(vs, rv)
        np.testing.assert_array_equal(us, ru)
    no_colour = Frame(fr.index, depth, fr.intrinsics, None, fr.t_ns)
    mask, _, _ = window_candidates(no_colour, 0, 480, 0, 640, 0.35, 1.15, cfg)
    np.testing.assert_array_equal(mask, (depth >= 0.35) & (depth <= 1.15))


def _segment_distance(a0, a1, b0, b1, n=801):
    s = np.linspace(0, 1, n)
    pa = a0 + s[:, None] * (a1 - a0)
    d, j = cKDTree(b0 + s[:, None] * (b1 - b0)).query(pa)
    i = int(np.argmin(d))
    return d[i], s[i], s[j[i]]


def test_collision_penetrations_match_densely_sampled_axes(rng):
    m = HandModel()
    cs = CapsuleSet(m)
    term = CollisionTerm(cs, tolerance=0.0)
    for _ in range(3):
        pose = m.forward(random_theta(m, rng))
        pa, pb, u, pen, _ = term._penetration(m, pose)
        A, B = cs.posed(pose)
        for k in rng.choice(len(term.ia), 15, replace=False):
            i, j = term.ia[k], term.ib[k]
            d, s, t = _segment_distance(A[i], B[i], A[j], B[j])
            assert np.linalg.norm(pa[k] - pb[k]) <= d + 1e-9  # the exact minimum is no larger
            assert np.linalg.norm(pa[k] - pb[k]) >= d - 2e-4  # ... and the samples are 1/800 apart
            ra = cs.r0[i] + np.linalg.norm(pa[k] - A[i]) / np.linalg.norm(B[i] - A[i]) * (cs.r1[i] - cs.r0[i])
            rb = cs.r0[j] + np.linalg.norm(pb[k] - A[j]) / np.linalg.norm(B[j] - A[j]) * (cs.r1[j] - cs.r0[j])
            np.testing.assert_allclose(pen[k], ra + rb - np.linalg.norm(pa[k] - pb[k]), atol=1e-12)
            np.testing.assert_allclose(u[k], (pa[k] - pb[k]) / np.linalg.norm(pa[k] - pb[k]), atol=1e-12)


def test_a_solve_given_its_start_energy_is_the_same_solve(rng):
    from tracker.fit.tracker import HandTracker

    frames = list(SyntheticSource(frames=3, seed=1))
    tr = HandTracker()
    tr.step(frames[0])
    pts, sil, _ = tr._points_near_estimate(frames[1], tr.theta)
    from tracker.fit.energies import DataTerm

    data = DataTerm(pts, tr.capsules, point_weight=0.0)
    terms = tr._terms(data, sil, frames[1].intrinsics, tr.theta)
    solver: DampedLeastSquares = tr.solver
    plain = solver.solve(tr.theta, terms, iterations=3)
    e0 = solver.energy(tr.theta, terms)
    given = solver.solve(tr.theta, terms, iterations=3, energy0=e0)
    np.testing.assert_array_equal(plain.theta, given.theta)
    assert plain.energies == given.energies


def test_data_term_huber_loss_and_weights_match_numpy(rng):
    from tracker.fit.energies import DataTerm

    m = HandModel()
    cs = CapsuleSet(m)
    pose = m.forward(random_theta(m, rng))
    P = pose.t + rng.normal(0, 0.05, (400, 3))  # near and far points: both sides of the Huber knee
    data = DataTerm(P, cs, huber=0.01)
    E = data.energy(m, pose, pose.theta)
    c = cs.closest(pose, P)
    a = np.abs(np.where(c.valid, c.distance, 0.0))
    assert (a > 0.01).any() and (a[c.valid] <= 0.01).any()
    rho = np.where(a <= 0.01, a * a, 2 * 0.01 * a - 0.01 ** 2)
    np.testing.assert_allclose(E, data.weight * np.sum(np.where(c.valid, rho, 0.0)), rtol=1e-12)
    w = np.where(c.valid, np.where(a <= 0.01, 1.0, 0.01 / np.maximum(a, 1e-12)), 0.0)
    np.testing.assert_allclose(data.robust_weights(data.corr), w, rtol=1e-12)
    np.testing.assert_allclose(data.robust_weights(c), w, rtol=1e-12)  # a match it did not make itself


def _rigid_icp_reference(model, capsules, theta, points, iterations, huber):
    """One hypothesis at a time, through the per-frame matching and Horn's fit in numpy."""
    from tracker.fit.energies import DataTerm
    from tracker.fit.horn import horn_rigid_fit
    from tracker.model.rotations import exp_so3, log_so3

    data = DataTerm(points, capsules, huber=huber)
    theta = theta.copy()
    for _ in range(iterations):
        corr = data.update(model.forward(theta))
        w = data.robust_weights(corr)
        if np.count_nonzero(w) < 6:
            break
        fit = horn_rigid_fit(corr.model_points, data.points, w)
        theta[3:6] = log_so3(fit.R @ exp_so3(theta[3:6]))
        theta[0:3] = fit.R @ theta[0:3] + fit.t
    return theta


@pytest.mark.parametrize("side", ["right", "left"])
def test_batched_rigid_icp_matches_one_hypothesis_at_a_time(side, rng):
    from tracker.fit.rigid_icp import rigid_icp_batch
    from tracker.model.rotations import exp_so3, log_so3

    m = HandModel(side=side)
    cs = CapsuleSet(m)
    truth = random_theta(m, rng)
    truth[0:3] = [0.02, -0.01, 0.7]
    pose = m.forward(truth)
    # points on the model's camera-facing surface: the matches of points scattered around it
    near = pose.t + rng.normal(0, 0.05, (600, 3))
    c = cs.closest(pose, near)
    P = c.model_points[c.valid][:150] + rng.normal(0, 0.001, (min(150, int(c.valid.sum())), 3))
    hyps = []
    for k in range(6):
        th = truth.copy()
        th[3:6] = log_so3(exp_so3(rng.normal(0, 0.15, 3)) @ exp_so3(truth[3:6]))
        th[0:3] += rng.normal(0, 0.015, 3)
        hyps.append(th)
    hyps.append(truth.copy())
    # another posture, twice (the batch poses each posture once and moves it to each root)
    other = random_theta(m, rng)
    other[0:6] = truth[0:6]
    hyps.append(other)
    other = other.copy()
    other[3:6] = log_so3(exp_so3(rng.normal(0, 0.15, 3)) @ exp_so3(truth[3:6]))
    hyps.append(other)
    far = truth.copy()
    far[0:3] = [0.0, 0.0, 3.0]  # nowhere near the points: few or no matches within reach, still finite
    hyps.append(far)
    from tracker.fit.energies import DataTerm

    for iters in (1, 3):
        got = rigid_icp_batch(cs, hyps, P, iters, huber=0.01)
        for th, g, loss in zip(hyps, got.thetas, got.loss):
            ref = _rigid_icp_reference(m, cs, th, P, iters, 0.01)
            np.testing.assert_allclose(g, ref, atol=1e-9)
            np.testing.assert_array_equal(g[6:], th[6:])  # rigid: the posture is kept
            # the loss it is ranked by: the data term's at the aligned θ
            data = DataTerm(P, cs, huber=0.01)
            assert loss == pytest.approx(data.energy(m, m.forward(g), g) / data.weight, rel=1e-9, abs=1e-15)
    # and it aligns: 10 iterations bring every offset start nearer the points (ICP's local minima
    # keep some a few mm off)
    got = rigid_icp_batch(cs, hyps[:6], P, 10).thetas
    before = [np.abs(cs.closest(m.forward(th), P).distance).mean() for th in hyps[:6]]
    after = [np.abs(cs.closest(m.forward(th), P).distance).mean() for th in got]
    assert np.mean(after) < 0.4 * np.mean(before) and all(a < b for a, b in zip(after, before))
    assert rigid_icp_batch(cs, [], P, 3).thetas == []


@pytest.mark.parametrize("side", ["right", "left"])
def test_data_normal_equations_match_stacked_jacobian_rows(side, rng):
    """The data term's JᵀWJ, JᵀWe and energy, added point by point on the columns each point
    depends on, against the (4N x 28) Jacobian stacked from ``jacobian_along`` rows in numpy."""
    m = HandModel(side=side)
    for _ in range(3):
        pose = m.forward(random_theta(m, rng))
        n = 250
        bones = rng.integers(0, m.ancestor_mask.shape[0], n)
        local = rng.normal(0, 0.02, (n, 3))
        normals = rng.normal(size=(n, 3))
        normals /= np.linalg.norm(normals, axis=1, keepdims=True)
        res = rng.normal(0, 0.005, (n, 3))
        w_plane = rng.uniform(0, 1, n)
        w_plane[:20] = 0.0  # points without a match
        for point_weight in (0.0, 0.1):
            w_point = point_weight * w_plane
            A, b, energy = m.normal_equations(pose, bones, local, normals, res, w_plane, w_point)
            dirs = np.concatenate([normals, np.repeat(np.eye(3), n, axis=0)])
            J = m.jacobian_along(pose, np.tile(bones, 4), np.tile(local, (4, 1)), dirs)
            e = np.concatenate([np.einsum("ij,ij->i", normals, res), res.T.ravel()])
            w = np.concatenate([w_plane, np.tile(w_point, 3)])
            np.testing.assert_allclose(A, (J * w[:, None]).T @ J, rtol=1e-12, atol=1e-14)
            np.testing.assert_allclose(b, (J * w[:, None]).T @ e, rtol=1e-12, atol=1e-16)
            assert energy == pytest.approx(float(np.sum(w * e * e)), rel=1e-12)


@pytest.mark.parametrize("side", ["right", "left"])
def test_bone_frame_points_match_the_frames_in_numpy(side, rng):
    m = HandModel(side=side)
    pose = m.forward(random_theta(m, rng))
    bones = rng.integers(0, m.ancestor_mask.shape[0], 300)
    local = rng.normal(0, 0.03, (300, 3))
    F = pose.root_frames[bones]
    ref = (np.einsum("nij,nj->ni", F[:, :3, :3], local) + F[:, :3, 3]) @ pose.M.T + pose.t
    np.testing.assert_allclose(m.points(pose, bones, local), ref, atol=1e-14)
    np.testing.assert_allclose(m.points(pose, bones[::7], local[::7].T.copy().T), ref[::7], atol=1e-14)  # any layout


def test_terms_marked_posture_only_do_not_change_under_rigid_motion(rng):
    """The initialisation ranks each posture's rigidly aligned hypotheses with these terms
    computed once per posture: that holds only if moving the hand rigidly leaves them unchanged."""
    from tracker.fit.energies import PostureTerm, posture_weights
    from tracker.model.rotations import exp_so3, log_so3

    m = HandModel()
    cs = CapsuleSet(m)
    collision = CollisionTerm(cs, weight=1.0)
    prior = PostureTerm(np.zeros(28), posture_weights(1e-3))
    temporal = PostureTerm(np.zeros(28), posture_weights(1e-3, pose_weight=1.0))
    assert collision.posture_only and prior.posture_only and not temporal.posture_only
    pressed = 0.0
    for _ in range(5):
        th = random_theta(m, rng)
        th[6:] *= 1.5  # fingers pressed together: some collision energy
        moved = th.copy()
        moved[3:6] = log_so3(exp_so3(rng.normal(0, 1.0, 3)) @ exp_so3(th[3:6]))
        moved[0:3] += rng.normal(0, 0.2, 3)
        for term in (collision, prior):
            e0, e1 = term.energy(m, m.forward(th), th), term.energy(m, m.forward(moved), moved)
            assert e1 == pytest.approx(e0, rel=1e-9, abs=1e-15)
        pressed = max(pressed, collision.energy(m, m.forward(th), th))
        assert temporal.energy(m, m.forward(moved), moved) != pytest.approx(temporal.energy(m, m.forward(th), th))
    assert pressed > 0  # the collision term was not zero throughout


def test_rigid_hypotheses_are_ranked_by_the_solvers_energy():
    """The initialisation ranks its rigidly aligned hypotheses from the alignment's own last match,
    each posture's posture-only terms computed once and the silhouette's energies of all of a
    posture's hypotheses in one pass: the same energies as the solver's."""
    from tracker.fit.energies import DataTerm
    from tracker.fit.tracker import HandTracker

    fr = next(iter(SyntheticSource(frames=1, seed=4)))
    tr = HandTracker()
    seg = tr.segmenter(fr)
    assert seg.status == "hand"
    cfg = tr.config
    pts = tr._subsample(seg.points, cfg.init_points)
    # the initialisation's capsules (its forearm longer than the stub): the ranking must use the term's own
    sparse = DataTerm(tr._subsample(pts, cfg.init_screen_points), tr._init_capsules,
                      point_weight=cfg.init_point_to_point)
    assert tr._init_capsules.p0[0, 0] < tr.capsules.p0[0, 0]
    ys, xs = np.nonzero(seg.mask)
    sil = Silhouette(seg.mask[ys.min():ys.max() + 1, xs.min():xs.max() + 1], xs.min(), ys.min())
    terms = tr._terms(sparse, sil, fr.intrinsics, None)
    assert any(getattr(t, "posture_only", False) for t in terms[1:])
    # and the silhouette, in one pass per posture as rigid motions of the posture
    assert any(hasattr(t, "rigid_energies") for t in terms[1:])
    ranked = tr._rigid_ranked(tr._hypotheses(pts, seg.palm_center, seg.arm_direction), sparse, terms)
    assert len(ranked) > 10 and all(a[0] <= b[0] for a, b in zip(ranked, ranked[1:]))
    for energy, th in ranked:
        assert energy == pytest.approx(tr.solver.energy(th, terms), rel=1e-9)


def test_kernel_wrappers_refuse_arrays_that_do_not_match(rng):
    """The compiled kernels index their arrays unchecked: the wrappers check the shapes first."""
    m = HandModel()
    pose = m.forward(random_theta(m, rng))
    bones = rng.integers(0, m.ancestor_mask.shape[0], 10)
    local = rng.normal(0, 0.02, (10, 3))
    with pytest.raises(ValueError, match="9 points"):
        m.points(pose, bones, local[:9])
    ok = dict(local=local, normals=np.tile([0.0, 0.0, -1.0], (10, 1)), residuals=np.zeros((10, 3)),
              w_plane=np.ones(10), w_point=np.zeros(10))
    m.normal_equations(pose, bones, **ok)
    for name in ok:
        bad = dict(ok, **{name: ok[name][:9]})
        with pytest.raises(ValueError, match=name):
            m.normal_equations(pose, bones, **bad)


def test_posture_term_reduced_to_a_basis_is_cached_per_basis(rng):
    """In PC space a posture term adds Mᵀ diag(w) M, the same at every iteration of a solve: its
    cached form equals the product, for each basis apart, and its weights cannot change under it."""
    from tracker.fit.energies import NormalEquations, PostureTerm, posture_weights

    m = HandModel()
    term = PostureTerm(rng.normal(0, 0.2, 28), posture_weights(1e-3))
    pose = m.forward(np.zeros(28))
    for basis in (rng.normal(size=(28, 9)), rng.normal(size=(28, 5))):
        for _ in range(2):  # the second time from the cache
            theta = rng.normal(0, 0.2, 28)
            ne = NormalEquations(basis)
            term.accumulate(m, pose, theta, ne)
            we = term.weights * (term.reference - theta)
            np.testing.assert_array_equal(ne.A, (basis.T * term.weights) @ basis)
            np.testing.assert_array_equal(ne.b, basis.T @ we)
    assert len(term._reduced) == 2
    with pytest.raises(ValueError):
        term.weights[7] = 1.0
