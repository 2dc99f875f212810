"""Closest points on the hand model's surface for target points.

The fast scheme (used per frame): analytic closest points on the model's round cones
(``HandModel.capsules``, the primitives whose smooth union is the triangle mesh), as sphere-mesh
trackers such as htrack do. Back faces: the camera cannot have seen the far side of the model,
so a target point whose closest point on a round cone faces away is matched to that cone's nearest
front-facing point instead (on its rim, where the normal is perpendicular to the view ray), with
the residual pointing straight at the target. The exact scheme (tests and benchmarks): closest points on the
posed triangle mesh by point-to-triangle distance (open3d's RaycastingScene).
"""
from __future__ import annotations

from typing import NamedTuple

import numpy as np
from numba import njit

from tracker.model.hand_model import HandModel, HandPose


@njit(cache=True)
def cone_terms(A, B, r0, r1):
    """Per round cone, once per pose: unit axis U (C, 3), length L (C,), the slope term that moves
    the touching envelope sphere back along the axis, the radius' rate along the axis, and a
    bounding sphere (centre ``mid`` (C, 3), radius ``reach`` (C,): half the length plus the larger
    radius)."""
    C = A.shape[0]
    U = np.empty((C, 3))
    Ls = np.empty(C)
    slope = np.empty(C)
    dr = np.empty(C)
    mid = np.empty((C, 3))
    reach = np.empty(C)
    for j in range(C):
        ux, uy, uz = B[j, 0] - A[j, 0], B[j, 1] - A[j, 1], B[j, 2] - A[j, 2]
        L = np.sqrt(ux * ux + uy * uy + uz * uz)
        U[j, 0], U[j, 1], U[j, 2] = ux / L, uy / L, uz / L
        Ls[j] = L
        k = (r0[j] - r1[j]) / L
        slope[j] = k / np.sqrt(max(1.0 - k * k, 1e-12))
        dr[j] = (r1[j] - r0[j]) / L
        mid[j, 0], mid[j, 1], mid[j, 2] = 0.5 * (A[j, 0] + B[j, 0]), 0.5 * (A[j, 1] + B[j, 1]), 0.5 * (A[j, 2] + B[j, 2])
        reach[j] = 0.5 * L + max(r0[j], r1[j])
    return U, Ls, slope, dr, mid, reach


@njit(cache=True, fastmath=True)
def closest_on_cones(px, py, pz, A, U, Ls, slope, dr, mid, reach, r0, o, front_only):
    """The closest point of one target point (px, py, pz) on the union of round cones (end points
    A, terms from ``cone_terms``): (signed distance, cone index or -1 when no front-facing match,
    the surface point's x, y, z, its unit normal's x, y, z)."""
    best = np.inf
    bj = -1
    bsx = bsy = bsz = 0.0
    bnx = bny = bnz = 0.0
    for j in range(A.shape[0]):
        # A cone whose bounding sphere lies farther than the best match so far cannot win: its
        # signed distance, and the rim's (a point on its surface), are at least the distance to the
        # sphere. The margin keeps float rounding from skipping a tie that the full test would take.
        lim = best + reach[j] + 1e-9
        if lim > 0.0:
            mx0, my0, mz0 = px - mid[j, 0], py - mid[j, 1], pz - mid[j, 2]
            if mx0 * mx0 + my0 * my0 + mz0 * mz0 >= lim * lim:
                continue
        ux, uy, uz = U[j, 0], U[j, 1], U[j, 2]
        L = Ls[j]
        qx, qy, qz = px - A[j, 0], py - A[j, 1], pz - A[j, 2]
        x = qx * ux + qy * uy + qz * uz
        rx, ry, rz = qx - x * ux, qy - x * uy, qz - x * uz
        y = np.sqrt(rx * rx + ry * ry + rz * rz)
        # the envelope sphere touching the closest point: its centre moves back along the axis
        t = min(max(x - y * slope[j], 0.0), L)
        r = r0[j] + dr[j] * t
        dx, dy, dz = qx - t * ux, qy - t * uy, qz - t * uz
        dn = np.sqrt(dx * dx + dy * dy + dz * dz)
        d = dn - r
        if d >= best:
            continue
        if dn < 1e-12:  # on the axis: any direction perpendicular to it
            dx, dy, dz = uy, -ux, 0.0
            if abs(dx) + abs(dy) < 1e-9:
                dx, dy, dz = 0.0, uz, -uy
            dn = np.sqrt(dx * dx + dy * dy + dz * dz)
        nx, ny, nz = dx / dn, dy / dn, dz / dn
        sx = A[j, 0] + t * ux + r * nx
        sy = A[j, 1] + t * uy + r * ny
        sz = A[j, 2] + t * uz + r * nz
        if front_only and nx * (sx - o[0]) + ny * (sy - o[1]) + nz * (sz - o[2]) >= 0.0:
            # The closest point faces away from the camera, which cannot have seen it: take the
            # nearest point of the front-facing part instead, on the rim (normal ⟂ view ray),
            # and let the residual point straight at the target (point-to-point).
            cx, cy, cz = A[j, 0] + t * ux, A[j, 1] + t * uy, A[j, 2] + t * uz
            vx, vy, vz = cx - o[0], cy - o[1], cz - o[2]
            vn = np.sqrt(vx * vx + vy * vy + vz * vz)
            vx, vy, vz = vx / vn, vy / vn, vz / vn
            dot = nx * vx + ny * vy + nz * vz
            mx, my, mz = nx - dot * vx, ny - dot * vy, nz - dot * vz
            mn = np.sqrt(mx * mx + my * my + mz * mz)
            if mn < 1e-9:
                continue
            sx, sy, sz = cx + r * mx / mn, cy + r * my / mn, cz + r * mz / mn
            ex, ey, ez = px - sx, py - sy, pz - sz
            d = np.sqrt(ex * ex + ey * ey + ez * ez)
            if d >= best or d < 1e-12:
                continue
            nx, ny, nz = ex / d, ey / d, ez / d
        best = d
        bj = j
        bsx, bsy, bsz, bnx, bny, bnz = sx, sy, sz, nx, ny, nz
    return best, bj, bsx, bsy, bsz, bnx, bny, bnz


@njit(cache=True, fastmath=True)
def _closest_round_cones(P, A, B, r0, r1, o, front_only, surf, nrm, dist, idx,
                         capbone, root, M, t0, local):
    U, Ls, slope, dr, mid, reach = cone_terms(A, B, r0, r1)
    for i in range(P.shape[0]):
        best, bj, sx, sy, sz, nx, ny, nz = closest_on_cones(P[i, 0], P[i, 1], P[i, 2], A, U, Ls, slope, dr,
                                                            mid, reach, r0, o, front_only)
        dist[i] = best
        idx[i] = bj
        if bj < 0:
            surf[i, 0], surf[i, 1], surf[i, 2] = P[i, 0], P[i, 1], P[i, 2]
            nrm[i, 0], nrm[i, 1], nrm[i, 2] = 0.0, 0.0, -1.0
        else:
            surf[i, 0], surf[i, 1], surf[i, 2] = sx, sy, sz
            nrm[i, 0], nrm[i, 1], nrm[i, 2] = nx, ny, nz
        # the match in its bone's frame: F_b⁻¹ Mᵀ (s - t) (the inverse of HandModel.points)
        b = capbone[max(bj, 0)]
        e0, e1, e2 = surf[i, 0] - t0[0], surf[i, 1] - t0[1], surf[i, 2] - t0[2]
        q0 = M[0, 0] * e0 + M[1, 0] * e1 + M[2, 0] * e2 - root[b, 0, 3]
        q1 = M[0, 1] * e0 + M[1, 1] * e1 + M[2, 1] * e2 - root[b, 1, 3]
        q2 = M[0, 2] * e0 + M[1, 2] * e1 + M[2, 2] * e2 - root[b, 2, 3]
        for k in range(3):
            local[i, k] = root[b, 0, k] * q0 + root[b, 1, k] * q1 + root[b, 2, k] * q2


class Correspondences(NamedTuple):
    """Per target point: the matched model point (camera frame), its outward unit normal, the
    bone it belongs to and its bone-frame coordinates, the signed distance (metres, > 0 outside)
    and whether a (front-facing) match exists."""

    model_points: np.ndarray  # (N, 3)
    normals: np.ndarray  # (N, 3)
    bones: np.ndarray  # (N,)
    local: np.ndarray  # (N, 3)
    distance: np.ndarray  # (N,)
    valid: np.ndarray  # (N,) bool


class CapsuleSet:
    """The model's round cones in arrays, posed per frame."""

    def __init__(self, model: HandModel, forearm_length: float | None = None) -> None:
        caps = model.capsules()
        self.model = model
        self.bone = np.array([c.bone for c in caps])
        self.p0 = np.array([c.p0 for c in caps])
        if forearm_length is not None:
            # the forearm's round cone (the first; bone 0) from the wrist back this far (metres at
            # the model's scale 1), instead of the model's stub
            if not (np.isfinite(forearm_length) and forearm_length > 0):
                raise ValueError(f"forearm_length must be a length in metres > 0, got {forearm_length!r}")
            assert caps[0].bone == 0
            self.p0[0] = np.array([-forearm_length * model.shape.scale, 0.0, 0.0])
        self.p1 = np.array([c.p1 for c in caps])
        self.r0 = np.array([c.r0 for c in caps])
        self.r1 = np.array([c.r1 for c in caps])
        self._bone2 = np.concatenate([self.bone, self.bone])
        self._p01 = np.concatenate([self.p0, self.p1])
        self._posed: tuple = (None, None, None)  # the last pose's end points: several terms ask per pose
        self._axis_samples: dict = {}

    def axis_samples(self, samples: tuple = (0.0, 0.5, 1.0), skip_bone: int = 0) -> tuple[np.ndarray, np.ndarray]:
        """Points along every round cone's axis at the fractions ``samples`` (bones (K,), bone-frame
        points (K, 3)), leaving out the cones of ``skip_bone``; computed once per set."""
        key = (tuple(samples), skip_bone)
        if key not in self._axis_samples:
            t = np.asarray(samples, dtype=float)
            bones = np.repeat(self.bone, len(t))
            local = (self.p0[:, None, :] * (1 - t)[None, :, None] + self.p1[:, None, :] * t[None, :, None]).reshape(-1, 3)
            keep = bones != skip_bone
            self._axis_samples[key] = (bones[keep], local[keep])
        return self._axis_samples[key]

    def posed(self, pose: HandPose) -> tuple[np.ndarray, np.ndarray]:
        """Camera-frame end points (C, 3), (C, 3) of every round cone (read-only: shared between
        the callers at one pose)."""
        last, a, b = self._posed
        if last is pose:
            return a, b
        ab = self.model.points(pose, self._bone2, self._p01)
        a, b = ab[:len(self.bone)], ab[len(self.bone):]
        a.flags.writeable = b.flags.writeable = False
        self._posed = (pose, a, b)
        return a, b

    def closest(self, pose: HandPose, points: np.ndarray, front_only: bool = True,
                view_origin: np.ndarray | None = None) -> Correspondences:
        """Closest points on the round cones' surfaces for camera-frame ``points`` (N, 3).

        Each point takes the round cone of least signed distance (the union's distance field),
        among those whose closest point faces ``view_origin`` (the camera, at the origin) when
        ``front_only``.
        """
        P = np.ascontiguousarray(points, dtype=np.float64)
        A, B = self.posed(pose)
        o = np.zeros(3) if view_origin is None else np.asarray(view_origin, dtype=np.float64)
        n = len(P)
        surf = np.empty((n, 3))
        nrm = np.empty((n, 3))
        dist = np.empty(n)
        idx = np.empty(n, dtype=np.int64)
        local = np.empty((n, 3))
        _closest_round_cones(P, A, B, self.r0, self.r1, o, bool(front_only), surf, nrm, dist, idx,
                             self.bone, pose.root_frames, pose.M, pose.t, local)
        valid = idx >= 0
        bones = self.bone[np.maximum(idx, 0)]
        return Correspondences(surf, nrm, bones, local, dist, valid)

    def distances(self, pose: HandPose, points: np.ndarray) -> np.ndarray:
        """Unsigned distance (N,) of each point to the union of round cones (no back-face rule)."""
        return np.abs(self.closest(pose, points, front_only=False).distance)


def mesh_closest_points(vertices: np.ndarray, faces: np.ndarray, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Exact closest points (N, 3) on a triangle mesh and their distances (N,), by open3d."""
    import open3d as o3d

    scene = o3d.t.geometry.RaycastingScene()
    mesh = o3d.t.geometry.TriangleMesh()
    mesh.vertex.positions = o3d.core.Tensor(np.asarray(vertices, dtype=np.float32))
    mesh.triangle.indices = o3d.core.Tensor(np.asarray(faces, dtype=np.int32))
    scene.add_triangles(mesh)
    q = o3d.core.Tensor(np.asarray(points, dtype=np.float32))
    ans = scene.compute_closest_points(q)
    cp = ans["points"].numpy().astype(float)
    return cp, np.linalg.norm(cp - points, axis=1)
