"""Kinematic hand model: 16 joints, 22 posture DoF + 6 global pose DoF = 28 parameters.

Parameter vector θ ∈ R^28 (DESIGN.md): θ[0:3] translation of the root (wrist) frame in the
parent (camera) frame, metres; θ[3:6] rotation vector of the root frame, radians; θ[6:28] the 22
posture angles in ``POSTURE_NAMES`` order, radians.

Hand frame (right hand, at the wrist): x distal (wrist → middle finger), y radial (towards the
thumb), z dorsal (out of the back of the hand), so the palm faces -z. Flexion is a positive
rotation about a joint's local y axis (it curls the finger towards the palm), abduction a
rotation about its local z axis (positive towards the thumb). A left hand is the mirror image
y → -y of the right one, applied between the posture chain and the global pose.

Frames ("bones"): 0 the forearm (the root frame itself, moved by the global pose alone), 1 the
palm (after the two wrist DoF), then three per finger in FINGERS order (proximal, middle, distal
phalanx; for the thumb metacarpal, proximal, distal). A point on the surface is attached to one
bone and given in that bone's frame; forward kinematics is the product of local transforms
(paper eq. 1) and the Jacobian of such a point is analytic (``HandModel.jacobian``).
"""
from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import NamedTuple

import numpy as np
from numba import njit

from tracker.model.rotations import rot_x, rot_y, rot_z

FINGERS: tuple[str, ...] = ("thumb", "index", "middle", "ring", "pinky")
POSE_NAMES: tuple[str, ...] = ("tx", "ty", "tz", "rx", "ry", "rz")
_JOINTS_OF = {"thumb": ("cmc", "mcp", "ip")}
for _f in FINGERS[1:]:
    _JOINTS_OF[_f] = ("mcp", "pip", "dip")

POSTURE_NAMES: tuple[str, ...] = ("wrist_flex", "wrist_abd") + tuple(
    name
    for f in FINGERS
    for name in (f"{f}_{_JOINTS_OF[f][0]}_flex", f"{f}_{_JOINTS_OF[f][0]}_abd",
                 f"{f}_{_JOINTS_OF[f][1]}_flex", f"{f}_{_JOINTS_OF[f][2]}_flex")
)
PARAM_NAMES: tuple[str, ...] = POSE_NAMES + POSTURE_NAMES
N_POSE = 6
N_POSTURE = 22
N_PARAMS = 28
#: the keypoints (MediaPipe order) whose mean is the palm's centre: the wrist and the four knuckles
PALM_KEYPOINTS = (0, 5, 9, 13, 17)
assert len(POSTURE_NAMES) == N_POSTURE

#: The 16 joints: the wrist, then three per finger.
JOINT_NAMES: tuple[str, ...] = ("wrist",) + tuple(f"{f}_{j}" for f in FINGERS for j in _JOINTS_OF[f])
N_JOINTS = 16
N_BONES = 17  # forearm + palm + 15 phalanges
BONE_NAMES: tuple[str, ...] = ("forearm", "palm") + tuple(f"{f}_{i}" for f in FINGERS for i in (1, 2, 3))
#: Indices of the five fingertips among the 21 MediaPipe keypoints.
FINGERTIP_KEYPOINTS = (4, 8, 12, 16, 20)

_DEG = np.pi / 180.0

# Anatomical joint limits in degrees (lower, upper), per posture parameter.
_LIMITS_DEG: dict[str, tuple[float, float]] = {
    "wrist_flex": (-70.0, 80.0),
    "wrist_abd": (-35.0, 25.0),
    "thumb_cmc_flex": (-25.0, 60.0),
    "thumb_cmc_abd": (-30.0, 45.0),
    "thumb_mcp_flex": (-10.0, 65.0),
    "thumb_ip_flex": (-20.0, 85.0),
}
for _f in FINGERS[1:]:
    _LIMITS_DEG[f"{_f}_mcp_flex"] = (-25.0, 95.0)
    _LIMITS_DEG[f"{_f}_mcp_abd"] = (-25.0, 25.0)
    _LIMITS_DEG[f"{_f}_pip_flex"] = (-5.0, 110.0)
    _LIMITS_DEG[f"{_f}_dip_flex"] = (-10.0, 90.0)


def _default_base_positions() -> dict[str, tuple[float, float, float]]:
    # Finger base joints in the palm frame, metres (thumb: the CMC joint).
    return {
        "thumb": (0.022, 0.024, -0.010),
        "index": (0.092, 0.024, 0.0),
        "middle": (0.095, 0.003, 0.0),
        "ring": (0.089, -0.017, 0.0),
        "pinky": (0.080, -0.035, 0.0),
    }


def _default_lengths() -> dict[str, tuple[float, float, float]]:
    # Segment lengths, metres: thumb metacarpal/proximal/distal, fingers proximal/middle/distal.
    return {
        "thumb": (0.044, 0.032, 0.028),
        "index": (0.042, 0.025, 0.021),
        "middle": (0.046, 0.029, 0.023),
        "ring": (0.043, 0.027, 0.022),
        "pinky": (0.034, 0.020, 0.020),
    }


def _default_radii() -> dict[str, tuple[float, float]]:
    # Finger radius at the base joint and at the tip, metres.
    return {
        "thumb": (0.0115, 0.0085),
        "index": (0.0095, 0.0075),
        "middle": (0.0097, 0.0077),
        "ring": (0.0092, 0.0073),
        "pinky": (0.0083, 0.0066),
    }


def _default_splay() -> dict[str, float]:
    # Rest abduction of each finger at zero posture, degrees (fingers fan out slightly).
    return {"thumb": 40.0, "index": 6.0, "middle": 0.0, "ring": -6.0, "pinky": -12.0}


@dataclass(frozen=True)
class HandShape:
    """Shape parameters of a hand. All lengths in metres before ``scale`` is applied.

    ``scale`` multiplies every length and width; ``lengths`` are per-segment, ``radii`` per
    finger (base, tip), ``palm_half_thickness`` the palm's half thickness.
    """

    scale: float = 1.0
    base_positions: dict = field(default_factory=_default_base_positions)
    lengths: dict = field(default_factory=_default_lengths)
    radii: dict = field(default_factory=_default_radii)
    splay_deg: dict = field(default_factory=_default_splay)
    thumb_roll_deg: float = -65.0  # roll of the thumb about its own axis: its pad faces the fingers
    thumb_pitch_deg: float = 25.0  # thumb metacarpal tilted towards the palm side
    palm_half_thickness: float = 0.0125
    forearm_length: float = 0.07
    forearm_radius: float = 0.024

    def __post_init__(self) -> None:
        if not (np.isfinite(self.scale) and self.scale > 0):
            raise ValueError(f"HandShape.scale must be a positive number, got {self.scale!r}")
        for name in ("base_positions", "lengths", "radii", "splay_deg"):
            d = getattr(self, name)
            missing = [f for f in FINGERS if f not in d]
            if missing:
                raise ValueError(f"HandShape.{name} lacks fingers {missing}")
        for f in FINGERS:
            if any(not (v > 0) for v in self.lengths[f]) or len(self.lengths[f]) != 3:
                raise ValueError(f"HandShape.lengths[{f!r}] must be three positive lengths")
            if any(not (v > 0) for v in self.radii[f]) or len(self.radii[f]) != 2:
                raise ValueError(f"HandShape.radii[{f!r}] must be two positive radii")

    def variant(self, scale: float = 1.0, length_factors: dict | None = None,
                width_factor: float = 1.0, splay_offset_deg: float = 0.0) -> "HandShape":
        """A hand of another size or proportion: scale, per-finger length factors, widths."""
        length_factors = length_factors or {}
        lengths = {f: tuple(v * length_factors.get(f, 1.0) for v in self.lengths[f]) for f in FINGERS}
        radii = {f: tuple(v * width_factor for v in self.radii[f]) for f in FINGERS}
        splay = {f: self.splay_deg[f] + splay_offset_deg * (i - 2) / 2.0 for i, f in enumerate(FINGERS)}
        return replace(self, scale=self.scale * scale, lengths=lengths, radii=radii, splay_deg=splay,
                       palm_half_thickness=self.palm_half_thickness * width_factor,
                       forearm_radius=self.forearm_radius * width_factor)


class Capsule(NamedTuple):
    """A round cone attached to a bone: segment p0→p1 (bone frame, metres), radii r0, r1."""

    bone: int
    p0: np.ndarray
    p1: np.ndarray
    r0: float
    r1: float


class HandPose(NamedTuple):
    """Result of forward kinematics at one θ.

    ``frames``: (17, 4, 4) bone frames in the parent (camera) frame. ``root_frames``: the same in
    the right-handed root frame before mirroring and global pose. ``axes``/``origins``: (22, 3)
    posture DoF axes and their joint origins in the root frame. ``R``, ``t``: global pose;
    ``M``: R·S, the linear map from the root frame into the camera frame (S is the mirror).
    """

    theta: np.ndarray
    frames: np.ndarray
    root_frames: np.ndarray
    axes: np.ndarray
    origins: np.ndarray
    R: np.ndarray
    t: np.ndarray
    M: np.ndarray
    rotvec_jacobian: np.ndarray
    origin_x_axis: np.ndarray  # (22, 3) o_k × ω_k, for the Jacobians


@njit(cache=True)
def _so3(r, R, Jl):
    # Rodrigues' exponential and the left Jacobian of SO(3) at the rotation vector r.
    a2 = r[0] * r[0] + r[1] * r[1] + r[2] * r[2]
    a = np.sqrt(a2)
    K = np.array([[0.0, -r[2], r[1]], [r[2], 0.0, -r[0]], [-r[1], r[0], 0.0]])
    K2 = K @ K
    if a < 1e-5:
        A, B, C = 1.0 - a2 / 6.0, 0.5 - a2 / 24.0, 1.0 / 6.0 - a2 / 120.0
    else:
        A, B, C = np.sin(a) / a, (1.0 - np.cos(a)) / a2, (a - np.sin(a)) / (a2 * a)
    for i in range(3):
        for j in range(3):
            e = 1.0 if i == j else 0.0
            R[i, j] = e + A * K[i, j] + B * K2[i, j]
            Jl[i, j] = e + B * K[i, j] + C * K2[i, j]


@njit(cache=True)
def _fk_all(theta, parent, local_fixed, dof_param, dof_axis, S, root, axes, origins, oxw, R, Jl, M, frames):
    _fk_chain(theta, parent, local_fixed, dof_param, dof_axis, root, axes, origins)
    for k in range(axes.shape[0]):
        o, w = origins[k], axes[k]
        oxw[k, 0] = o[1] * w[2] - o[2] * w[1]
        oxw[k, 1] = o[2] * w[0] - o[0] * w[2]
        oxw[k, 2] = o[0] * w[1] - o[1] * w[0]
    _so3(theta[3:6], R, Jl)
    M[:, :] = R @ S
    for b in range(root.shape[0]):
        frames[b, :3, :3] = M @ np.ascontiguousarray(root[b, :3, :3]) @ S  # keep frames proper rotations
        for i in range(3):
            frames[b, i, 3] = M[i, 0] * root[b, 0, 3] + M[i, 1] * root[b, 1, 3] + M[i, 2] * root[b, 2, 3] + theta[i]
        frames[b, 3, 0] = 0.0
        frames[b, 3, 1] = 0.0
        frames[b, 3, 2] = 0.0
        frames[b, 3, 3] = 1.0


@njit(cache=True)
def _fk_chain(theta, parent, local_fixed, dof_param, dof_axis, root, axes, origins):
    # Product of local transforms down the tree (bones are ordered parents first).
    root[0] = np.eye(4)
    for b in range(1, root.shape[0]):
        T = root[parent[b]] @ local_fixed[b]
        for j in range(2):
            prm = dof_param[b, j]
            if prm < 0:
                break
            k = prm - 6
            c, s = np.cos(theta[prm]), np.sin(theta[prm])
            if dof_axis[b, j] == 2:  # rotation about local z
                axes[k, 0], axes[k, 1], axes[k, 2] = T[0, 2], T[1, 2], T[2, 2]
                for r in range(3):
                    x, y = T[r, 0], T[r, 1]
                    T[r, 0] = c * x + s * y
                    T[r, 1] = -s * x + c * y
            else:  # rotation about local y
                axes[k, 0], axes[k, 1], axes[k, 2] = T[0, 1], T[1, 1], T[2, 1]
                for r in range(3):
                    x, z = T[r, 0], T[r, 2]
                    T[r, 0] = c * x - s * z
                    T[r, 2] = s * x + c * z
            origins[k, 0], origins[k, 1], origins[k, 2] = T[0, 3], T[1, 3], T[2, 3]
        root[b] = T


@njit(cache=True)
def _points_kernel(root, bones, local, M, t, out):
    # camera frame: M (F_b [local; 1]) + t, F_b the bone's frame in the root frame. The root-frame
    # point is written out rather than taken from ``_root_point``: that helper is compiled with
    # fastmath for the Jacobians, and these points must round as numpy does (docs/architecture.md:
    # with fastmath a retargeting test flipped)
    for i in range(bones.shape[0]):
        b = bones[i]
        q0 = root[b, 0, 0] * local[i, 0] + root[b, 0, 1] * local[i, 1] + root[b, 0, 2] * local[i, 2] + root[b, 0, 3]
        q1 = root[b, 1, 0] * local[i, 0] + root[b, 1, 1] * local[i, 1] + root[b, 1, 2] * local[i, 2] + root[b, 1, 3]
        q2 = root[b, 2, 0] * local[i, 0] + root[b, 2, 1] * local[i, 1] + root[b, 2, 2] * local[i, 2] + root[b, 2, 3]
        for a in range(3):
            out[i, a] = M[a, 0] * q0 + M[a, 1] * q1 + M[a, 2] * q2 + t[a]


@njit(cache=True, fastmath=True, inline="always")
def _root_point(root, b, local, i):
    """Point i's root-frame position F_b [local_i; 1] (right-handed model coordinates)."""
    q0 = root[b, 0, 0] * local[i, 0] + root[b, 0, 1] * local[i, 1] + root[b, 0, 2] * local[i, 2] + root[b, 0, 3]
    q1 = root[b, 1, 0] * local[i, 0] + root[b, 1, 1] * local[i, 1] + root[b, 1, 2] * local[i, 2] + root[b, 1, 3]
    q2 = root[b, 2, 0] * local[i, 0] + root[b, 2, 1] * local[i, 1] + root[b, 2, 2] * local[i, 2] + root[b, 2, 3]
    return q0, q1, q2


@njit(cache=True, fastmath=True)
def _jacobian_along_kernel(root, bones, local, d, M, R, S, Jl, axes, oxw, mask, J):
    # Row i: d_i · ∂p_i/∂θ. Translation: d. Rotation vector: -(d × R S q) J_l.
    # Posture k (ancestors only): (q × n')·ω_k + n'·(o_k × ω_k), n' = Mᵀ d, q the root-frame point.
    RS = R @ S
    for i in range(bones.shape[0]):
        b = bones[i]
        q0, q1, q2 = _root_point(root, b, local, i)
        d0, d1, d2 = d[i, 0], d[i, 1], d[i, 2]
        J[i, 0], J[i, 1], J[i, 2] = d0, d1, d2
        r0 = RS[0, 0] * q0 + RS[0, 1] * q1 + RS[0, 2] * q2
        r1 = RS[1, 0] * q0 + RS[1, 1] * q1 + RS[1, 2] * q2
        r2 = RS[2, 0] * q0 + RS[2, 1] * q1 + RS[2, 2] * q2
        c0, c1, c2 = d1 * r2 - d2 * r1, d2 * r0 - d0 * r2, d0 * r1 - d1 * r0
        for j in range(3):
            J[i, 3 + j] = -(c0 * Jl[0, j] + c1 * Jl[1, j] + c2 * Jl[2, j])
        n0 = M[0, 0] * d0 + M[1, 0] * d1 + M[2, 0] * d2
        n1 = M[0, 1] * d0 + M[1, 1] * d1 + M[2, 1] * d2
        n2 = M[0, 2] * d0 + M[1, 2] * d1 + M[2, 2] * d2
        x0, x1, x2 = q1 * n2 - q2 * n1, q2 * n0 - q0 * n2, q0 * n1 - q1 * n0
        for k in range(axes.shape[0]):
            if mask[b, k]:
                J[i, 6 + k] = x0 * axes[k, 0] + x1 * axes[k, 1] + x2 * axes[k, 2] + \
                    n0 * oxw[k, 0] + n1 * oxw[k, 1] + n2 * oxw[k, 2]
            else:
                J[i, 6 + k] = 0.0


@njit(cache=True, fastmath=True)
def _normal_equations_kernel(root, bones, local, normals, res, w_plane, w_point, M, R, S, Jl, axes, oxw, mask,
                             A, b):
    # Per point: its camera-frame Jacobian Jp (3 x 28) on the columns it depends on only (the
    # global 6 and its bone's ancestors' joints: a fingertip moves with 12 of the 28), the
    # point-to-plane row n·Jp and the point-to-point rows Jp, added straight into JᵀWJ (upper
    # triangle) and JᵀWe: no (rows x 28) Jacobian is formed. Returns Σ w e².
    RS = R @ S
    nk = axes.shape[0]
    cols = np.empty(6 + nk, dtype=np.int64)
    Jp = np.empty((3, 6 + nk))
    jn = np.empty(6 + nk)
    energy = 0.0
    for i in range(bones.shape[0]):
        wn, wp = w_plane[i], w_point[i]
        if wn <= 0.0 and wp <= 0.0:
            continue
        bo = bones[i]
        q0, q1, q2 = _root_point(root, bo, local, i)
        r0 = RS[0, 0] * q0 + RS[0, 1] * q1 + RS[0, 2] * q2
        r1 = RS[1, 0] * q0 + RS[1, 1] * q1 + RS[1, 2] * q2
        r2 = RS[2, 0] * q0 + RS[2, 1] * q1 + RS[2, 2] * q2
        n0, n1, n2 = normals[i, 0], normals[i, 1], normals[i, 2]
        e0, e1, e2 = res[i, 0], res[i, 1], res[i, 2]
        en = n0 * e0 + n1 * e1 + n2 * e2
        m = 0
        if wp > 0.0:  # the whole point Jacobian, and the normal's row from it
            for a in range(3):  # translation: the identity
                cols[m] = a
                for row in range(3):
                    Jp[row, m] = 1.0 if row == a else 0.0
                m += 1
            for j in range(3):  # rotation vector: -[R S q]x J_l
                cols[m] = 3 + j
                l0, l1, l2 = Jl[0, j], Jl[1, j], Jl[2, j]
                Jp[0, m] = -(r1 * l2 - r2 * l1)
                Jp[1, m] = -(r2 * l0 - r0 * l2)
                Jp[2, m] = -(r0 * l1 - r1 * l0)
                m += 1
            for k in range(nk):  # joints: M (ω_k × q + o_k × ω_k), ancestors only
                if not mask[bo, k]:
                    continue
                cols[m] = 6 + k
                v0 = axes[k, 1] * q2 - axes[k, 2] * q1 + oxw[k, 0]
                v1 = axes[k, 2] * q0 - axes[k, 0] * q2 + oxw[k, 1]
                v2 = axes[k, 0] * q1 - axes[k, 1] * q0 + oxw[k, 2]
                for row in range(3):
                    Jp[row, m] = M[row, 0] * v0 + M[row, 1] * v1 + M[row, 2] * v2
                m += 1
            for c in range(m):
                jn[c] = n0 * Jp[0, c] + n1 * Jp[1, c] + n2 * Jp[2, c]
            for c in range(m):
                ca = cols[c]
                b[ca] += wn * jn[c] * en + wp * (Jp[0, c] * e0 + Jp[1, c] * e1 + Jp[2, c] * e2)
                for d in range(c, m):
                    A[ca, cols[d]] += wn * jn[c] * jn[d] + wp * (Jp[0, c] * Jp[0, d] + Jp[1, c] * Jp[1, d] +
                                                                 Jp[2, c] * Jp[2, d])
        else:  # the normal's row alone (as ``_jacobian_along_kernel`` forms it)
            jn[0], jn[1], jn[2] = n0, n1, n2
            cols[0], cols[1], cols[2] = 0, 1, 2
            c0, c1, c2 = n1 * r2 - n2 * r1, n2 * r0 - n0 * r2, n0 * r1 - n1 * r0
            for j in range(3):
                cols[3 + j] = 3 + j
                jn[3 + j] = -(c0 * Jl[0, j] + c1 * Jl[1, j] + c2 * Jl[2, j])
            m = 6
            p0 = M[0, 0] * n0 + M[1, 0] * n1 + M[2, 0] * n2
            p1 = M[0, 1] * n0 + M[1, 1] * n1 + M[2, 1] * n2
            p2 = M[0, 2] * n0 + M[1, 2] * n1 + M[2, 2] * n2
            x0, x1, x2 = q1 * p2 - q2 * p1, q2 * p0 - q0 * p2, q0 * p1 - q1 * p0
            for k in range(nk):
                if mask[bo, k]:
                    cols[m] = 6 + k
                    jn[m] = x0 * axes[k, 0] + x1 * axes[k, 1] + x2 * axes[k, 2] + \
                        p0 * oxw[k, 0] + p1 * oxw[k, 1] + p2 * oxw[k, 2]
                    m += 1
            for c in range(m):
                ca = cols[c]
                wj = wn * jn[c]
                b[ca] += wj * en
                for d in range(c, m):
                    A[ca, cols[d]] += wj * jn[d]
        energy += wn * en * en + wp * (e0 * e0 + e1 * e1 + e2 * e2)
    for c in range(A.shape[0]):  # the lower triangle from the upper
        for d in range(c + 1, A.shape[0]):
            A[d, c] = A[c, d]
    return energy


class HandModel:
    """The 28-parameter kinematic hand. ``side`` is "right" or "left" (mirrored)."""

    def __init__(self, shape: HandShape | None = None, side: str = "right") -> None:
        if side not in ("right", "left"):
            raise ValueError(f"side must be 'right' or 'left', got {side!r}")
        self.shape = shape or HandShape()
        self.side = side
        self.mirror = np.diag([1.0, -1.0 if side == "left" else 1.0, 1.0])
        s = self.shape.scale
        # Per bone: parent bone, fixed local transform (offset · rest rotation), list of (param, axis).
        self.parent = np.full(N_BONES, -1, dtype=int)
        self.local_fixed = np.tile(np.eye(4), (N_BONES, 1, 1))
        self.dofs: list[list[tuple[int, str]]] = [[] for _ in range(N_BONES)]
        self.parent[1] = 0
        self.dofs[1] = [(N_POSE + 1, "z"), (N_POSE + 0, "y")]  # wrist: abduction, then flexion
        self.tip_offset = np.zeros((5, 3))
        for i, f in enumerate(FINGERS):
            b0 = 2 + 3 * i
            p = N_POSE + 2 + 4 * i
            L = np.asarray(self.shape.lengths[f]) * s
            self.parent[b0] = 1
            self.local_fixed[b0, :3, 3] = np.asarray(self.shape.base_positions[f]) * s
            rest = rot_z(self.shape.splay_deg[f] * _DEG)
            if f == "thumb":
                rest = rest @ rot_y(self.shape.thumb_pitch_deg * _DEG) @ rot_x(self.shape.thumb_roll_deg * _DEG)
            self.local_fixed[b0, :3, :3] = rest
            self.dofs[b0] = [(p + 1, "z"), (p + 0, "y")]
            for k in (1, 2):
                self.parent[b0 + k] = b0 + k - 1
                self.local_fixed[b0 + k, 0, 3] = L[k - 1]
                self.dofs[b0 + k] = [(p + 1 + k, "y")]
            self.tip_offset[i] = (L[2], 0.0, 0.0)
        # The DoF as arrays for the compiled chain: up to two per bone, axis 1 = y, 2 = z.
        self._dof_param = np.full((N_BONES, 2), -1, dtype=np.int64)
        self._dof_axis = np.zeros((N_BONES, 2), dtype=np.int64)
        for b in range(N_BONES):
            for j, (prm, ax) in enumerate(self.dofs[b]):
                self._dof_param[b, j] = prm
                self._dof_axis[b, j] = 2 if ax == "z" else 1
        # Which posture DoF move which bone (ancestor mask), for the Jacobian.
        self.ancestor_mask = np.zeros((N_BONES, N_POSTURE), dtype=bool)
        for b in range(N_BONES):
            c = b
            while c >= 0:
                for prm, _ in self.dofs[c]:
                    self.ancestor_mask[b, prm - N_POSE] = True
                c = self.parent[c]
        lo = np.array([_LIMITS_DEG[n][0] for n in POSTURE_NAMES]) * _DEG
        hi = np.array([_LIMITS_DEG[n][1] for n in POSTURE_NAMES]) * _DEG
        self.lower = np.concatenate([np.full(N_POSE, -np.inf), lo])
        self.upper = np.concatenate([np.full(N_POSE, np.inf), hi])
        self.keypoint_bones, self.keypoint_local = self._keypoint_attachments()

    # ------------------------------------------------------------------ kinematics
    def forward(self, theta: np.ndarray) -> HandPose:
        """Forward kinematics (paper eq. 1) at θ (28,)."""
        theta = np.asarray(theta, dtype=float)
        if theta.shape != (N_PARAMS,):
            raise ValueError(f"theta must have shape (28,), got {theta.shape}")
        root = np.empty((N_BONES, 4, 4))
        axes = np.zeros((N_POSTURE, 3))
        origins = np.zeros((N_POSTURE, 3))
        oxw = np.empty((N_POSTURE, 3))
        R = np.empty((3, 3))
        Jl = np.empty((3, 3))
        M = np.empty((3, 3))
        frames = np.empty((N_BONES, 4, 4))
        _fk_all(theta, self.parent, self.local_fixed, self._dof_param, self._dof_axis, self.mirror,
                root, axes, origins, oxw, R, Jl, M, frames)
        return HandPose(theta, frames, root, axes, origins, R, theta[0:3].copy(), M, Jl, oxw)

    def points(self, pose: HandPose, bones: np.ndarray, local: np.ndarray) -> np.ndarray:
        """Camera-frame positions (N, 3) of points given in their bones' frames (N, 3)."""
        local = np.ascontiguousarray(local, dtype=np.float64).reshape(-1, 3)
        bones = np.ascontiguousarray(bones, dtype=np.int64).reshape(-1)
        if len(bones) != len(local):
            raise ValueError(f"points: {len(bones)} bones for {len(local)} points")
        out = np.empty((len(local), 3))
        _points_kernel(pose.root_frames, bones, local, pose.M, pose.t, out)
        return out

    def _root_points(self, pose: HandPose, bones: np.ndarray, local: np.ndarray) -> np.ndarray:
        # Bone-frame coordinates are right-handed-model coordinates; mirroring happens afterwards.
        F = pose.root_frames[bones]
        return np.einsum("nij,nj->ni", F[:, :3, :3], local) + F[:, :3, 3]

    def jacobian(self, pose: HandPose, bones: np.ndarray, local: np.ndarray) -> np.ndarray:
        """Analytic Jacobian (N, 3, 28) of camera-frame points w.r.t. θ.

        Columns 0-2: identity (translation). Columns 3-5: -[R q]x J_l(r), q the mirrored root
        point (rotation vector). Columns 6-27: M (ω_k × (p - o_k)) where bone ⊂ descendants of k.
        """
        bones = np.asarray(bones)
        p_root = self._root_points(pose, bones, local)
        n = len(bones)
        J = np.zeros((n, 3, N_PARAMS))
        J[:, 0, 0] = J[:, 1, 1] = J[:, 2, 2] = 1.0
        Rq = (p_root @ self.mirror) @ pose.R.T  # R S p, without translation
        # -[Rq]x @ Jl  : row-wise cross product with each column of Jl
        Jl = pose.rotvec_jacobian
        J[:, :, 3:6] = -np.cross(Rq[:, None, :], Jl.T[None, :, :]).transpose(0, 2, 1)
        d = p_root[:, None, :] - pose.origins[None, :, :]  # (N, 22, 3)
        c = np.cross(pose.axes[None, :, :], d)  # (N, 22, 3) in root frame
        c *= self.ancestor_mask[bones][:, :, None]
        J[:, :, N_POSE:] = np.einsum("ij,nkj->nik", pose.M, c)
        return J

    def jacobian_along(self, pose: HandPose, bones: np.ndarray, local: np.ndarray,
                       directions: np.ndarray) -> np.ndarray:
        """Jacobian (N, 28) of d_i · p_i(θ): each point's motion along its own camera-frame
        direction d_i (e.g. a surface normal, for point-to-plane residuals).

        The same as ``einsum('ni,nik->nk', d, jacobian(...))`` without the (N, 3, 28) array: a
        posture column is ω_k · ((p - o_k) × n') with n' = Mᵀ d in the root frame.
        """
        bones = np.ascontiguousarray(bones, dtype=np.int64)
        d = np.ascontiguousarray(directions, dtype=np.float64)
        J = np.empty((len(bones), N_PARAMS))
        _jacobian_along_kernel(pose.root_frames, bones, np.ascontiguousarray(local, dtype=np.float64), d,
                               pose.M, pose.R, self.mirror, pose.rotvec_jacobian, pose.axes,
                               pose.origin_x_axis, self.ancestor_mask, J)
        return J

    def normal_equations(self, pose: HandPose, bones: np.ndarray, local: np.ndarray, normals: np.ndarray,
                         residuals: np.ndarray, w_plane: np.ndarray, w_point: np.ndarray
                         ) -> tuple[np.ndarray, np.ndarray, float]:
        """JᵀWJ (28, 28), JᵀWe (28,) and Σ w e² of point-to-plane and point-to-point residuals of
        model points (bones (N,), bone-frame ``local`` (N, 3)): per point, one row along its unit
        camera-frame normal (residual n·r, weight ``w_plane``) and three along x, y, z (residual r,
        weight ``w_point``), r = ``residuals`` (N, 3) the target minus the model point (metres).
        The same as stacking ``jacobian_along`` rows, without forming them."""
        n = len(bones)
        for name, a, shape in (("local", local, (n, 3)), ("normals", normals, (n, 3)), ("residuals", residuals, (n, 3)),
                               ("w_plane", w_plane, (n,)), ("w_point", w_point, (n,))):
            if np.shape(a) != shape:
                raise ValueError(f"normal_equations: {name} must have shape {shape} for {n} bones, got {np.shape(a)}")
        A = np.zeros((N_PARAMS, N_PARAMS))
        b = np.zeros(N_PARAMS)
        energy = _normal_equations_kernel(pose.root_frames, np.ascontiguousarray(bones, dtype=np.int64),
                                          np.ascontiguousarray(local, dtype=np.float64),
                                          np.ascontiguousarray(normals, dtype=np.float64),
                                          np.ascontiguousarray(residuals, dtype=np.float64),
                                          np.ascontiguousarray(w_plane, dtype=np.float64),
                                          np.ascontiguousarray(w_point, dtype=np.float64),
                                          pose.M, pose.R, self.mirror, pose.rotvec_jacobian, pose.axes,
                                          pose.origin_x_axis, self.ancestor_mask, A, b)
        return A, b, float(energy)

    def to_local(self, pose: HandPose, bones: np.ndarray, points: np.ndarray) -> np.ndarray:
        """Camera-frame points (N, 3) in the frames of the given bones (the inverse of ``points``)."""
        q = (np.asarray(points, dtype=float) - pose.t) @ pose.M  # M⁻¹ = Mᵀ (M is orthogonal)
        F = pose.root_frames[bones]
        return np.einsum("nji,nj->ni", F[:, :3, :3], q - F[:, :3, 3])

    # ------------------------------------------------------------------ keypoints and limits
    def _keypoint_attachments(self) -> tuple[np.ndarray, np.ndarray]:
        bones = np.zeros(21, dtype=int)
        local = np.zeros((21, 3))
        bones[0] = 1  # wrist: origin of the palm frame
        for i in range(5):
            b0 = 2 + 3 * i
            for k in range(3):
                bones[1 + 4 * i + k] = b0 + k
            bones[4 + 4 * i] = b0 + 2
            local[4 + 4 * i] = self.tip_offset[i]
        return bones, local

    def keypoints(self, theta_or_pose: np.ndarray | HandPose) -> np.ndarray:
        """The 21 keypoints (MediaPipe order) in the camera frame, metres."""
        pose = theta_or_pose if isinstance(theta_or_pose, HandPose) else self.forward(theta_or_pose)
        return self.points(pose, self.keypoint_bones, self.keypoint_local)

    def clamp(self, theta: np.ndarray) -> np.ndarray:
        """θ with the posture angles clipped into the anatomical joint limits."""
        # np.clip's own dispatch costs twice this on a 28-vector (the solver clamps every step)
        return np.minimum(np.maximum(theta, self.lower), self.upper)

    def within_limits(self, theta: np.ndarray, tol: float = 1e-9) -> bool:
        return bool(np.all(theta >= self.lower - tol) and np.all(theta <= self.upper + tol))

    def capsules(self) -> list[Capsule]:
        """The hand's volume as round cones attached to bones (a sphere-mesh-like approximation)."""
        s = self.shape.scale
        caps: list[Capsule] = []
        fr = self.shape.forearm_radius * s
        caps.append(Capsule(0, np.array([-self.shape.forearm_length * s, 0, 0.0]), np.zeros(3), fr * 1.05, fr))
        # Palm: round cones from the wrist region to each finger's base, a thick fan.
        ht = self.shape.palm_half_thickness * s
        for i, f in enumerate(FINGERS):
            base = np.asarray(self.shape.base_positions[f]) * s
            r_base = self.shape.radii[f][0] * s
            if f == "thumb":
                caps.append(Capsule(1, np.array([0.004 * s, 0.006 * s, -0.004 * s]), base, ht, r_base * 1.05))
                continue
            start = np.array([0.012 * s, base[1] * 0.55, 0.0])
            caps.append(Capsule(1, start, base - np.array([0.004 * s, 0, 0]), ht, max(ht * 0.9, r_base)))
        for i, f in enumerate(FINGERS):
            b0 = 2 + 3 * i
            L = np.asarray(self.shape.lengths[f]) * s
            r0, r1 = np.asarray(self.shape.radii[f]) * s
            total = L.sum()
            acc = 0.0
            for k in range(3):
                ra = r0 + (r1 - r0) * acc / total
                rb = r0 + (r1 - r0) * (acc + L[k]) / total
                end = L[k] - (rb if k == 2 else 0.0)  # the fingertip's sphere ends at the tip keypoint
                caps.append(Capsule(b0 + k, np.zeros(3), np.array([max(end, 0.3 * L[k]), 0, 0.0]), ra, rb))
                acc += L[k]
        return caps


def posture_index(name: str) -> int:
    """Index into θ (28) of a posture parameter by name, e.g. ``index_pip_flex``."""
    return N_POSE + POSTURE_NAMES.index(name)


def palm_centre(keypoints: np.ndarray) -> np.ndarray:
    """The palm's centre (3,) of 21 keypoints (MediaPipe order), in their frame: the mean of the
    wrist and the four knuckles."""
    return np.asarray(keypoints)[list(PALM_KEYPOINTS)].mean(axis=0)
