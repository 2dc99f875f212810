"""Rotation helpers: SO(3) exponential map, its left Jacobian, quaternions (w, x, y, z)."""
from __future__ import annotations

import numpy as np
from numba import njit

_EPS = 1e-9


def perpendicular(v: np.ndarray) -> np.ndarray:
    """A unit vector perpendicular to ``v`` (any one: v × the coordinate axis least along v)."""
    a = np.zeros(3)
    a[int(np.argmin(np.abs(v)))] = 1.0
    w = np.cross(v, a)
    return w / np.linalg.norm(w)


def skew(v: np.ndarray) -> np.ndarray:
    """Cross-product matrix [v]x of a 3-vector, so that skew(a) @ b == cross(a, b)."""
    x, y, z = v
    return np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])


def exp_so3(r: np.ndarray) -> np.ndarray:
    """Rotation matrix of the rotation vector r (axis * angle, radians), by Rodrigues' formula."""
    out = np.empty((3, 3))
    _exp_so3_kernel(np.asarray(r, dtype=np.float64).reshape(3), out)
    return out


def log_so3(R: np.ndarray) -> np.ndarray:
    """Rotation vector (radians) of a rotation matrix; the inverse of exp_so3 for angles below pi."""
    out = np.empty(3)
    _log_so3_kernel(np.asarray(R, dtype=np.float64).reshape(3, 3), out)
    return out


# Compiled: the initialisation converts some hundred hypotheses a frame (about 11 and 20 us a
# call in numpy, 1 us compiled); exp by the formula of ``skew``, log through ``_quat_of``.
@njit(cache=True, nogil=True)
def _exp_so3_kernel(r, out):
    x, y, z = r[0], r[1], r[2]
    a = np.sqrt(x * x + y * y + z * z)
    if a < 1e-6:
        c1, c2 = 1.0, 0.5
    else:
        c1, c2 = np.sin(a) / a, (1.0 - np.cos(a)) / (a * a)
    # I + c1 K + c2 K², K = [r]x; K² = r rᵀ - |r|² I
    n2 = x * x + y * y + z * z
    out[0, 0] = 1.0 + c2 * (x * x - n2)
    out[1, 1] = 1.0 + c2 * (y * y - n2)
    out[2, 2] = 1.0 + c2 * (z * z - n2)
    out[0, 1] = -c1 * z + c2 * x * y
    out[1, 0] = c1 * z + c2 * x * y
    out[0, 2] = c1 * y + c2 * x * z
    out[2, 0] = -c1 * y + c2 * x * z
    out[1, 2] = -c1 * x + c2 * y * z
    out[2, 1] = c1 * x + c2 * y * z


@njit(cache=True, nogil=True)
def _quat_of(m):
    """(w, x, y, z), unit, w >= 0, of the rotation matrix m (Shepperd's method: the trace's formula
    when it is positive, else the one of the largest diagonal element)."""
    tr = m[0, 0] + m[1, 1] + m[2, 2]
    if tr > 0:
        s = 2.0 * np.sqrt(tr + 1.0)
        w, x, y, z = 0.25 * s, (m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s
    elif m[0, 0] > m[1, 1] and m[0, 0] > m[2, 2]:
        s = 2.0 * np.sqrt(1.0 + m[0, 0] - m[1, 1] - m[2, 2])
        w, x, y, z = (m[2, 1] - m[1, 2]) / s, 0.25 * s, (m[0, 1] + m[1, 0]) / s, (m[0, 2] + m[2, 0]) / s
    elif m[1, 1] > m[2, 2]:
        s = 2.0 * np.sqrt(1.0 + m[1, 1] - m[0, 0] - m[2, 2])
        w, x, y, z = (m[0, 2] - m[2, 0]) / s, (m[0, 1] + m[1, 0]) / s, 0.25 * s, (m[1, 2] + m[2, 1]) / s
    else:
        s = 2.0 * np.sqrt(1.0 + m[2, 2] - m[0, 0] - m[1, 1])
        w, x, y, z = (m[1, 0] - m[0, 1]) / s, (m[0, 2] + m[2, 0]) / s, (m[1, 2] + m[2, 1]) / s, 0.25 * s
    n = np.sqrt(w * w + x * x + y * y + z * z)
    if w < 0:
        n = -n
    return w / n, x / n, y / n, z / n


@njit(cache=True, nogil=True)
def _log_so3_kernel(m, out):
    w, x, y, z = _quat_of(m)
    sv = np.sqrt(x * x + y * y + z * z)
    if sv < 1e-12:
        out[0], out[1], out[2] = 2.0 * x, 2.0 * y, 2.0 * z
        return
    angle = 2.0 * np.arctan2(sv, w)  # at most pi: w >= 0 (the short way round)
    out[0], out[1], out[2] = x / sv * angle, y / sv * angle, z / sv * angle


def left_jacobian_so3(r: np.ndarray) -> np.ndarray:
    """Left Jacobian J_l(r) of SO(3): exp(r + dr) = exp(J_l(r) dr) exp(r) to first order."""
    r = np.asarray(r, dtype=float)
    a = float(np.linalg.norm(r))
    K = skew(r)
    if a < 1e-5:
        return np.eye(3) + 0.5 * K + (1.0 / 6.0) * K @ K
    return (np.eye(3) + ((1.0 - np.cos(a)) / (a * a)) * K + ((a - np.sin(a)) / (a ** 3)) * K @ K)


def rot_x(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def rot_y(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def rot_z(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def quat_to_matrix(q: np.ndarray) -> np.ndarray:
    """Rotation matrix of a unit quaternion q = (w, x, y, z)."""
    w, x, y, z = np.asarray(q, dtype=float) / np.linalg.norm(q)
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
    ])


def quat_from_matrix(R: np.ndarray) -> np.ndarray:
    """Unit quaternion (w, x, y, z), w >= 0, of a rotation matrix (Shepperd's method)."""
    w, x, y, z = _quat_of(np.asarray(R, dtype=np.float64).reshape(3, 3))
    return np.array([w, x, y, z])


def quats_from_matrices(R: np.ndarray) -> np.ndarray:
    """Unit quaternions (N, 4) as (w, x, y, z), w >= 0, of rotation matrices (N, 3, 3): Shepperd's
    method (each row takes the best-conditioned of its four formulas), compiled: the recorder
    converts the 17 bone frames of every frame, where numpy's per-call overhead dominated."""
    R = np.ascontiguousarray(R, dtype=np.float64)
    out = np.empty((len(R), 4))
    _quats_kernel(R, out)
    return out


@njit(cache=True, nogil=True)
def _quats_kernel(R, out):
    for i in range(R.shape[0]):
        m = R[i]
        t = (1.0 + m[0, 0] + m[1, 1] + m[2, 2], 1.0 + m[0, 0] - m[1, 1] - m[2, 2],
             1.0 - m[0, 0] + m[1, 1] - m[2, 2], 1.0 - m[0, 0] - m[1, 1] + m[2, 2])
        k = 0
        for j in range(1, 4):
            if t[j] > t[k]:
                k = j
        s = 2.0 * np.sqrt(max(t[k], 1e-300))
        if k == 0:
            w, x, y, z = 0.25 * s, (m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s
        elif k == 1:
            w, x, y, z = (m[2, 1] - m[1, 2]) / s, 0.25 * s, (m[0, 1] + m[1, 0]) / s, (m[0, 2] + m[2, 0]) / s
        elif k == 2:
            w, x, y, z = (m[0, 2] - m[2, 0]) / s, (m[0, 1] + m[1, 0]) / s, 0.25 * s, (m[1, 2] + m[2, 1]) / s
        else:
            w, x, y, z = (m[1, 0] - m[0, 1]) / s, (m[0, 2] + m[2, 0]) / s, (m[1, 2] + m[2, 1]) / s, 0.25 * s
        n = np.sqrt(w * w + x * x + y * y + z * z)
        if w < 0:
            n = -n
        out[i, 0], out[i, 1], out[i, 2], out[i, 3] = w / n, x / n, y / n, z / n
