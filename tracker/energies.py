"""Energy terms of the tracking problem. Each term gives residuals e (target − current, so that
Δθ = (JᵀWJ + D)⁻¹ JᵀWe decreases it) and their Jacobian J w.r.t. θ (28), and adds its JᵀWJ and
JᵀWe into one normal-equation system (htrack's structure; mink/pink's small task classes).
"""
from __future__ import annotations


import numpy as np
from numba import njit

from .correspondences import CapsuleSet, Correspondences
from .hand_model import N_PARAMS, N_POSE, HandModel, HandPose


class NormalEquations:
    """Σ JᵀWJ and Σ JᵀWe over all terms, and the energy Σ eᵀWe; in θ (28) or, with a ``basis``
    M (28 x n), in the coefficients of θ = θ₀ + M α (J_α = J M, paper eq. 11), so that the system
    is only n x n."""

    def __init__(self, basis: np.ndarray | None = None) -> None:
        self.basis = basis
        n = N_PARAMS if basis is None else basis.shape[1]
        self.A = np.zeros((n, n))
        self.b = np.zeros(n)
        self.energy = 0.0

    def add(self, J: np.ndarray, e: np.ndarray, w: np.ndarray | float = 1.0) -> None:
        """Residuals e with Jacobian J w.r.t. θ (rows x 28)."""
        self.add_reduced(J if self.basis is None else J @ self.basis, e, w)

    def add_reduced(self, J: np.ndarray, e: np.ndarray, w: np.ndarray | float = 1.0) -> None:
        """Residuals e with a Jacobian already in this system's unknowns (rows x n)."""
        Jw = J * w[:, None] if np.ndim(w) else J * w
        self.A += Jw.T @ J
        self.b += Jw.T @ e
        self.energy += float(np.sum(w * e * e))

    def add_quadratic(self, P: np.ndarray, g: np.ndarray, energy: float) -> None:
        """A quadratic term with Hessian-like P (28 x 28) and right-hand side g (28,)."""
        if self.basis is None:
            self.A += P
            self.b += g
        else:
            self.A += self.basis.T @ P @ self.basis
            self.b += self.basis.T @ g
        self.energy += energy


class DataTerm:
    """Target points to the model surface: point-to-plane residuals along the matched surface
    normal, plus a lighter point-to-point part (stabilises sliding along flat parts), with robust
    (Huber) weights so that stray points (forearm, background) pull little."""

    def __init__(self, points: np.ndarray, capsules: CapsuleSet, weight: float = 1.0,
                 point_weight: float = 0.1, huber: float = 0.01) -> None:
        self.points = np.asarray(points, dtype=float)
        self.capsules = capsules
        self.weight = weight / max(len(self.points), 1)  # per point, so weights do not scale with N
        self.point_weight = point_weight
        self.huber = huber
        self.corr: Correspondences | None = None

    def update(self, pose: HandPose) -> Correspondences:
        self.corr = self.capsules.closest(pose, self.points)
        return self.corr

    def robust_weights(self, corr: Correspondences) -> np.ndarray:
        r = np.abs(corr.distance)
        w = np.where(r <= self.huber, 1.0, self.huber / np.maximum(r, 1e-12))
        return np.where(corr.valid, w, 0.0)

    def energy(self, model: HandModel, pose: HandPose, theta: np.ndarray) -> float:
        corr = self.update(pose)
        w = self.robust_weights(corr)
        r = np.where(corr.valid, corr.distance, 0.0)
        # the Huber loss itself: quadratic inside, linear outside (matches the IRLS weights)
        a = np.abs(r)
        rho = np.where(a <= self.huber, a * a, 2 * self.huber * a - self.huber ** 2)
        return float(self.weight * np.sum(np.where(corr.valid, rho, 0.0)))

    def accumulate(self, model: HandModel, pose: HandPose, theta: np.ndarray, ne: NormalEquations) -> None:
        corr = self.corr if self.corr is not None else self.update(pose)
        w = self.robust_weights(corr) * self.weight
        keep = w > 0
        if not keep.any():
            return
        P = self.points[keep]
        n = corr.normals[keep]
        c = corr.model_points[keep]
        b, loc, wk = corr.bones[keep], corr.local[keep], w[keep]
        e_plane = np.einsum("ij,ij->i", n, P - c)
        if self.point_weight > 0:
            # point-to-plane rows along n, point-to-point rows along x, y, z: one Jacobian call
            k = len(P)
            dirs = np.concatenate([n, np.repeat(np.eye(3), k, axis=0)])
            J = model.jacobian_along(pose, np.tile(b, 4), np.tile(loc, (4, 1)), dirs)
            e = np.concatenate([e_plane, (P - c).T.ravel()])
            ww = np.concatenate([wk, np.tile(wk * self.point_weight, 3)])
            ne.add(J, e, ww)
        else:
            ne.add(model.jacobian_along(pose, b, loc, n), e_plane, wk)


class PostureTerm:
    """A quadratic pull of the posture (or of all of θ) towards a reference, weight per parameter:
    the temporal term (reference: the last frame) or a pose prior (reference: a mean posture)."""

    def __init__(self, reference: np.ndarray, weights: np.ndarray) -> None:
        self.reference = np.asarray(reference, dtype=float)
        self.weights = np.asarray(weights, dtype=float)

    def energy(self, model: HandModel, pose: HandPose, theta: np.ndarray) -> float:
        e = self.reference - theta
        return float(np.sum(self.weights * e * e))

    def accumulate(self, model: HandModel, pose: HandPose, theta: np.ndarray, ne: NormalEquations) -> None:
        e = self.reference - theta
        ne.add_quadratic(np.diag(self.weights), self.weights * e, float(np.sum(self.weights * e * e)))


def posture_weights(weight: float, pose_weight: float = 0.0) -> np.ndarray:
    w = np.full(N_PARAMS, weight)
    w[:N_POSE] = pose_weight
    return w


class Silhouette:
    """The hand's silhouette: a mask inside an image window at pixel offset ``u0, v0``, and the
    nearest silhouette pixel of any pixel outside it (a k-d tree over the silhouette's boundary
    pixels: the nearest pixel of an outside point always lies on the boundary)."""

    def __init__(self, mask: np.ndarray, u0: int = 0, v0: int = 0) -> None:
        from scipy.spatial import cKDTree

        self.mask = np.asarray(mask, dtype=bool)
        self.u0, self.v0 = int(u0), int(v0)
        m = self.mask
        interior = m.copy()
        interior[1:, :] &= m[:-1, :]
        interior[:-1, :] &= m[1:, :]
        interior[:, 1:] &= m[:, :-1]
        interior[:, :-1] &= m[:, 1:]
        vs, us = np.nonzero(m & ~interior)
        self.pix = np.stack([us + self.u0, vs + self.v0], axis=1).astype(np.float64)
        self.tree = cKDTree(self.pix) if len(self.pix) else None

    @property
    def empty(self) -> bool:
        return len(self.pix) == 0

    def inside(self, u: np.ndarray, v: np.ndarray) -> np.ndarray:
        """Whether pixel positions (full-image coordinates) fall on the silhouette."""
        h, w = self.mask.shape
        ui = np.rint(u).astype(np.int64) - self.u0
        vi = np.rint(v).astype(np.int64) - self.v0
        ok = (ui >= 0) & (ui < w) & (vi >= 0) & (vi < h)
        out = np.zeros(len(u), dtype=bool)
        out[ok] = self.mask[vi[ok], ui[ok]]
        return out

    def nearest(self, u: np.ndarray, v: np.ndarray) -> np.ndarray:
        """(K, 2) nearest silhouette pixel (u, v) of each query position."""
        _, idx = self.tree.query(np.stack([u, v], axis=1))
        return self.pix[idx]


class SilhouetteTerm:
    """Model-to-data in 2-D (htrack's silhouette term): points along the axes of the model's round
    cones must project inside the hand's silhouette; one that falls outside is pulled towards the
    nearest silhouette pixel. The residual is the pixel offset scaled to metres at the point's
    depth, so that it weighs like the data term. Occluded parts still project inside the
    silhouette, so self-occlusion is not punished."""

    def __init__(self, silhouette: Silhouette, capsules: CapsuleSet, intr, weight: float = 0.5,
                 samples: tuple = (0.0, 0.5, 1.0)) -> None:
        self.sil = silhouette
        self.capsules = capsules
        self.intr = intr
        t = np.asarray(samples)
        C = len(capsules.bone)
        self.bones = np.repeat(capsules.bone, len(t))
        self.local = (capsules.p0[:, None, :] * (1 - t)[None, :, None] + capsules.p1[:, None, :] * t[None, :, None]).reshape(-1, 3)
        # the forearm stub is cut off in the data (the segmentation keeps only its start)
        keep = self.bones != 0
        self.bones, self.local = self.bones[keep], self.local[keep]
        self.weight = weight / max(len(self.bones), 1)
        self._lin = None
        _ = C

    def _residuals(self, model: HandModel, pose: HandPose):
        p = model.points(pose, self.bones, self.local)
        z = np.maximum(p[:, 2], 1e-3)
        u = self.intr.fx * p[:, 0] / z + self.intr.cx
        v = self.intr.fy * p[:, 1] / z + self.intr.cy
        sil = self.sil
        eu = np.zeros(len(p))
        ev = np.zeros(len(p))
        if sil.empty:
            return p, z, eu, ev, np.zeros(len(p), dtype=bool)
        out = ~sil.inside(u, v)
        if out.any():
            t = sil.nearest(u[out], v[out])
            eu[out] = (t[:, 0] - u[out]) * z[out] / self.intr.fx
            ev[out] = (t[:, 1] - v[out]) * z[out] / self.intr.fy
        return p, z, eu, ev, out

    def energy(self, model: HandModel, pose: HandPose, theta: np.ndarray) -> float:
        self._lin = self._residuals(model, pose)
        _, _, eu, ev, _ = self._lin
        return float(self.weight * np.sum(eu * eu + ev * ev))

    def accumulate(self, model: HandModel, pose: HandPose, theta: np.ndarray, ne: NormalEquations) -> None:
        p, z, eu, ev, out = self._lin if self._lin is not None else self._residuals(model, pose)
        if not out.any():
            return
        b, loc, pp, zz = self.bones[out], self.local[out], p[out], z[out]
        one, zero = np.ones(len(b)), np.zeros(len(b))
        # d(u)·z/f = (1, 0, -x/z)·dp and d(v)·z/f = (0, 1, -y/z)·dp
        du = np.stack([one, zero, -pp[:, 0] / zz], axis=1)
        dv = np.stack([zero, one, -pp[:, 1] / zz], axis=1)
        J = model.jacobian_along(pose, np.concatenate([b, b]), np.concatenate([loc, loc]), np.concatenate([du, dv]))
        e = np.concatenate([eu[out], ev[out]])
        ne.add(J, e, np.full(len(e), self.weight))


@njit(cache=True, fastmath=True)
def _penetrations(A, B, r0, r1, ia, ib, tol, pa, pb, u, pen):
    """For each pair (ia[k], ib[k]) of round cones: closest points of their axes (pa, pb), the unit
    direction u from pb to pa, and the penetration depth beyond ``tol`` (<= 0: apart)."""
    for k in range(ia.shape[0]):
        i, j = ia[k], ib[k]
        d1 = B[i] - A[i]
        d2 = B[j] - A[j]
        r = A[i] - A[j]
        a = d1 @ d1
        e = d2 @ d2
        f = d2 @ r
        c = d1 @ r
        bb = d1 @ d2
        den = a * e - bb * bb
        s = min(max((bb * f - c * e) / den, 0.0), 1.0) if den > 1e-12 else 0.0
        t = (bb * s + f) / e
        if t < 0.0:
            t = 0.0
            s = min(max(-c / a, 0.0), 1.0)
        elif t > 1.0:
            t = 1.0
            s = min(max((bb - c) / a, 0.0), 1.0)
        pa[k] = A[i] + s * d1
        pb[k] = A[j] + t * d2
        diff = pa[k] - pb[k]
        dist = np.sqrt(diff @ diff)
        ra = r0[i] + s * (r1[i] - r0[i])
        rb = r0[j] + t * (r1[j] - r0[j])
        if dist > 1e-9:
            u[k] = diff / dist
            pen[k] = ra + rb - dist - tol
        else:
            u[k] = 0.0
            pen[k] = -1.0


class CollisionTerm:
    """Fingers do not pass through each other (htrack's collision term): for pairs of phalanges of
    different fingers, the penetration depth of their round cones (sum of radii minus the distance
    between their axes) beyond a tolerance is a residual to drive to zero."""

    def __init__(self, capsules: CapsuleSet, weight: float = 1.0, tolerance: float = 0.001) -> None:
        self.capsules = capsules
        self.weight = weight
        self.tolerance = tolerance
        fingers = (capsules.bone - 2) // 3  # -1 for palm/forearm bones
        phal = np.nonzero(capsules.bone >= 2)[0]
        pairs = [(i, j) for ii, i in enumerate(phal) for j in phal[ii + 1:] if fingers[i] != fingers[j]]
        self.ia = np.array([p[0] for p in pairs], dtype=np.int64)
        self.ib = np.array([p[1] for p in pairs], dtype=np.int64)
        self._lin = None

    def _penetration(self, model: HandModel, pose: HandPose):
        cs = self.capsules
        A, B = cs.posed(pose)
        K = len(self.ia)
        pa, pb, u, pen = np.empty((K, 3)), np.empty((K, 3)), np.empty((K, 3)), np.empty(K)
        _penetrations(A, B, cs.r0, cs.r1, self.ia, self.ib, self.tolerance, pa, pb, u, pen)
        return pa, pb, u, pen, pen > 0

    def energy(self, model: HandModel, pose: HandPose, theta: np.ndarray) -> float:
        self._lin = self._penetration(model, pose)
        pen, hit = self._lin[3], self._lin[4]
        return float(self.weight * np.sum(pen[hit] ** 2))

    def accumulate(self, model: HandModel, pose: HandPose, theta: np.ndarray, ne: NormalEquations) -> None:
        pa, pb, u, pen, hit = self._lin if self._lin is not None else self._penetration(model, pose)
        if not hit.any():
            return
        cs = self.capsules
        ba, bb = cs.bone[self.ia[hit]], cs.bone[self.ib[hit]]
        uh = u[hit]
        la = model.to_local(pose, ba, pa[hit])
        lb = model.to_local(pose, bb, pb[hit])
        # penetration f = ra + rb - u·(pa - pb): ∂f/∂θ = -(u·∂pa - u·∂pb)
        Jf = -(model.jacobian_along(pose, ba, la, uh) - model.jacobian_along(pose, bb, lb, uh))
        ne.add(Jf, -pen[hit], np.full(int(hit.sum()), self.weight))


class QuadraticPrior:
    """E = (θ - c)ᵀ P (θ - c) for a fixed symmetric P (28 x 28): e.g. the synergy prior, the
    distance from the PC subspace weighted by the eigenvalues (``SynergyBasis.prior_matrix``)."""

    def __init__(self, P: np.ndarray, center: np.ndarray) -> None:
        self.P = np.asarray(P, dtype=float)
        self.center = np.asarray(center, dtype=float)

    def energy(self, model: HandModel, pose: HandPose, theta: np.ndarray) -> float:
        d = theta - self.center
        return float(d @ self.P @ d)

    def accumulate(self, model: HandModel, pose: HandPose, theta: np.ndarray, ne: NormalEquations) -> None:
        d = theta - self.center
        ne.add_quadratic(self.P, -self.P @ d, float(d @ self.P @ d))
