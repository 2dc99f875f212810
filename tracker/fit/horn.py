"""Closed-form rigid fit by unit quaternions (Horn 1987): the rotation R and translation t that
minimise Σ w_i ||R p_i + t - q_i||² between paired point sets (paper §IV: the first frame's pose)."""
from __future__ import annotations

from typing import NamedTuple

import numpy as np
from numba import njit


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
    if w.shape != (len(P),) or not np.all(np.isfinite(w)) or w.sum() <= 0:
        raise ValueError(f"horn_rigid_fit: need {len(P)} finite weights with a positive sum, got shape {w.shape}")
    R, t = horn_core(np.ascontiguousarray(P), np.ascontiguousarray(Q), np.ascontiguousarray(w))
    res = P @ R.T + t - Q
    wn = w / w.sum()
    return RigidFit(R, t, float(np.sqrt(np.sum(wn * np.sum(res ** 2, axis=1)))))


@njit(cache=True)
def horn_core(P, Q, w):
    """Horn's closed form on (N, 3) point pairs with weights w (N,) (not all zero): (R, t)."""
    wn = w / w.sum()
    pc = np.zeros(3)
    qc = np.zeros(3)
    for i in range(P.shape[0]):
        for a in range(3):
            pc[a] += wn[i] * P[i, a]
            qc[a] += wn[i] * Q[i, a]
    S = np.zeros((3, 3))  # S[a, b] = Σ w p'_a q'_b
    for i in range(P.shape[0]):
        for a in range(3):
            pa = P[i, a] - pc[a]
            for b in range(3):
                S[a, b] += wn[i] * pa * (Q[i, b] - qc[b])
    Sxx, Sxy, Sxz = S[0, 0], S[0, 1], S[0, 2]
    Syx, Syy, Syz = S[1, 0], S[1, 1], S[1, 2]
    Szx, Szy, Szz = S[2, 0], S[2, 1], S[2, 2]
    N = np.array([
        [Sxx + Syy + Szz, Syz - Szy, Szx - Sxz, Sxy - Syx],
        [Syz - Szy, Sxx - Syy - Szz, Sxy + Syx, Szx + Sxz],
        [Szx - Sxz, Sxy + Syx, -Sxx + Syy - Szz, Syz + Szy],
        [Sxy - Syx, Szx + Sxz, Syz + Szy, -Sxx - Syy + Szz],
    ])
    vals, vecs = np.linalg.eigh(N)
    q = vecs[:, np.argmax(vals)]  # the eigenvector of the largest eigenvalue is the rotation
    qw, qx, qy, qz = q / np.sqrt(np.sum(q * q))
    R = np.array([
        [1 - 2 * (qy * qy + qz * qz), 2 * (qx * qy - qw * qz), 2 * (qx * qz + qw * qy)],
        [2 * (qx * qy + qw * qz), 1 - 2 * (qx * qx + qz * qz), 2 * (qy * qz - qw * qx)],
        [2 * (qx * qz - qw * qy), 2 * (qy * qz + qw * qx), 1 - 2 * (qx * qx + qy * qy)],
    ])
    t = qc - R @ pc
    return R, t
