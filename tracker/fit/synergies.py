"""Hand synergies: PCA of postures (paper §V) and the mapping between θ and PC coefficients α.

A ``SynergyBasis`` holds the mean posture μ (22), the eigenvectors V (22 x 22, columns by falling
eigenvalue), the eigenvalues (22) and the number l of principal components in use. With
W = V[:, :l] and M = diag(I₆, W) (28 x (6+l)): α = Mᵀ(θ - μ̄), θ = M α + μ̄ (eq. 8-10; μ̄ is μ with
six zeros in front), and J_PC = J M (eq. 11). Saved as a small versioned ``.npz`` with the joint
names and provenance; loading checks all of it.
"""
from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from tracker.errors import InputError
from tracker.model.hand_model import N_PARAMS, N_POSE, N_POSTURE, POSTURE_NAMES

FORMAT = "synergy-basis"
DEFAULT_BASIS = Path(__file__).resolve().parents[1] / "data" / "synergies_default.npz"


def default_basis_path() -> Path:
    """The shipped default basis (fitted to the project's grasp corpus)."""
    return DEFAULT_BASIS
FORMAT_VERSION = 1


@dataclass(frozen=True)
class SynergyBasis:
    mean: np.ndarray  # (22,) radians
    vectors: np.ndarray  # (22, 22) orthonormal columns, by falling eigenvalue
    eigenvalues: np.ndarray  # (22,) rad²
    pcs: int  # l, the components in use
    joint_names: tuple = POSTURE_NAMES
    provenance: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        if not 1 <= self.pcs <= N_POSTURE:
            raise InputError(f"synergy basis: pcs must be 1..{N_POSTURE}, got {self.pcs}")

    # ------------------------------------------------------------------ fitting
    @staticmethod
    def fit(postures: np.ndarray, pcs: int | None = None, variance: float | None = None,
            provenance: dict | None = None) -> "SynergyBasis":
        """PCA of zero-mean postures (N, 22). Choose l by ``pcs`` or by the explained ``variance``
        fraction (default 6 components)."""
        X = np.asarray(postures, dtype=float)
        if X.ndim != 2 or X.shape[1] != N_POSTURE:
            raise InputError(f"postures must be (N, {N_POSTURE}) joint angles, got shape {X.shape}")
        if len(X) < 2 or not np.all(np.isfinite(X)):
            raise InputError("postures: need at least 2 finite rows")
        mu = X.mean(axis=0)
        C = np.cov(X - mu, rowvar=False, bias=False)
        vals, vecs = np.linalg.eigh(C)
        order = np.argsort(vals)[::-1]
        vals = np.maximum(vals[order], 0.0)
        vecs = vecs[:, order]
        # a sign convention, so that a refit gives the same basis: largest |entry| positive
        signs = np.sign(vecs[np.argmax(np.abs(vecs), axis=0), np.arange(N_POSTURE)])
        vecs = vecs * np.where(signs == 0, 1.0, signs)
        basis = SynergyBasis(mu, vecs, vals, 6, POSTURE_NAMES, dict(provenance or {}, samples=len(X)))
        if variance is not None:
            return basis.with_pcs(basis.pcs_for_variance(variance))
        return basis.with_pcs(pcs if pcs is not None else 6)

    def with_pcs(self, pcs: int) -> "SynergyBasis":
        return replace(self, pcs=int(pcs))

    @property
    def explained_variance_ratio(self) -> np.ndarray:
        total = float(self.eigenvalues.sum())
        return self.eigenvalues / total if total > 0 else np.zeros_like(self.eigenvalues)

    def pcs_for_variance(self, fraction: float) -> int:
        if not 0 < fraction <= 1:
            raise InputError(f"variance fraction must be in (0, 1], got {fraction}")
        cum = np.cumsum(self.explained_variance_ratio)
        return int(min(np.searchsorted(cum, fraction - 1e-12) + 1, N_POSTURE))

    # ------------------------------------------------------------------ mapping (eq. 8-10)
    @property
    def W(self) -> np.ndarray:
        return self.vectors[:, : self.pcs]

    @property
    def M(self) -> np.ndarray:
        """diag(I₆, W): (28, 6 + l)."""
        M = np.zeros((N_PARAMS, N_POSE + self.pcs))
        M[:N_POSE, :N_POSE] = np.eye(N_POSE)
        M[N_POSE:, N_POSE:] = self.W
        return M

    @property
    def offset(self) -> np.ndarray:
        """μ̄: the mean posture with six zeros for the global pose (28,)."""
        return np.concatenate([np.zeros(N_POSE), self.mean])

    def to_alpha(self, theta: np.ndarray) -> np.ndarray:
        """α = Mᵀ(θ - μ̄): (6 + l,) (or (n, 6 + l) for rows of θ)."""
        return (np.asarray(theta, dtype=float) - self.offset) @ self.M

    def to_theta(self, alpha: np.ndarray) -> np.ndarray:
        """θ = M α + μ̄."""
        return np.asarray(alpha, dtype=float) @ self.M.T + self.offset

    def project(self, theta: np.ndarray) -> np.ndarray:
        """The nearest θ in the PC subspace (the same global pose)."""
        return self.to_theta(self.to_alpha(theta))

    def reconstruction_error(self, postures: np.ndarray, pcs: int | None = None) -> np.ndarray:
        """Per-posture RMS joint-angle error (radians) of projecting onto the first ``pcs`` PCs."""
        W = self.vectors[:, : (pcs or self.pcs)]
        D = np.asarray(postures, dtype=float) - self.mean
        R = D - (D @ W) @ W.T
        return np.sqrt(np.mean(R ** 2, axis=1))

    def mahalanobis(self, postures: np.ndarray, floor: float = 1e-4) -> np.ndarray:
        """Mahalanobis distance of postures (n, 22) under the PCA model (all 22 components, each
        eigenvalue floored at ``floor`` rad² so that unused directions do not divide by ~0)."""
        D = (np.atleast_2d(postures) - self.mean) @ self.vectors
        return np.sqrt(np.sum(D ** 2 / np.maximum(self.eigenvalues, floor), axis=1))

    def prior_matrix(self, weight: float, floor: float) -> np.ndarray:
        """(28, 28) P of the synergy prior E = (θ - μ̄)ᵀ P (θ - μ̄): the distance from the PC
        subspace, each direction outside it weighted by 1 / (eigenvalue + floor) (implausible
        directions cost more), scaled by ``weight``."""
        V = self.vectors[:, self.pcs:]
        lam = self.eigenvalues[self.pcs:]
        P = np.zeros((N_PARAMS, N_PARAMS))
        P[N_POSE:, N_POSE:] = weight * (V / (lam + floor)) @ V.T
        return P

    # ------------------------------------------------------------------ files
    def save(self, path: str | Path) -> Path:
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        meta = {"format": FORMAT, "version": FORMAT_VERSION, "pcs": self.pcs,
                "joint_names": list(self.joint_names), "provenance": self.provenance}
        with open(path, "wb") as f:
            np.savez(f, mean=self.mean, vectors=self.vectors, eigenvalues=self.eigenvalues,
                     meta=np.array(json.dumps(meta, sort_keys=True)))
        return path

    @staticmethod
    def load(path: str | Path) -> "SynergyBasis":
        """Load and check a basis file: format, version, joint names and count, shapes, finiteness."""
        path = Path(path)
        if not path.is_file():
            raise InputError(f"synergy basis file not found: {path}")
        try:
            with np.load(path, allow_pickle=False) as z:
                arrays = {k: z[k] for k in z.files}
        except (OSError, ValueError, EOFError) as e:
            raise InputError(f"{path}: not a readable synergy basis (.npz): {e}") from e
        for k in ("mean", "vectors", "eigenvalues", "meta"):
            if k not in arrays:
                raise InputError(f"{path}: missing field '{k}'")
        try:
            meta = json.loads(str(arrays["meta"]))
        except ValueError as e:
            raise InputError(f"{path}: field 'meta' is not JSON ({e})") from e
        if meta.get("format") != FORMAT:
            raise InputError(f"{path}: field 'format' is {meta.get('format')!r}, expected {FORMAT!r}")
        if meta.get("version") != FORMAT_VERSION:
            raise InputError(f"{path}: field 'version' is {meta.get('version')!r}; this build reads version {FORMAT_VERSION}")
        names = tuple(meta.get("joint_names", ()))
        if len(names) != N_POSTURE:
            raise InputError(f"{path}: field 'joint_names' has {len(names)} joints, the hand model has {N_POSTURE}")
        if names != POSTURE_NAMES:
            bad = [f"{a}≠{b}" for a, b in zip(names, POSTURE_NAMES) if a != b][:3]
            raise InputError(f"{path}: field 'joint_names' does not match the hand model ({', '.join(bad)})")
        mean, vecs, vals = arrays["mean"], arrays["vectors"], arrays["eigenvalues"]
        if mean.shape != (N_POSTURE,) or vecs.shape != (N_POSTURE, N_POSTURE) or vals.shape != (N_POSTURE,):
            raise InputError(f"{path}: fields 'mean', 'vectors', 'eigenvalues' must be 22, 22x22, 22; got "
                             f"{mean.shape}, {vecs.shape}, {vals.shape}")
        if not (np.all(np.isfinite(mean)) and np.all(np.isfinite(vecs)) and np.all(np.isfinite(vals))):
            raise InputError(f"{path}: the basis holds NaN or inf")
        if not np.allclose(vecs.T @ vecs, np.eye(N_POSTURE), atol=1e-6):
            raise InputError(f"{path}: field 'vectors' is not orthonormal")
        pcs = int(meta.get("pcs", 6))
        return SynergyBasis(mean, vecs, vals, pcs, names, meta.get("provenance", {}))


def principal_angles(a: SynergyBasis, b: SynergyBasis, pcs: int | None = None) -> np.ndarray:
    """Principal angles (degrees) between the first ``pcs`` PC subspaces of two bases."""
    k = pcs or min(a.pcs, b.pcs)
    s = np.linalg.svd(a.vectors[:, :k].T @ b.vectors[:, :k], compute_uv=False)
    return np.degrees(np.arccos(np.clip(s, -1.0, 1.0)))


def data_digest(X: np.ndarray) -> str:
    """A short digest of posture data (rounded to 1e-9 rad), recorded in a basis' provenance."""
    return hashlib.sha1(np.round(np.asarray(X, dtype=float), 9).tobytes()).hexdigest()[:16]


def load_postures(path: str | Path) -> tuple[np.ndarray, dict]:
    """Posture data from a file: (N, 22) joint angles (radians, model order) as .npy or .csv (a
    header of joint names is allowed, and columns are then taken by name), or (N, 21, 3) keypoint
    sequences (.npy, metres, MediaPipe order) converted to angles by the keypoint IK."""
    path = Path(path)
    if not path.is_file():
        raise InputError(f"posture data not found: {path}")
    info = {"source": path.name}
    if path.suffix.lower() == ".csv":
        lines = path.read_text().splitlines()
        if not lines:
            raise InputError(f"{path}: empty file")
        first = lines[0].split(",")
        try:
            [float(x) for x in first]
            header = None
            rows = lines
        except ValueError:
            header = [h.strip() for h in first]
            rows = lines[1:]
        try:
            X = np.array([[float(x) for x in r.split(",")] for r in rows if r.strip()])
        except ValueError as e:
            raise InputError(f"{path}: not numeric ({e})") from e
        if header is not None:
            missing = [n for n in POSTURE_NAMES if n not in header]
            if missing:
                raise InputError(f"{path}: header lacks joints {missing[:4]}")
            X = X[:, [header.index(n) for n in POSTURE_NAMES]]
    elif path.suffix.lower() == ".npy":
        try:
            X = np.load(path, allow_pickle=False)
        except (OSError, ValueError) as e:
            raise InputError(f"{path}: not a readable .npy array ({e})") from e
    else:
        raise InputError(f"{path}: posture data must be .npy or .csv")
    X = np.asarray(X, dtype=float)
    if X.ndim == 3 and X.shape[1:] == (21, 3):
        from scipy.ndimage import gaussian_filter1d

        from tracker.fit.keypoint_fit import fit_keypoints

        # keypoint sequences carry detection jitter; smoothed lightly as for the real motion
        fit = fit_keypoints(gaussian_filter1d(X, 1.0, axis=0, mode="nearest"))
        info.update(kind="keypoints", ik_rms_mm_median=round(float(np.median(fit.rms_mm)), 2))
        X = fit.theta[:, N_POSE:]
    elif X.ndim == 2 and X.shape[1] == N_POSTURE:
        info.update(kind="angles")
    else:
        raise InputError(f"{path}: expected (N, 22) joint angles or (N, 21, 3) keypoints, got shape {X.shape}")
    if not np.all(np.isfinite(X)):
        raise InputError(f"{path}: holds NaN or inf")
    return X, info


def posture_data(data: str) -> tuple[np.ndarray, dict]:
    """Postures (N, 22) and their provenance for ``teleop synergies fit DATA``: ``corpus`` (the
    project's grasp taxonomy, ``tracker.model.posture_corpus``) or a posture file (``load_postures``)."""
    if data == "corpus":
        from tracker.model.posture_corpus import CORPUS_NAME, grasp_corpus

        return grasp_corpus(), {"data": f"corpus:{CORPUS_NAME}", "seed": 0}
    X, info = load_postures(data)
    return X, {"data": info.pop("source"), **info}


def fit_basis_file(data: str, out: str | Path, pcs: int | None = None, variance: float | None = None,
                   command: str | None = None) -> tuple["SynergyBasis", np.ndarray, dict]:
    """Fit a basis to ``data`` (see ``posture_data``), save it to ``out`` with its provenance; returns
    the basis, the postures and a summary (cumulative variance, reconstruction RMS)."""
    X, prov = posture_data(data)
    prov.update(digest=data_digest(X), command=command or f"fit_basis_file({data!r}, {str(out)!r})")
    basis = SynergyBasis.fit(X, pcs=pcs, variance=variance, provenance=prov)
    basis.save(out)
    cum = np.cumsum(basis.explained_variance_ratio)
    summary = {"out": str(out), "samples": len(X), "pcs": basis.pcs,
               "cumulative_variance": {str(k): round(float(cum[k - 1]), 4) for k in (1, 2, 3, 6, 10)},
               "reconstruction_rms_deg": round(float(np.degrees(basis.reconstruction_error(X).mean())), 3)}
    return basis, X, summary


def compare_bases(a: "SynergyBasis", b: "SynergyBasis", pcs: int | None = None) -> dict:
    """Explained variance of both and the principal angles (degrees) between their first ``pcs`` PCs."""
    k = pcs or min(a.pcs, b.pcs)
    return {"pcs": k,
            "cumulative_variance_a": [round(float(x), 4) for x in np.cumsum(a.explained_variance_ratio)[:k]],
            "cumulative_variance_b": [round(float(x), 4) for x in np.cumsum(b.explained_variance_ratio)[:k]],
            "principal_angles_deg": [round(float(x), 2) for x in principal_angles(a, b, k)]}
