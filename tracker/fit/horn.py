"""Closed-form rigid fit by unit quaternions (Horn 1987): the rotation R and translation t that
minimise Σ w_i ||R p_i + t - q_i||² between paired point sets (paper §IV: the first frame's pose)."""
from __future__ import annotations

from typing import NamedTuple

import numpy as np

from tracker.model.rotations import quat_to_matrix


class RigidFit(NamedTuple):
    R: np.ndarray  # (3, 3)
    t: np.ndarray  # (3,)
    rms: float  # metres, after the fit


def horn_rigid_fit(source: np.ndarray, target: np.ndarray, weights: np.ndarray | None = None) -> RigidFit:
    """Rigid transform taking ``source`` (N, 3) onto ``target`` (N, 3); needs N >= 3 non-collinear points."""
    P = np.asarray(source, dtype=float)
    Q = np.asarray(target, dtype=float)
    if P.shape != Q.shape or P.ndim != 2 or P.shape[1] != 3:
        raise ValueError(f"horn_rigid_fit: need two (N, 3) arrays of the same shape, got {P.shape} and {Q.shape}")
    if len(P) < 3:
        raise ValueError("horn_rigid_fit: need at least 3 point pairs")
    w = np.ones(len(P)) if weights is None else np.asarray(weights, dtype=float)
    w = w / w.sum()
    pc = w @ P
    qc = w @ Q
    S = (P - pc).T @ ((Q - qc) * w[:, None])  # S[a, b] = Σ w p'_a q'_b
    Sxx, Sxy, Sxz = S[0]
    Syx, Syy, Syz = S[1]
    Szx, Szy, Szz = S[2]
    N = np.array([
        [Sxx + Syy + Szz, Syz - Szy, Szx - Sxz, Sxy - Syx],
        [Syz - Szy, Sxx - Syy - Szz, Sxy + Syx, Szx + Sxz],
        [Szx - Sxz, Sxy + Syx, -Sxx + Syy - Szz, Syz + Szy],
        [Sxy - Syx, Szx + Sxz, Syz + Szy, -Sxx - Syy + Szz],
    ])
    vals, vecs = np.linalg.eigh(N)
    q = vecs[:, np.argmax(vals)]  # the eigenvector of the largest eigenvalue is the rotation
    R = quat_to_matrix(q)
    t = qc - R @ pc
    res = P @ R.T + t - Q
    return RigidFit(R, t, float(np.sqrt(np.sum(w * np.sum(res ** 2, axis=1)))))
