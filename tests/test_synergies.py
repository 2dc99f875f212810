import json

import numpy as np
import pytest

from teleop.cli import main
from tracker.errors import InputError
from tracker.fit.evaluation import evaluate, plausibility
from tracker.sim.source import SyntheticSource
from tracker.model.hand_model import N_POSE, N_POSTURE, POSTURE_NAMES, HandModel
from tracker.model.posture_corpus import CORPUS_NAME, grasp_corpus
from tracker.fit.synergies import SynergyBasis, data_digest, default_basis_path, load_postures, principal_angles
from tracker.fit.tracker import HandTracker, TrackerConfig

from .test_hand_model import random_theta


def _low_rank(rng, n=300, rank=3):
    Q = np.linalg.qr(rng.normal(size=(N_POSTURE, rank)))[0]  # orthonormal directions
    coeff = rng.normal(size=(n, rank)) * np.array([0.5, 0.3, 0.1])[:rank]
    mu = rng.normal(0, 0.2, N_POSTURE)
    return mu + coeff @ Q.T, Q, mu


def test_pca_reproduces_a_known_low_rank_data_set(rng):
    X, Q, mu = _low_rank(rng)
    b = SynergyBasis.fit(X, pcs=3)
    np.testing.assert_allclose(b.mean, X.mean(axis=0), atol=1e-12)
    assert np.all(b.eigenvalues[3:] < 1e-12 * b.eigenvalues[0])  # zero to round-off
    assert b.explained_variance_ratio[:3].sum() == pytest.approx(1.0)
    # the first three eigenvectors span exactly the data's subspace
    s = np.linalg.svd(b.W.T @ Q, compute_uv=False)
    np.testing.assert_allclose(s, 1.0, atol=1e-10)
    assert np.max(b.reconstruction_error(X)) < 1e-12
    assert b.pcs_for_variance(0.999) == 3
    # eigenvalues are the variances along the directions, largest first
    assert np.all(np.diff(b.eigenvalues) <= 1e-15)
    np.testing.assert_allclose(b.vectors.T @ b.vectors, np.eye(N_POSTURE), atol=1e-12)


def test_alpha_theta_round_trip(rng):
    X, _, _ = _low_rank(rng)
    b = SynergyBasis.fit(X, pcs=5)
    alpha = rng.normal(size=(10, 6 + 5))
    np.testing.assert_allclose(b.to_alpha(b.to_theta(alpha)), alpha, atol=1e-12)
    th = b.to_theta(alpha)
    np.testing.assert_allclose(b.to_theta(b.to_alpha(th)), th, atol=1e-12)
    np.testing.assert_array_equal(th[:, :N_POSE], alpha[:, :N_POSE])  # the global pose passes through
    assert b.M.shape == (28, 11)


def test_pc_jacobian_matches_finite_differences_in_alpha(rng):
    b = SynergyBasis.load(default_basis_path())
    m = HandModel()
    bones = np.repeat(np.arange(17), 2)
    local = rng.normal(0, 0.02, (34, 3))
    for _ in range(5):
        alpha = b.to_alpha(random_theta(m, rng))
        theta = b.to_theta(alpha)
        J_pc = np.einsum("nik,kj->nij", m.jacobian(m.forward(theta), bones, local), b.M)  # eq. 11
        h = 1e-6
        Jn = np.empty_like(J_pc)
        for j in range(len(alpha)):
            d = np.zeros(len(alpha))
            d[j] = h
            Jn[:, :, j] = (m.points(m.forward(b.to_theta(alpha + d)), bones, local)
                           - m.points(m.forward(b.to_theta(alpha - d)), bones, local)) / (2 * h)
        np.testing.assert_allclose(J_pc, Jn, atol=1e-7)


def test_shipped_basis_loads_and_matches_its_provenance():
    b = SynergyBasis.load(default_basis_path())
    assert b.joint_names == POSTURE_NAMES and b.pcs == 6
    prov = b.provenance
    assert prov["data"] == f"corpus:{CORPUS_NAME}" and prov["command"].startswith("teleop synergies fit corpus")
    X = grasp_corpus()
    assert prov["digest"] == data_digest(X) and prov["samples"] == len(X)
    refit = SynergyBasis.fit(X)
    np.testing.assert_allclose(refit.vectors, b.vectors, atol=1e-9)
    np.testing.assert_allclose(refit.eigenvalues, b.eigenvalues, rtol=1e-9)
    cum = np.cumsum(b.explained_variance_ratio)
    assert cum[1] > 0.6 and cum[5] > 0.9  # a synergy structure like the paper's (~70 / 90 %)


def test_corrupt_or_mismatched_basis_files_are_clear_errors(tmp_path, rng):
    b = SynergyBasis.load(default_basis_path())
    (tmp_path / "junk.npz").write_bytes(rng.bytes(500))
    with pytest.raises(InputError, match="not a readable synergy basis"):
        SynergyBasis.load(tmp_path / "junk.npz")
    with pytest.raises(InputError, match="not found"):
        SynergyBasis.load(tmp_path / "none.npz")

    def write(name, **over):
        meta = {"format": "synergy-basis", "version": 1, "pcs": 6, "joint_names": list(POSTURE_NAMES), "provenance": {}}
        meta.update(over.pop("meta", {}))
        arrays = {"mean": b.mean, "vectors": b.vectors, "eigenvalues": b.eigenvalues, "meta": np.array(json.dumps(meta))}
        arrays.update(over)
        arrays = {k: v for k, v in arrays.items() if v is not None}
        np.savez(tmp_path / name, **arrays)
        return tmp_path / name

    with pytest.raises(InputError, match="'joint_names' has 21 joints"):
        SynergyBasis.load(write("a.npz", meta={"joint_names": list(POSTURE_NAMES[:21])}))
    names = list(POSTURE_NAMES)
    names[3], names[4] = names[4], names[3]
    with pytest.raises(InputError, match="does not match the hand model"):
        SynergyBasis.load(write("b.npz", meta={"joint_names": names}))
    with pytest.raises(InputError, match="must be 22, 22x22, 22"):
        SynergyBasis.load(write("c.npz", mean=b.mean[:21]))
    with pytest.raises(InputError, match="missing field 'eigenvalues'"):
        SynergyBasis.load(write("d.npz", eigenvalues=None))
    bad = b.vectors.copy()
    bad[0, 0] = np.nan
    with pytest.raises(InputError, match="NaN"):
        SynergyBasis.load(write("e.npz", vectors=bad))
    with pytest.raises(InputError, match="version"):
        SynergyBasis.load(write("f.npz", meta={"version": 99}))
    with pytest.raises(InputError, match="orthonormal"):
        SynergyBasis.load(write("g.npz", vectors=2 * b.vectors))


def test_load_postures_csv_and_keypoints(tmp_path, rng):
    X = grasp_corpus(samples_per_grasp=2, transitions=0)
    order = rng.permutation(N_POSTURE)
    lines = [",".join(np.array(POSTURE_NAMES)[order])] + [",".join(f"{v:.9f}" for v in row[order]) for row in X]
    (tmp_path / "p.csv").write_text("\n".join(lines))
    Y, info = load_postures(tmp_path / "p.csv")
    np.testing.assert_allclose(Y, X, atol=1e-8)
    m = HandModel()
    th = np.zeros((8, 28))
    th[:, N_POSE:] = X[:8]
    np.save(tmp_path / "k.npy", np.stack([m.keypoints(t) for t in th]))
    Z, info = load_postures(tmp_path / "k.npy")
    assert Z.shape == (8, 22) and info["kind"] == "keypoints"
    with pytest.raises(InputError, match="expected"):
        np.save(tmp_path / "bad.npy", np.zeros((4, 7)))
        load_postures(tmp_path / "bad.npy")


def test_pc_mode_tracks_on_the_subspace():
    src = SyntheticSource(frames=20, seed=5, motion="gestures")
    tr = HandTracker(config=TrackerConfig(mode="pc"))
    summary, records, states = evaluate(src, tr, keep_states=True)
    b = tr.basis
    for s in states:
        assert s.alpha is not None and len(s.alpha) == 6 + b.pcs
        # on the subspace but for joint-limit clipping
        off = s.theta - b.project(s.theta)
        assert np.degrees(np.abs(off[N_POSE:]).max()) < 15
    assert summary["tracking_fraction"] > 0.9


def test_hierarchical_keeps_merged_fingers_plausible():
    spec = dict(frames=40, seed=3, motion="gestures", incomplete="merge_ring_pinky")
    b = SynergyBasis.load(default_basis_path())
    out = {}
    for mode in ("full", "hierarchical"):
        tr = HandTracker(config=TrackerConfig(mode=mode))
        _, _, states = evaluate(SyntheticSource(**spec), tr, keep_states=True)
        th = np.array([s.theta for s in states if s.theta is not None])
        out[mode] = plausibility(th, b, tr.model)["mahalanobis"]["mean"]
    assert out["hierarchical"] < out["full"]


def test_synergies_cli(tmp_path, capsys):
    assert main(["synergies", "fit", "corpus", "--out", str(tmp_path / "c.npz"), "--plot", str(tmp_path / "c"), "--json"]) == 0
    res = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert res["pcs"] == 6 and res["samples"] == len(grasp_corpus())
    for p in res["plots"]:
        assert (tmp_path / p.split("/")[-1]).stat().st_size > 5000
    assert main(["synergies", "fit", "corpus", "--out", str(tmp_path / "v.npz"), "--variance", "0.8", "--json"]) == 0
    capsys.readouterr()
    assert main(["synergies", "compare", str(tmp_path / "c.npz"), str(default_basis_path()), "--json"]) == 0
    cmp = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    np.testing.assert_allclose(cmp["principal_angles_deg"], 0.0, atol=1e-3)  # the same corpus, the same basis
    assert principal_angles(SynergyBasis.load(tmp_path / "v.npz"), SynergyBasis.load(tmp_path / "c.npz"), 3).max() < 1e-3
