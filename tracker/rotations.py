"""Rotation helpers: SO(3) exponential map, its left Jacobian, quaternions (w, x, y, z)."""
from __future__ import annotations

import numpy as np

_EPS = 1e-9


def skew(v: np.ndarray) -> np.ndarray:
    """Cross-product matrix [v]x of a 3-vector, so that skew(a) @ b == cross(a, b)."""
    x, y, z = v
    return np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])


def exp_so3(r: np.ndarray) -> np.ndarray:
    """Rotation matrix of the rotation vector r (axis * angle, radians), by Rodrigues' formula."""
    r = np.asarray(r, dtype=float)
    a = float(np.linalg.norm(r))
    K = skew(r)
    if a < 1e-6:
        return np.eye(3) + K + 0.5 * K @ K
    return np.eye(3) + (np.sin(a) / a) * K + ((1.0 - np.cos(a)) / (a * a)) * K @ K


def log_so3(R: np.ndarray) -> np.ndarray:
    """Rotation vector (radians) of a rotation matrix; the inverse of exp_so3 for angles below pi."""
    q = quat_from_matrix(R)
    w, v = q[0], q[1:]
    s = float(np.linalg.norm(v))
    if s < 1e-12:
        return 2.0 * v
    angle = 2.0 * np.arctan2(s, w)
    if angle > np.pi:  # take the short way round
        angle -= 2.0 * np.pi
    return v / s * angle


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
    R = np.asarray(R, dtype=float)
    tr = np.trace(R)
    if tr > 0:
        s = 2.0 * np.sqrt(tr + 1.0)
        q = np.array([0.25 * s, (R[2, 1] - R[1, 2]) / s, (R[0, 2] - R[2, 0]) / s, (R[1, 0] - R[0, 1]) / s])
    elif R[0, 0] > R[1, 1] and R[0, 0] > R[2, 2]:
        s = 2.0 * np.sqrt(1.0 + R[0, 0] - R[1, 1] - R[2, 2])
        q = np.array([(R[2, 1] - R[1, 2]) / s, 0.25 * s, (R[0, 1] + R[1, 0]) / s, (R[0, 2] + R[2, 0]) / s])
    elif R[1, 1] > R[2, 2]:
        s = 2.0 * np.sqrt(1.0 + R[1, 1] - R[0, 0] - R[2, 2])
        q = np.array([(R[0, 2] - R[2, 0]) / s, (R[0, 1] + R[1, 0]) / s, 0.25 * s, (R[1, 2] + R[2, 1]) / s])
    else:
        s = 2.0 * np.sqrt(1.0 + R[2, 2] - R[0, 0] - R[1, 1])
        q = np.array([(R[1, 0] - R[0, 1]) / s, (R[0, 2] + R[2, 0]) / s, (R[1, 2] + R[2, 1]) / s, 0.25 * s])
    q /= np.linalg.norm(q)
    return q if q[0] >= 0 else -q


def quats_from_matrices(R: np.ndarray) -> np.ndarray:
    """Unit quaternions (N, 4) as (w, x, y, z), w >= 0, of rotation matrices (N, 3, 3): Shepperd's
    method for all at once (each row takes the best-conditioned of its four formulas)."""
    R = np.asarray(R, dtype=float)
    m00, m11, m22 = R[:, 0, 0], R[:, 1, 1], R[:, 2, 2]
    # 4·q_i² for i = w, x, y, z
    diag = np.stack([1 + m00 + m11 + m22, 1 + m00 - m11 - m22, 1 - m00 + m11 - m22, 1 - m00 - m11 + m22], axis=1)
    k = np.argmax(diag, axis=1)
    s = 2.0 * np.sqrt(np.maximum(diag[np.arange(len(R)), k], 1e-300))
    d21, d02, d10 = R[:, 2, 1] - R[:, 1, 2], R[:, 0, 2] - R[:, 2, 0], R[:, 1, 0] - R[:, 0, 1]
    s01, s02, s12 = R[:, 0, 1] + R[:, 1, 0], R[:, 0, 2] + R[:, 2, 0], R[:, 1, 2] + R[:, 2, 1]
    cand = np.stack([
        np.stack([0.25 * s, d21 / s, d02 / s, d10 / s], axis=1),
        np.stack([d21 / s, 0.25 * s, s01 / s, s02 / s], axis=1),
        np.stack([d02 / s, s01 / s, 0.25 * s, s12 / s], axis=1),
        np.stack([d10 / s, s02 / s, s12 / s, 0.25 * s], axis=1),
    ], axis=1)  # (N, 4 formulas, 4)
    q = cand[np.arange(len(R)), k]
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    return np.where(q[:, :1] < 0, -q, q)
