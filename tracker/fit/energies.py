"""Energy terms of the tracking problem. Each term gives residuals e (target − current, so that
Δθ = (JᵀWJ + D)⁻¹ JᵀWe decreases it) and their Jacobian J w.r.t. θ (28), and adds its JᵀWJ and
JᵀWe into one normal-equation system (htrack's structure; mink/pink's small task classes).
"""
from __future__ import annotations


import numpy as np
from numba import njit

from tracker.fit.correspondences import CapsuleSet, Correspondences
from tracker.segments import closest_params
from tracker.model.hand_model import N_PARAMS, N_POSE, HandModel, HandPose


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

    def add_diagonal(self, w: np.ndarray, g: np.ndarray, energy: float, reduced: dict | None = None) -> None:
        """``add_quadratic`` for a diagonal P = diag(w) (28,), without forming it. ``reduced``: a
        term's own cache of Mᵀ diag(w) M per basis, for a ``w`` that never changes (a solve's
        iterations share the basis)."""
        if self.basis is None:
            k = np.arange(len(self.A))
            self.A[k, k] += w  # the diagonal, in place
            self.b += g
        else:
            hit = None if reduced is None else reduced.get(id(self.basis))
            if hit is None or hit[0] is not self.basis:
                hit = (self.basis, (self.basis.T * w) @ self.basis)
                if reduced is not None:
                    reduced[id(self.basis)] = hit
            self.A += hit[1]
            self.b += self.basis.T @ g
        self.energy += energy

    def add_quadratic(self, P: np.ndarray, g: np.ndarray, energy: float) -> None:
        """A quadratic term with Hessian-like P (28 x 28) and right-hand side g (28,)."""
        if self.basis is None:
            self.A += P
            self.b += g
        else:
            self.A += self.basis.T @ P @ self.basis
            self.b += self.basis.T @ g
        self.energy += energy


@njit(cache=True)
def _huber(dist, valid, huber, w):
    """Huber IRLS weights into ``w`` (0 for points without a match) and the summed Huber loss:
    quadratic within ``huber``, linear beyond (the loss these weights minimise)."""
    loss = 0.0
    for i in range(dist.shape[0]):
        if not valid[i]:
            w[i] = 0.0
            continue
        a = abs(dist[i])
        if a <= huber:
            w[i] = 1.0
            loss += a * a
        else:
            w[i] = huber / max(a, 1e-12)
            loss += 2.0 * huber * a - huber * huber
    return loss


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
        self._w = np.zeros(0)
        self._loss = 0.0

    def update(self, pose: HandPose) -> Correspondences:
        """Match the points at ``pose``; their Huber weights and loss come with the match."""
        self.corr = self.capsules.closest(pose, self.points)
        self._w = np.empty(len(self.points))
        self._loss = _huber(self.corr.distance, self.corr.valid, self.huber, self._w)
        return self.corr

    def robust_weights(self, corr: Correspondences) -> np.ndarray:
        """Huber IRLS weights (N,): 1 within ``huber`` metres, huber/|r| beyond, 0 without a match."""
        if corr is self.corr:
            return self._w.copy()
        w = np.empty(len(corr.distance))
        _huber(corr.distance, corr.valid, self.huber, w)
        return w

    def energy(self, model: HandModel, pose: HandPose, theta: np.ndarray) -> float:
        self.update(pose)
        return float(self.weight * self._loss)

    def accumulate(self, model: HandModel, pose: HandPose, theta: np.ndarray, ne: NormalEquations) -> None:
        corr = self.corr if self.corr is not None else self.update(pose)
        w = self._w * self.weight
        # point-to-plane rows along n, point-to-point rows along x, y, z, straight into JᵀWJ
        A, b, energy = model.normal_equations(pose, corr.bones, corr.local, corr.normals,
                                              self.points - corr.model_points, w, w * self.point_weight)
        ne.add_quadratic(A, b, energy)


class PostureTerm:
    """A quadratic pull of the posture (or of all of θ) towards a reference, weight per parameter:
    the temporal term (reference: the last frame) or a pose prior (reference: a mean posture)."""

    def __init__(self, reference: np.ndarray, weights: np.ndarray) -> None:
        self.reference = np.asarray(reference, dtype=float)
        self.weights = np.array(weights, dtype=float)  # a copy, read-only: its reduced form is cached
        self.weights.setflags(write=False)
        self._reduced: dict = {}
        # no weight on the global pose: the same energy wherever the hand is moved rigidly
        self.posture_only = not np.any(self.weights[:N_POSE])

    def energy(self, model: HandModel, pose: HandPose, theta: np.ndarray) -> float:
        e = self.reference - theta
        return float(np.sum(self.weights * e * e))

    def accumulate(self, model: HandModel, pose: HandPose, theta: np.ndarray, ne: NormalEquations) -> None:
        e = self.reference - theta
        we = self.weights * e
        ne.add_diagonal(self.weights, we, float(we @ e), self._reduced)


def posture_weights(weight: float, pose_weight: float = 0.0) -> np.ndarray:
    w = np.full(N_PARAMS, weight)
    w[:N_POSE] = pose_weight
    return w


@njit(cache=True)
def _boundary_pixels(mask, u0, v0):
    """(K, 2) full-image (u, v) of the mask's pixels that have a 4-neighbour outside it (or on the
    window's edge)."""
    h, w = mask.shape
    out = np.empty((h * w, 2))
    k = 0
    for v in range(h):
        for u in range(w):
            if not mask[v, u]:
                continue
            if (v == 0 or v == h - 1 or u == 0 or u == w - 1 or not mask[v - 1, u] or not mask[v + 1, u]
                    or not mask[v, u - 1] or not mask[v, u + 1]):
                out[k, 0], out[k, 1] = u + u0, v + v0
                k += 1
    return out[:k].copy()


@njit(cache=True)
def _nearest_in_rows(pix, u, v, start, stop, step, best, bk):
    """The pixels ``pix[start:stop:step]`` (rows ascending), taken from the query's row outwards up
    to the first row farther than the best so far: the nearest to (u, v) of them and the best so
    far ``best, bk`` (squared distance, index; of equal distances the lower index)."""
    for k in range(start, stop, step):
        dv = pix[k, 1] - v
        if dv * dv > best:
            break
        du = pix[k, 0] - u
        d2 = du * du + dv * dv
        if d2 < best or (d2 == best and k < bk):
            best, bk = d2, k
    return best, bk


@njit(cache=True)
def _silhouette_residuals(p, fx, fy, cx, cy, mask, u0, v0, pix, z, eu, ev, out):
    """Project camera-frame points p (N, 3); one that falls off the mask gets the offset to its
    nearest boundary pixel (``pix`` in image order, as ``_boundary_pixels`` gives them: a search
    out from the query's row costs less than building a k-d tree), scaled to metres at its depth."""
    h, w = mask.shape
    for i in range(p.shape[0]):
        zi = max(p[i, 2], 1e-3)
        z[i] = zi
        u = fx * p[i, 0] / zi + cx
        v = fy * p[i, 1] / zi + cy
        ui = int(np.rint(u)) - u0
        vi = int(np.rint(v)) - v0
        eu[i] = 0.0
        ev[i] = 0.0
        out[i] = False
        if pix.shape[0] == 0 or (0 <= ui < w and 0 <= vi < h and mask[vi, ui]):
            continue
        out[i] = True
        # the nearest boundary pixel (of equals, the first): the pixels come in image order (rows
        # ascending), so the search runs out from the query's row both ways and stops at a row
        # farther than the best so far (a pixel there is farther still); the same pixel as a pass
        # over all of them
        best, bk = np.inf, 0
        lo, hi = 0, pix.shape[0]
        while lo < hi:
            mid = (lo + hi) // 2
            if pix[mid, 1] < v:
                lo = mid + 1
            else:
                hi = mid
        best, bk = _nearest_in_rows(pix, u, v, lo, pix.shape[0], 1, best, bk)
        best, bk = _nearest_in_rows(pix, u, v, lo - 1, -1, -1, best, bk)
        eu[i] = (pix[bk, 0] - u) * zi / fx
        ev[i] = (pix[bk, 1] - v) * zi / fy


@njit(cache=True)
def _silhouette_rigid_energies(p0, Rs, ts, fx, fy, cx, cy, mask, u0, v0, pix, out):
    """For each rigid motion (Rs (H, 3, 3), ts (H, 3)) of the camera-frame points p0 (N, 3), the
    silhouette residuals' Σ (eu² + ev²) (``_silhouette_residuals``'s) into ``out`` (H,)."""
    n = p0.shape[0]
    p = np.empty((n, 3))
    z, eu, ev = np.empty(n), np.empty(n), np.empty(n)
    off = np.empty(n, dtype=np.bool_)
    for h in range(Rs.shape[0]):
        R, t = Rs[h], ts[h]
        for i in range(n):
            for a in range(3):
                p[i, a] = R[a, 0] * p0[i, 0] + R[a, 1] * p0[i, 1] + R[a, 2] * p0[i, 2] + t[a]
        _silhouette_residuals(p, fx, fy, cx, cy, mask, u0, v0, pix, z, eu, ev, off)
        e = 0.0
        for i in range(n):
            e += eu[i] * eu[i] + ev[i] * ev[i]
        out[h] = e


@njit(cache=True)
def _silhouette_rows(off, bones, local, p, z, eu, ev):
    """The rows of the points off the silhouette (``off``): their u rows, then their v rows, as
    (bones (2k,), bone-frame points (2k, 3), camera-frame directions (2k, 3), residuals (2k,)):
    d(u)·z/f = (1, 0, -x/z)·dp and d(v)·z/f = (0, 1, -y/z)·dp."""
    k = 0
    for i in range(off.shape[0]):
        k += off[i]
    b2 = np.empty(2 * k, dtype=np.int64)
    l2 = np.empty((2 * k, 3))
    d = np.zeros((2 * k, 3))
    e = np.empty(2 * k)
    j = 0
    for i in range(off.shape[0]):
        if not off[i]:
            continue
        for r in (j, j + k):
            b2[r] = bones[i]
            l2[r, 0], l2[r, 1], l2[r, 2] = local[i, 0], local[i, 1], local[i, 2]
        d[j, 0] = 1.0
        d[j, 2] = -p[i, 0] / z[i]
        d[j + k, 1] = 1.0
        d[j + k, 2] = -p[i, 1] / z[i]
        e[j] = eu[i]
        e[j + k] = ev[i]
        j += 1
    return b2, l2, d, e


class Silhouette:
    """The hand's silhouette: a mask inside an image window at pixel offset ``u0, v0``, and its
    boundary pixels (the nearest silhouette pixel of a point outside always lies on them)."""

    def __init__(self, mask: np.ndarray, u0: int = 0, v0: int = 0) -> None:
        self.mask = np.ascontiguousarray(mask, dtype=bool)
        self.u0, self.v0 = int(u0), int(v0)
        self.pix = _boundary_pixels(self.mask, self.u0, self.v0)

    @property
    def empty(self) -> bool:
        return len(self.pix) == 0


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
        # the forearm (bone 0) is not the hand's outline: the segmentation keeps some of the arm,
        # cut at a hand's reach, and the tracked step's data ends at the stub
        self.bones, self.local = capsules.axis_samples(samples, skip_bone=0)
        self.weight = weight / max(len(self.bones), 1)
        self._lin = None

    def _residuals(self, model: HandModel, pose: HandPose):
        p = model.points(pose, self.bones, self.local)
        n = len(p)
        z, eu, ev, out = np.empty(n), np.empty(n), np.empty(n), np.empty(n, dtype=bool)
        sil, intr = self.sil, self.intr
        _silhouette_residuals(p, float(intr.fx), float(intr.fy), float(intr.cx), float(intr.cy), sil.mask,
                              sil.u0, sil.v0, sil.pix, z, eu, ev, out)
        return p, z, eu, ev, out

    def energy(self, model: HandModel, pose: HandPose, theta: np.ndarray) -> float:
        self._lin = self._residuals(model, pose)
        _, _, eu, ev, _ = self._lin
        return float(self.weight * np.sum(eu * eu + ev * ev))

    def rigid_energies(self, model: HandModel, pose: HandPose, rotations: np.ndarray,
                       translations: np.ndarray) -> np.ndarray:
        """The term's energy (H,) at each pose that moves ``pose``'s points rigidly, x -> R x + t
        (``rotations`` (H, 3, 3), ``translations`` (H, 3), camera frame, metres): many rigid
        hypotheses of one posture in one compiled pass. Does not linearise the term."""
        p0 = model.points(pose, self.bones, self.local)
        out = np.empty(len(rotations))
        sil, intr = self.sil, self.intr
        _silhouette_rigid_energies(p0, np.ascontiguousarray(rotations, dtype=np.float64),
                                   np.ascontiguousarray(translations, dtype=np.float64), float(intr.fx),
                                   float(intr.fy), float(intr.cx), float(intr.cy), sil.mask, sil.u0, sil.v0,
                                   sil.pix, out)
        return self.weight * out

    def accumulate(self, model: HandModel, pose: HandPose, theta: np.ndarray, ne: NormalEquations) -> None:
        p, z, eu, ev, out = self._lin if self._lin is not None else self._residuals(model, pose)
        if not out.any():
            return
        bones, local, d, e = _silhouette_rows(out, self.bones, self.local, p, z, eu, ev)
        J = model.jacobian_along(pose, bones, local, d)
        ne.add(J, e, self.weight)


@njit(cache=True, fastmath=True)
def _penetrations(A, B, r0, r1, ia, ib, tol, pa, pb, u, pen):
    """For each pair (ia[k], ib[k]) of round cones: closest points of their axes (pa, pb), the unit
    direction u from pb to pa, and the penetration depth beyond ``tol`` (<= 0: apart). Scalar
    arithmetic only: small temporary arrays per pair would cost more than the geometry."""
    for k in range(ia.shape[0]):
        i, j = ia[k], ib[k]
        d10, d11, d12 = B[i, 0] - A[i, 0], B[i, 1] - A[i, 1], B[i, 2] - A[i, 2]
        d20, d21, d22 = B[j, 0] - A[j, 0], B[j, 1] - A[j, 1], B[j, 2] - A[j, 2]
        s, t = closest_params(A[i], B[i], A[j], B[j])
        pa[k, 0], pa[k, 1], pa[k, 2] = A[i, 0] + s * d10, A[i, 1] + s * d11, A[i, 2] + s * d12
        pb[k, 0], pb[k, 1], pb[k, 2] = A[j, 0] + t * d20, A[j, 1] + t * d21, A[j, 2] + t * d22
        x0, x1, x2 = pa[k, 0] - pb[k, 0], pa[k, 1] - pb[k, 1], pa[k, 2] - pb[k, 2]
        dist = np.sqrt(x0 * x0 + x1 * x1 + x2 * x2)
        ra = r0[i] + s * (r1[i] - r0[i])
        rb = r0[j] + t * (r1[j] - r0[j])
        if dist > 1e-9:
            u[k, 0], u[k, 1], u[k, 2] = x0 / dist, x1 / dist, x2 / dist
            pen[k] = ra + rb - dist - tol
        else:
            u[k, 0], u[k, 1], u[k, 2] = 0.0, 0.0, 0.0
            pen[k] = -1.0


class CollisionTerm:
    """Fingers do not pass through each other (htrack's collision term): for pairs of phalanges of
    different fingers, the penetration depth of their round cones (sum of radii minus the distance
    between their axes) beyond a tolerance is a residual to drive to zero."""

    def __init__(self, capsules: CapsuleSet, weight: float = 1.0, tolerance: float = 0.001) -> None:
        self.capsules = capsules
        self.weight = weight
        self.tolerance = tolerance
        self.posture_only = True  # the same energy wherever the hand is moved rigidly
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
