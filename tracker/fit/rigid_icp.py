"""Rigid ICP of many initial hypotheses at once: the initialisation's screening (paper §IV: Horn's
closed-form fit on closest points, repeated).

Each hypothesis keeps its posture, so its round cones move as one rigid body: they are posed once
per posture, moved to each hypothesis's root, and every ICP iteration only moves their end points, matches the target points
(the data term's closest points, back faces on the rim) and solves Horn's fit on the Huber-weighted
pairs. One compiled pass over all hypotheses replaces a forward-kinematics, matching and fitting
round trip through Python per hypothesis and iteration.
"""
from __future__ import annotations

from typing import NamedTuple

import numpy as np
from numba import njit

from tracker.fit.correspondences import CapsuleSet, closest_on_cones, cone_terms
from tracker.fit.horn import horn_core
from tracker.model.hand_model import N_POSE
from tracker.model.rotations import exp_so3, log_so3

MIN_MATCHES = 6  # fewer Huber-weighted matches than this: the hypothesis stays where it is

# These kernels compile in ``closest_on_cones``, ``cone_terms`` (correspondences.py) and
# ``horn_core`` (horn.py); numba's own cache would miss edits of those (it watches this file only):
# tracker/numba_cache.py keeps the cache per version of all the sources.


class RigidAlignment(NamedTuple):
    """The aligned hypotheses θ (28,) each, and each one's Huber loss of the points' matches there
    (``DataTerm``'s, before its per-point weight)."""

    thetas: list
    loss: np.ndarray  # (H,)


@njit(cache=True, fastmath=True)
def _match(P, A0h, B0h, R, t, r0, r1, huber, A, B, S, w):
    """The points' matches on the cones A0h, B0h moved by (R, t): surface points into S, Huber
    weights into w; returns (the matches' count, their Huber loss)."""
    C = A0h.shape[0]
    o = np.zeros(3)
    for j in range(C):
        for a in range(3):
            A[j, a] = R[a, 0] * A0h[j, 0] + R[a, 1] * A0h[j, 1] + R[a, 2] * A0h[j, 2] + t[a]
            B[j, a] = R[a, 0] * B0h[j, 0] + R[a, 1] * B0h[j, 1] + R[a, 2] * B0h[j, 2] + t[a]
    U, Ls, slope, dr, mid, reach = cone_terms(A, B, r0, r1)
    matched = 0
    loss = 0.0
    for i in range(P.shape[0]):
        d, bj, sx, sy, sz, _, _, _ = closest_on_cones(P[i, 0], P[i, 1], P[i, 2], A, U, Ls, slope, dr, mid, reach, r0, o,
                                                     True)
        if bj < 0:
            w[i] = 0.0
            S[i, 0], S[i, 1], S[i, 2] = P[i, 0], P[i, 1], P[i, 2]
            continue
        a = abs(d)
        if a <= huber:  # as energies._huber: quadratic within huber, linear beyond
            w[i] = 1.0
            loss += a * a
        else:
            w[i] = huber / max(a, 1e-12)
            loss += 2.0 * huber * a - huber * huber
        S[i, 0], S[i, 1], S[i, 2] = sx, sy, sz
        matched += 1
    return matched, loss


@njit(cache=True, fastmath=True)
def _rigid_icp_batch(P, A0, B0, r0, r1, iterations, huber, Rout, tout, lout):
    H, C = A0.shape[0], A0.shape[1]
    n = P.shape[0]
    A = np.empty((C, 3))
    B = np.empty((C, 3))
    S = np.empty((n, 3))
    w = np.empty(n)
    for h in range(H):
        R = np.eye(3)
        t = np.zeros(3)
        for _ in range(iterations):
            matched, _ = _match(P, A0[h], B0[h], R, t, r0, r1, huber, A, B, S, w)
            if matched < MIN_MATCHES:
                break
            Rf, tf = horn_core(S, P, w)
            t = Rf @ t + tf
            R = Rf @ R
        # the data loss where the hypothesis ends: what ranks it
        _, loss = _match(P, A0[h], B0[h], R, t, r0, r1, huber, A, B, S, w)
        Rout[h] = R
        tout[h] = t
        lout[h] = loss


def rigid_icp_batch(capsules: CapsuleSet, thetas: list[np.ndarray], points: np.ndarray, iterations: int,
                    huber: float = 0.01) -> RigidAlignment:
    """Each θ (28,) aligned rigidly to the camera-frame ``points`` (N, 3) by ``iterations`` rounds of
    closest points on the model's round cones (front faces; back faces on the rim, as the data
    term matches them), Huber weights (``huber`` metres) and Horn's fit. Returns the aligned θs
    (the same posture, the root's rotation and translation moved by the rigid motion found) and
    each one's Huber loss of the matches there (what ``DataTerm`` with that ``huber`` computes,
    before its per-point weight)."""
    if not thetas:
        return RigidAlignment([], np.zeros(0))
    model = capsules.model
    # Posed once per posture (the hypotheses share a few): at the identity root, the camera-frame
    # end points are S p (p in the root frame, S the side's mirror); a hypothesis's are R S p + t.
    canonical: dict = {}
    A0 = np.empty((len(thetas), len(capsules.r0), 3))
    B0 = np.empty_like(A0)
    for h, th in enumerate(thetas):
        th = np.asarray(th, dtype=float)
        key = th[N_POSE:].tobytes()
        if key not in canonical:
            t0 = np.zeros_like(th)
            t0[N_POSE:] = th[N_POSE:]
            a, b = capsules.posed(model.forward(t0))
            canonical[key] = (a.copy(), b.copy())
        a, b = canonical[key]
        R = exp_so3(th[3:6])
        A0[h] = a @ R.T + th[0:3]
        B0[h] = b @ R.T + th[0:3]
    H = len(thetas)
    # per hypothesis, the rigid motion x -> R x + t (camera frame, metres) found, and the loss
    Rs, ts, loss = np.empty((H, 3, 3)), np.empty((H, 3)), np.empty(H)
    _rigid_icp_batch(np.ascontiguousarray(points, dtype=np.float64), A0, B0, capsules.r0, capsules.r1,
                     int(iterations), float(huber), Rs, ts, loss)
    out = []
    for th, R, t in zip(thetas, Rs, ts):
        th = np.array(th, dtype=float, copy=True)
        # the model's points are R_root S p + t_root: moved by (R, t) they are (R R_root) S p + (R t_root + t)
        th[3:6] = log_so3(R @ exp_so3(th[3:6]))
        th[0:3] = R @ th[0:3] + t
        out.append(th)
    return RigidAlignment(out, loss)
