"""The fingertip solve compiled (numba): forward kinematics, fingertip Jacobians, pinch rows and
capsule self-collision rows of a hand's revolute/prismatic tree, and the damped least-squares loop
of ``retarget.retargeter.ik_solve`` around them, in one call with no Python in the loop.

``Kinematics.build(robot)`` reads the Pinocchio model once: per joint its parent, placement, axis
and type (joints are in Pinocchio's topological order, one q each), the fingertip and palm frames,
and which joints move each fingertip relative to the palm. The same forward kinematics as
Pinocchio's (oMi = oMi[parent] · placement · motion(q)); ``tests/test_retarget_kinematics.py``
checks positions and Jacobians against it.

Collision rows (``CapsuleSet``, ``retarget.collision``): for each pair of capsules on different
fingers (``rest``: each pair's floor this frame, ``CapsuleSet.rest_for``: a pinching pair's
fingertips may touch), the closest
points of the two segments in closed form (Ericson 5.1.9); a pair closer than ``margin`` adds the
row w (margin − d) with its Jacobian n · (J(x₁) − J(x₂)).
"""
from __future__ import annotations

from typing import TYPE_CHECKING, NamedTuple

import numpy as np
from numba import njit

from tracker.segments import closest_params
from tracker.errors import InputError

if TYPE_CHECKING:
    from .robot_hand import RobotHand

REVOLUTE, PRISMATIC = 0, 1


class Kinematics(NamedTuple):
    parent: np.ndarray  # (nj,) int, -1: the universe
    place: np.ndarray  # (nj, 4, 4) joint placements in the parent joint's frame
    axis: np.ndarray  # (nj, 3) unit axis in the joint's frame
    kind: np.ndarray  # (nj,) REVOLUTE | PRISMATIC
    anc: np.ndarray  # (nj, nj) bool: anc[j, m] = m moves joint j (m = j included)
    tip_joint: np.ndarray  # (F,) int
    tip_place: np.ndarray  # (F, 4, 4) in the tip's joint frame
    tip_moves: np.ndarray  # (F, nj) bool: the joint moves the tip relative to the palm
    palm_joint: int  # -1: fixed to the universe
    palm_place: np.ndarray  # (4, 4)
    E: np.ndarray  # (nj, n) q_full = E q + c (mimic joints)
    c: np.ndarray  # (nj,)

    @staticmethod
    def build(robot: "RobotHand") -> "Kinematics":
        m = robot.model
        nj = m.njoints - 1
        parent = np.array([m.parents[j] - 1 for j in range(1, m.njoints)], dtype=np.int64)
        place = np.array([m.jointPlacements[j].homogeneous for j in range(1, m.njoints)])
        axis = np.zeros((nj, 3))
        kind = np.zeros(nj, dtype=np.int64)
        for j in range(1, m.njoints):
            name = m.joints[j].shortname()
            if m.joints[j].nq != 1 or m.joints[j].idx_q != j - 1:  # (an unbounded revolute joint has nq 2)
                raise InputError(f"{robot.config.urdf}: joint {m.names[j]} takes more than one coordinate "
                                 f"(a continuous, planar or floating joint): only revolute and prismatic "
                                 f"joints with limits are supported")
            if name.startswith("JointModelR") and name[-1] in "XYZ" and "Unaligned" not in name:
                axis[j - 1, "XYZ".index(name[-1])] = 1.0
            elif name.startswith("JointModelP") and name[-1] in "XYZ" and "Unaligned" not in name:
                axis[j - 1, "XYZ".index(name[-1])] = 1.0
                kind[j - 1] = PRISMATIC
            elif name in ("JointModelRevoluteUnaligned", "JointModelPrismaticUnaligned"):
                axis[j - 1] = m.joints[j].extract().axis
                kind[j - 1] = PRISMATIC if "Prismatic" in name else REVOLUTE
            else:
                raise InputError(f"{robot.config.urdf}: joint {m.names[j]} ({name}) is not revolute or prismatic")
        anc = np.zeros((nj, nj), dtype=np.bool_)
        for j in range(1, m.njoints):
            for s in m.supports[j]:
                if s != 0:
                    anc[j - 1, s - 1] = True
        palm_parent = m.frames[robot.palm_id].parentJoint
        tip_joint = np.array([m.frames[t].parentJoint - 1 for t in robot.tip_ids], dtype=np.int64)
        tip_place = np.array([m.frames[t].placement.homogeneous for t in robot.tip_ids])
        tip_moves = np.zeros((len(robot.tip_ids), nj), dtype=np.bool_)
        palm_anc = anc[palm_parent - 1] if palm_parent > 0 else np.zeros(nj, dtype=np.bool_)
        for i, tj in enumerate(tip_joint):
            if tj >= 0:
                tip_moves[i] = anc[tj] & ~palm_anc
        return Kinematics(parent, place, np.ascontiguousarray(axis), kind, anc, tip_joint, tip_place, tip_moves,
                          int(palm_parent - 1), m.frames[robot.palm_id].placement.homogeneous,
                          np.ascontiguousarray(robot.E), robot.c.copy())


class Capsules(NamedTuple):
    """A ``CapsuleSet`` as flat arrays for the kernels."""

    joint: np.ndarray  # (K,) 0-based joint index
    a: np.ndarray  # (K, 3) segment ends in the joint's frame
    b: np.ndarray
    radius: np.ndarray  # (K,)
    pairs: np.ndarray  # (P, 2) capsules on different fingers
    rest: np.ndarray  # (P,) their distance in the open hand: a pair is kept min(margin, rest) apart


@njit(cache=True)
def _rot(M, v):
    """M[:3, :3] @ v."""
    out = np.empty(3)
    for r in range(3):
        out[r] = M[r, 0] * v[0] + M[r, 1] * v[1] + M[r, 2] * v[2]
    return out


@njit(cache=True)
def _mul(A, B, out):
    """out = A @ B for rigid 4x4 transforms (last row 0 0 0 1)."""
    for r in range(3):
        for k in range(4):
            out[r, k] = A[r, 0] * B[0, k] + A[r, 1] * B[1, k] + A[r, 2] * B[2, k]
        out[r, 3] += A[r, 3]
    out[3, 0] = 0.0
    out[3, 1] = 0.0
    out[3, 2] = 0.0
    out[3, 3] = 1.0


@njit(cache=True)
def _fk(qf, parent, place, axis, kind, oM):
    L = np.eye(4)
    M = np.empty((4, 4))
    for j in range(len(parent)):
        L[:3, :3] = 0.0
        L[:3, 3] = 0.0
        L[0, 0] = L[1, 1] = L[2, 2] = 1.0
        x, y, z = axis[j, 0], axis[j, 1], axis[j, 2]
        t = qf[j]
        if kind[j] == 0:
            s, co = np.sin(t), np.cos(t)
            v = 1.0 - co
            L[0, 0] = co + x * x * v
            L[0, 1] = x * y * v - z * s
            L[0, 2] = x * z * v + y * s
            L[1, 0] = y * x * v + z * s
            L[1, 1] = co + y * y * v
            L[1, 2] = y * z * v - x * s
            L[2, 0] = z * x * v - y * s
            L[2, 1] = z * y * v + x * s
            L[2, 2] = co + z * z * v
        else:
            L[0, 3] = x * t
            L[1, 3] = y * t
            L[2, 3] = z * t
        if parent[j] >= 0:
            _mul(place[j], L, M)
            _mul(oM[parent[j]], M, oM[j])
        else:
            _mul(place[j], L, oM[j])


@njit(cache=True)
def _tips(oM, axis, kind, tip_joint, tip_place, tip_moves, palm_joint, palm_place, E, tips, J, with_j):
    """Fingertips in the palm frame (F, 3) and, with ``with_j``, their Jacobians (F, 3, n)."""
    P = np.empty((4, 4))
    if palm_joint >= 0:
        _mul(oM[palm_joint], palm_place, P)
    else:
        P[:] = palm_place
    T = np.empty((4, 4))
    nj = len(kind)
    n = E.shape[1]
    for i in range(len(tip_joint)):
        _mul(oM[tip_joint[i]], tip_place[i], T)
        x0, x1, x2 = T[0, 3] - P[0, 3], T[1, 3] - P[1, 3], T[2, 3] - P[2, 3]
        for r in range(3):
            tips[i, r] = P[0, r] * x0 + P[1, r] * x1 + P[2, r] * x2
        if not with_j:
            continue
        for r in range(3):
            for a in range(n):
                J[i, r, a] = 0.0
        for m in range(nj):
            if not tip_moves[i, m]:
                continue
            Mm = oM[m]
            w0 = Mm[0, 0] * axis[m, 0] + Mm[0, 1] * axis[m, 1] + Mm[0, 2] * axis[m, 2]
            w1 = Mm[1, 0] * axis[m, 0] + Mm[1, 1] * axis[m, 1] + Mm[1, 2] * axis[m, 2]
            w2 = Mm[2, 0] * axis[m, 0] + Mm[2, 1] * axis[m, 1] + Mm[2, 2] * axis[m, 2]
            if kind[m] == 0:
                r0, r1, r2 = T[0, 3] - Mm[0, 3], T[1, 3] - Mm[1, 3], T[2, 3] - Mm[2, 3]
                c0, c1, c2 = w1 * r2 - w2 * r1, w2 * r0 - w0 * r2, w0 * r1 - w1 * r0
            else:
                c0, c1, c2 = w0, w1, w2
            p0 = P[0, 0] * c0 + P[1, 0] * c1 + P[2, 0] * c2
            p1 = P[0, 1] * c0 + P[1, 1] * c1 + P[2, 1] * c2
            p2 = P[0, 2] * c0 + P[1, 2] * c1 + P[2, 2] * c2
            for a in range(n):
                e = E[m, a]
                if e != 0.0:
                    J[i, 0, a] += e * p0
                    J[i, 1, a] += e * p1
                    J[i, 2, a] += e * p2


@njit(cache=True)
def _closest_st(W, i, j):
    """Parameters (s, t) of the closest points of segments W[i] and W[j] ((2, 3) ends each), and
    their distance (no allocation)."""
    s, t = closest_params(W[i, 0], W[i, 1], W[j, 0], W[j, 1])
    dx = W[i, 0, 0] + s * (W[i, 1, 0] - W[i, 0, 0]) - W[j, 0, 0] - t * (W[j, 1, 0] - W[j, 0, 0])
    dy = W[i, 0, 1] + s * (W[i, 1, 1] - W[i, 0, 1]) - W[j, 0, 1] - t * (W[j, 1, 1] - W[j, 0, 1])
    dz = W[i, 0, 2] + s * (W[i, 1, 2] - W[i, 0, 2]) - W[j, 0, 2] - t * (W[j, 1, 2] - W[j, 0, 2])
    return s, t, np.sqrt(dx * dx + dy * dy + dz * dz)


def _closest(p1, q1, p2, q2):
    """The closest points of segments (p1, q1) and (p2, q2) (tests; the kernels use _closest_st)."""
    W = np.array([[p1, q1], [p2, q2]], dtype=float)
    s, t, _ = _closest_st(W, 0, 1)
    return p1 + s * (q1 - p1), p2 + t * (q2 - p2)


@njit(cache=True)
def _capsules_world(oM, cj, ca, cb, cr, W, S):
    """Capsule segment ends in the world (K, 2, 3) and bounding spheres (K, 4: centre, radius)."""
    for k in range(len(cj)):
        M = oM[cj[k]]
        for r in range(3):
            W[k, 0, r] = M[r, 0] * ca[k, 0] + M[r, 1] * ca[k, 1] + M[r, 2] * ca[k, 2] + M[r, 3]
            W[k, 1, r] = M[r, 0] * cb[k, 0] + M[r, 1] * cb[k, 1] + M[r, 2] * cb[k, 2] + M[r, 3]
        h = 0.0
        for r in range(3):
            S[k, r] = 0.5 * (W[k, 0, r] + W[k, 1, r])
            h += (W[k, 1, r] - W[k, 0, r]) ** 2
        S[k, 3] = 0.5 * np.sqrt(h) + cr[k]


@njit(cache=True)
def capsule_distances(oM, cj, ca, cb, cr, pairs, out):
    """Signed distances (P,) of the capsule pairs at the joint placements ``oM``."""
    W = np.empty((len(cj), 2, 3))
    S = np.empty((len(cj), 4))
    _capsules_world(oM, cj, ca, cb, cr, W, S)
    for k in range(len(pairs)):
        i, j = pairs[k, 0], pairs[k, 1]
        out[k] = _closest_st(W, i, j)[2] - cr[i] - cr[j]


@njit(cache=True)
def _point_dot(oM, axis, kind, anc, jnt, x, nrm, sign, E, row):
    """row += sign · nrm · ∂x/∂q (x a point moving with joint ``jnt``)."""
    for m in range(len(kind)):
        if not anc[jnt, m]:
            continue
        w = _rot(oM[m], axis[m])
        if kind[m] == 0:
            r = x - oM[m, :3, 3]
            v = nrm[0] * (w[1] * r[2] - w[2] * r[1]) + nrm[1] * (w[2] * r[0] - w[0] * r[2]) \
                + nrm[2] * (w[0] * r[1] - w[1] * r[0])
        else:
            v = nrm @ w
        for a in range(E.shape[1]):
            row[a] += sign * v * E[m, a]


@njit(cache=True)
def _collision(oM, axis, kind, anc, E, cj, ca, cb, cr, pairs, rest, skip, margin, weight, with_j, e_out, J_out, W,
               S):
    """Active collision rows: count, residuals w (margin − d), Jacobians w ∂d/∂q. A pair whose
    bounding spheres lie ``margin`` apart is not looked at further."""
    _capsules_world(oM, cj, ca, cb, cr, W, S)
    k_on = 0
    n = E.shape[1]
    x1 = np.empty(3)
    x2 = np.empty(3)
    nrm = np.empty(3)
    for k in range(len(pairs)):
        if skip[k]:
            continue
        i, j = pairs[k, 0], pairs[k, 1]
        dc = np.sqrt((S[i, 0] - S[j, 0]) ** 2 + (S[i, 1] - S[j, 1]) ** 2 + (S[i, 2] - S[j, 2]) ** 2)
        m = min(margin, rest[k])
        if dc - S[i, 3] - S[j, 3] >= m:
            continue
        s, t, L = _closest_st(W, i, j)
        d = L - cr[i] - cr[j]
        if d >= m:
            continue
        e_out[k_on] = weight * (m - d)
        if with_j:
            for a in range(n):
                J_out[k_on, a] = 0.0
            if L > 1e-9:
                for r in range(3):
                    x1[r] = W[i, 0, r] + s * (W[i, 1, r] - W[i, 0, r])
                    x2[r] = W[j, 0, r] + t * (W[j, 1, r] - W[j, 0, r])
                    nrm[r] = (x1[r] - x2[r]) / L
                _point_dot(oM, axis, kind, anc, cj[i], x1, nrm, weight, E, J_out[k_on])
                _point_dot(oM, axis, kind, anc, cj[j], x2, nrm, -weight, E, J_out[k_on])
        k_on += 1
    return k_on


@njit(cache=True)
def _evaluate(q, kin_parent, kin_place, axis, kind, anc, tip_joint, tip_place, tip_moves, palm_joint, palm_place,
              E, c, targets, pa, pb, pw, pgap, use_coll, cj, ca, cb, cr, pairs, rest, skip, margin, cw, with_j,
              oM, tips, J, ec, Jc, W, S):
    qf = E @ q + c
    _fk(qf, kin_parent, kin_place, axis, kind, oM)
    _tips(oM, axis, kind, tip_joint, tip_place, tip_moves, palm_joint, palm_place, E, tips, J, with_j)
    err = 0.0
    for i in range(len(tip_joint)):
        for r in range(3):
            d = targets[i, r] - tips[i, r]
            err += d * d
    for p in range(len(pa)):
        for r in range(3):
            d = pw[p] * (pgap[p, r] - (tips[pa[p], r] - tips[pb[p], r]))
            err += d * d
    nc = 0
    if use_coll:
        nc = _collision(oM, axis, kind, anc, E, cj, ca, cb, cr, pairs, rest, skip, margin, cw, with_j, ec, Jc, W, S)
        for k in range(nc):
            err += ec[k] * ec[k]
    return err, nc


@njit(cache=True)
def solve(q0, lower, upper, iterations, damping, max_step, tol, extra_iterations,
          kin_parent, kin_place, axis, kind, anc, tip_joint, tip_place, tip_moves, palm_joint, palm_place, E, c,
          targets, pa, pb, pw, pgap, use_coll, cj, ca, cb, cr, pairs, rest, skip, margin, cw):
    """Levenberg-Marquardt on the fingertip, pinch and collision rows, q within [lower, upper]; no
    joint moves more than ``max_step`` per iteration; up to ``extra_iterations`` more while a
    collision row is active at the end."""
    n = len(q0)
    F = len(tip_joint)
    P = len(pa)
    nj = len(kind)
    oM = np.empty((nj, 4, 4))
    tips = np.empty((F, 3))
    J = np.zeros((F, 3, n))
    tips_t = np.empty((F, 3))
    Jt = np.zeros((1, 3, n))
    npairs = len(pairs)
    ec = np.empty(max(npairs, 1))
    Jc = np.zeros((max(npairs, 1), n))
    ect = np.empty(max(npairs, 1))
    Jct = np.zeros((1, n))
    W = np.empty((max(len(cj), 1), 2, 3))
    S = np.empty((max(len(cj), 1), 4))
    q = np.minimum(np.maximum(q0, lower), upper)
    err, nc = _evaluate(q, kin_parent, kin_place, axis, kind, anc, tip_joint, tip_place, tip_moves, palm_joint,
                        palm_place, E, c, targets, pa, pb, pw, pgap, use_coll, cj, ca, cb, cr, pairs, rest, skip, margin,
                        cw, True, oM, tips, J, ec, Jc, W, S)
    lam = damping
    budget = iterations
    extended = False
    it = 0
    A = np.empty((n, n))
    g = np.empty(n)
    while it < budget:
        A[:] = 0.0
        g[:] = 0.0
        for i in range(F):
            for r in range(3):
                e = targets[i, r] - tips[i, r]
                for a in range(n):
                    ja = J[i, r, a]
                    if ja == 0.0:
                        continue
                    g[a] += ja * e
                    for b in range(n):
                        A[a, b] += ja * J[i, r, b]
        for p in range(P):
            w = pw[p]
            for r in range(3):
                e = w * (pgap[p, r] - (tips[pa[p], r] - tips[pb[p], r]))
                for a in range(n):
                    ja = w * (J[pa[p], r, a] - J[pb[p], r, a])
                    if ja == 0.0:
                        continue
                    g[a] += ja * e
                    for b in range(n):
                        A[a, b] += ja * w * (J[pa[p], r, b] - J[pb[p], r, b])
        for k in range(nc):
            for a in range(n):
                ja = Jc[k, a]
                if ja == 0.0:
                    continue
                g[a] += ja * ec[k]
                for b in range(n):
                    A[a, b] += ja * Jc[k, b]
        ok = False
        q_new = q
        err_new = err
        for _ in range(6):
            M = A.copy()
            for a in range(n):
                M[a, a] += lam
            dq = np.linalg.solve(M, g)
            # joints at a limit that the step pushes further out stay there: solve for the others
            # (a clamped step lost most of its progress: Shadow's ring pinch took 100 iterations)
            fixed = 0
            g2 = g.copy()
            for a in range(n):
                if (q[a] <= lower[a] and dq[a] < 0.0) or (q[a] >= upper[a] and dq[a] > 0.0):
                    fixed += 1
                    for b in range(n):
                        M[a, b] = 0.0
                        M[b, a] = 0.0
                    M[a, a] = 1.0
                    g2[a] = 0.0
            if fixed:
                dq = np.linalg.solve(M, g2)
            mx = np.abs(dq).max()
            if mx > max_step:
                dq *= max_step / mx
            q_new = np.minimum(np.maximum(q + dq, lower), upper)
            err_new, _ = _evaluate(q_new, kin_parent, kin_place, axis, kind, anc, tip_joint, tip_place, tip_moves,
                                   palm_joint, palm_place, E, c, targets, pa, pb, pw, pgap, use_coll, cj, ca, cb, cr,
                                   pairs, rest, skip, margin, cw, False, oM, tips_t, Jt, ect, Jct, W, S)
            if err_new < err:
                lam = max(lam * 0.3, 1e-7)
                ok = True
                break
            lam *= 10.0
        if not ok:
            break
        converged = err - err_new < tol * tol
        q = q_new
        err = err_new
        it += 1
        if converged or it >= budget:
            if not use_coll or extended or extra_iterations <= 0:
                break
            # the end: is any pair still closer than its margin? then a few more iterations
            _, nc = _evaluate(q, kin_parent, kin_place, axis, kind, anc, tip_joint, tip_place, tip_moves, palm_joint,
                              palm_place, E, c, targets, pa, pb, pw, pgap, use_coll, cj, ca, cb, cr, pairs, rest, skip,
                              margin, cw, False, oM, tips_t, Jt, ect, Jct, W, S)
            if nc == 0:
                break
            extended = True
            budget = it + extra_iterations
        err, nc = _evaluate(q, kin_parent, kin_place, axis, kind, anc, tip_joint, tip_place, tip_moves, palm_joint,
                            palm_place, E, c, targets, pa, pb, pw, pgap, use_coll, cj, ca, cb, cr, pairs, rest, skip,
                            margin, cw, True, oM, tips, J, ec, Jc, W, S)
    return q


@njit(cache=True)
def fingertips(q, kin_parent, kin_place, axis, kind, tip_joint, tip_place, tip_moves, palm_joint, palm_place, E, c):
    oM = np.empty((len(kind), 4, 4))
    tips = np.empty((len(tip_joint), 3))
    J = np.zeros((1, 3, 1))
    _fk(E @ q + c, kin_parent, kin_place, axis, kind, oM)
    _tips(oM, axis, kind, tip_joint, tip_place, tip_moves, palm_joint, palm_place, E, tips, J, False)
    return tips


@njit(cache=True)
def fingertip_jacobians(q, kin_parent, kin_place, axis, kind, tip_joint, tip_place, tip_moves, palm_joint,
                        palm_place, E, c):
    oM = np.empty((len(kind), 4, 4))
    tips = np.empty((len(tip_joint), 3))
    J = np.zeros((len(tip_joint), 3, E.shape[1]))
    _fk(E @ q + c, kin_parent, kin_place, axis, kind, oM)
    _tips(oM, axis, kind, tip_joint, tip_place, tip_moves, palm_joint, palm_place, E, tips, J, True)
    return tips, J


@njit(cache=True)
def pair_distances(q, kin_parent, kin_place, axis, kind, E, c, cj, ca, cb, cr, pairs):
    oM = np.empty((len(kind), 4, 4))
    _fk(E @ q + c, kin_parent, kin_place, axis, kind, oM)
    out = np.empty(len(pairs))
    capsule_distances(oM, cj, ca, cb, cr, pairs, out)
    return out


@njit(cache=True)
def pair_rows(q, kin_parent, kin_place, axis, kind, anc, E, c, cj, ca, cb, cr, pairs, margin):
    """Every pair closer than ``margin``: (indices, distances, ∂d/∂q rows)."""
    oM = np.empty((len(kind), 4, 4))
    _fk(E @ q + c, kin_parent, kin_place, axis, kind, oM)
    d = np.empty(len(pairs))
    capsule_distances(oM, cj, ca, cb, cr, pairs, d)
    skip = d >= margin
    ec = np.empty(max(len(pairs), 1))
    Jc = np.zeros((max(len(pairs), 1), E.shape[1]))
    nc = _collision(oM, axis, kind, anc, E, cj, ca, cb, cr, pairs, np.full(len(pairs), np.inf), skip, margin, 1.0,
                    True, ec, Jc,
                    np.empty((max(len(cj), 1), 2, 3)), np.empty((max(len(cj), 1), 4)))
    return np.nonzero(~skip)[0], d[~skip], Jc[:nc].copy()
