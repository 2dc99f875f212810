"""An independent Kinect v1 renderer of a hand given only its 21 keypoints (held-out test data).

The tracker's own synthetic frames (``tracker.sim.render``) are rendered with the tracker's own
surface (round cones). This renderer shares nothing with that model: the hand's surface is built
from the 21 MediaPipe-order keypoints alone, out of primitives that are intersected exactly per
pixel (ray casting, no triangles):

* fingers: one constant-radius capsule per phalanx; the radius steps down from segment to segment
  towards the tip (per finger, ``HandGeometry``), the thumb thicker, the little finger thinner; the
  distal capsule ends one radius short of the tip keypoint, so that its surface reaches it;
* palm: a sphere-swept polygon (a slab ``2 * palm_radius`` thick, the exact Minkowski sum of a
  triangle fan and a sphere) through an ulnar wrist point, the wrist, the thumb CMC and the four
  MCPs; a thin sphere-swept web between thumb and index metacarpals;
* forearm: a chain of capsules from the wrist away from the fingers (direction middle MCP ->
  wrist), ``forearm_length`` long, radius stepping from 25 to 35 mm;
* scene: quads (a wall, a table top), ellipsoids (torso, head), capsules (neck, upper arm) and a
  second keypoint hand.

Then the Kinect v1 sensor model (``tracker.sim.kinect_noise.KinectNoiseModel``): the projector's
shadow (the scene rendered again from the projector, ``baseline`` to the right), no return at
grazing angles (the surface normals of the primitives), the range limits, disparity noise and
11-bit quantisation. Colour is registered to depth: one colour per label, Lambert shading from a
light at the camera, per-pixel, per-channel sensor noise.

Every primitive is drawn over the pixels of its projected 3-D bounding box only (numba), so a
640x480 frame with a hand, a person and a wall takes a few milliseconds.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np
from numba import njit

from tracker.camera import KINECT_V1, Intrinsics
from tracker.sim.kinect_noise import KinectNoiseModel, gaussian_texture, pixel_light, to_byte

# Scene labels (the first five as in tracker.sim.render).
LABEL_NONE, LABEL_HAND, LABEL_ARM, LABEL_BODY, LABEL_HEAD, LABEL_WALL = -1, 1, 2, 3, 4, 5
LABEL_TABLE, LABEL_OTHER_HAND, LABEL_OTHER_ARM, LABEL_SLEEVE = 6, 7, 8, 9
N_LABELS = 16
LABEL_NAMES = {LABEL_HAND: "hand", LABEL_ARM: "arm", LABEL_BODY: "body", LABEL_HEAD: "head", LABEL_WALL: "wall",
               LABEL_TABLE: "table", LABEL_OTHER_HAND: "other_hand", LABEL_OTHER_ARM: "other_arm",
               LABEL_SLEEVE: "sleeve"}

#: MediaPipe hand keypoints: parent of each keypoint (wrist = -1).
PARENT = (-1, 0, 1, 2, 3, 0, 5, 6, 7, 0, 9, 10, 11, 0, 13, 14, 15, 0, 17, 18, 19)
FINGERS = {"thumb": (1, 2, 3, 4), "index": (5, 6, 7, 8), "middle": (9, 10, 11, 12), "ring": (13, 14, 15, 16),
           "pinky": (17, 18, 19, 20)}
TIPS = (4, 8, 12, 16, 20)

#: Hand colours (RGB) and how the tracker's fixed YCrCb skin box (``tracker.fit.segmentation``,
#: Cr 135-180, Cb 80-135) sees them under this renderer's shading (light 0.55-1.0) and noise
#: (measured on the gestures suite): ``skin`` the project's skin tone: all inside the box; ``dark``
#: deep brown: 95-100 % inside (parts of its shaded rim drop out); ``pale`` very light, nearly
#: white skin, Cr about 133-138: only 10-60 % inside, the tracker misses most of it; ``glove``
#: blue or grey (Cr <= 128): 0-2 % inside (noise), the tracker's skin test misses it entirely.
HAND_COLORS = {"skin": ((206, 150, 118),), "pale": ((252, 236, 226),), "dark": ((92, 60, 46),),
               "glove": ((52, 84, 160), (124, 128, 134))}


@dataclass(frozen=True)
class HandGeometry:
    """Sizes of the rendered hand surface, metres at ``scale`` 1 (an adult hand); ``scale``
    multiplies every radius and the forearm (the bone lengths come with the keypoints)."""

    #: capsule radius per finger: (proximal, middle, distal) phalanx; thumb: (metacarpal, proximal, distal)
    radii: dict = field(default_factory=lambda: {
        "thumb": (0.0125, 0.0105, 0.0093), "index": (0.0095, 0.0084, 0.0074), "middle": (0.0098, 0.0087, 0.0077),
        "ring": (0.0092, 0.0082, 0.0073), "pinky": (0.0082, 0.0073, 0.0066)})
    palm_radius: float = 0.0105  # half the palm's thickness
    web_radius: float = 0.0055  # the skin web between thumb and index metacarpals
    wrist_ulnar: float = 0.022  # the palm's ulnar corner at the wrist, beside the wrist keypoint
    forearm_length: float = 0.25
    forearm_radii: tuple = (0.025, 0.035)  # at the wrist, at the far end (stepped capsules)
    forearm_segments: int = 20
    forearm_start: float = 0.012  # the forearm's first sphere sits this far behind the wrist keypoint
    scale: float = 1.0

    def with_scale(self, scale: float) -> "HandGeometry":
        from dataclasses import replace

        return replace(self, scale=float(scale))


class Primitives:
    """A list of exact ray-cast primitives with a scene label each (camera frame, metres)."""

    def __init__(self) -> None:
        self.capsules: list = []  # (p0, p1, r, label)
        self.triangles: list = []  # (a, b, c, r, label): the two offset faces of a sphere-swept triangle
        self.ellipsoids: list = []  # (centre, R (axes as columns), radii, label)
        self.quads: list = []  # (centre, U, V half-axis vectors, label)

    def capsule(self, p0, p1, r: float, label: int) -> "Primitives":
        self.capsules.append((np.asarray(p0, float), np.asarray(p1, float), float(r), int(label)))
        return self

    def sphere(self, c, r: float, label: int) -> "Primitives":
        return self.capsule(c, c, r, label)

    def swept_triangle(self, a, b, c, r: float, label: int, edges: bool = True) -> "Primitives":
        """The points within ``r`` of triangle abc: two offset faces plus (``edges``) its three edge capsules."""
        a, b, c = (np.asarray(p, float) for p in (a, b, c))
        if np.linalg.norm(np.cross(b - a, c - a)) > 1e-12:
            self.triangles.append((a, b, c, float(r), int(label)))
        if edges:
            self.capsule(a, b, r, label).capsule(b, c, r, label).capsule(c, a, r, label)
        return self

    def ellipsoid(self, centre, radii, label: int, R=None) -> "Primitives":
        R = np.eye(3) if R is None else np.asarray(R, float)
        self.ellipsoids.append((np.asarray(centre, float), R, np.asarray(radii, float), int(label)))
        return self

    def quad(self, centre, U, V, label: int) -> "Primitives":
        self.quads.append((np.asarray(centre, float), np.asarray(U, float), np.asarray(V, float), int(label)))
        return self

    def extend(self, other: "Primitives") -> "Primitives":
        self.capsules += other.capsules
        self.triangles += other.triangles
        self.ellipsoids += other.ellipsoids
        self.quads += other.quads
        return self

    def __len__(self) -> int:
        return len(self.capsules) + len(self.triangles) + len(self.ellipsoids) + len(self.quads)

    def packed(self):
        """Float64 arrays for the kernels: capsules (N, 7), triangles (N, 10), ellipsoids (N, 15),
        quads (N, 9), and one int16 label array for each."""
        caps = np.array([(*p0, *p1, r) for p0, p1, r, _ in self.capsules], dtype=np.float64).reshape(-1, 7)
        tris = np.array([(*a, *b, *c, r) for a, b, c, r, _ in self.triangles], dtype=np.float64).reshape(-1, 10)
        ells = np.array([(*c, *R.ravel(), *rr) for c, R, rr, _ in self.ellipsoids], dtype=np.float64).reshape(-1, 15)
        quads = np.array([(*c, *U, *V) for c, U, V, _ in self.quads], dtype=np.float64).reshape(-1, 9)
        labs = [np.array([p[-1] for p in lst], dtype=np.int16) for lst in
                (self.capsules, self.triangles, self.ellipsoids, self.quads)]
        return caps, tris, ells, quads, labs


def _unit(v: np.ndarray) -> np.ndarray:
    n = np.linalg.norm(v)
    return v / n if n > 1e-12 else v


def hand_primitives(keypoints: np.ndarray, geometry: HandGeometry | None = None, label: int = LABEL_HAND,
                    arm_label: int | None = LABEL_ARM, out: Primitives | None = None) -> Primitives:
    """The surface of a hand (and its forearm, unless ``arm_label`` is None) from its 21 keypoints
    (camera frame, metres, MediaPipe order); works for right and left hands alike."""
    g = geometry or HandGeometry()
    s = g.scale
    kp = np.asarray(keypoints, dtype=float)
    if kp.shape != (21, 3):
        raise ValueError(f"hand keypoints must be (21, 3), got {kp.shape}")
    P = out if out is not None else Primitives()
    for name, chain in FINGERS.items():
        radii = g.radii[name]
        for k, (i, j) in enumerate(zip(chain[:-1], chain[1:])):
            r = radii[k] * s
            a, b = kp[i], kp[j]
            if j in TIPS:  # the finger ends at the tip keypoint: the cap's centre lies one radius short of it
                seg = b - a
                L = np.linalg.norm(seg)
                b = a + seg * max(L - r, 0.0) / L if L > 1e-9 else a
            P.capsule(a, b, r, label)
    # Palm: a sphere-swept fan over the polygon ulnar wrist corner - wrist - thumb CMC - index,
    # middle, ring and little finger MCPs (not planar: a fan from its centroid).
    w, cmc, mcps = kp[0], kp[1], kp[[5, 9, 13, 17]]
    axis = _unit(kp[9] - w)
    across = kp[17] - kp[5]
    ulnar = _unit(across - (across @ axis) * axis)
    wu = w + ulnar * g.wrist_ulnar * s
    poly = np.vstack([wu, w, cmc, mcps])
    ctr = poly.mean(axis=0)
    rp = g.palm_radius * s
    for k in range(len(poly)):
        a, b = poly[k], poly[(k + 1) % len(poly)]
        P.swept_triangle(ctr, a, b, rp, label, edges=False)
        P.capsule(a, b, rp, label)  # the rim
        P.capsule(ctr, a, rp, label)  # the spoke: fills the crease between two faces of the fan
    # The web between the thumb and the index metacarpals (thin; it folds away when the thumb is adducted).
    P.swept_triangle(cmc, kp[2], kp[5], g.web_radius * s, label)
    if arm_label is not None:
        f = _unit(w - kp[9])  # the forearm continues the middle finger's metacarpal beyond the wrist
        r0, r1 = g.forearm_radii
        n = max(int(g.forearm_segments), 1)
        L = g.forearm_length * s
        x0 = g.forearm_start * s
        knots = np.linspace(x0, L, n + 1)
        for k in range(n):
            r = (r0 + (r1 - r0) * k / max(n - 1, 1)) * s
            P.capsule(w + f * knots[k], w + f * knots[k + 1], r, arm_label)
    return P


def forearm_end(keypoints: np.ndarray, geometry: HandGeometry | None = None) -> np.ndarray:
    """The far end (the elbow) of the forearm ``hand_primitives`` draws."""
    g = geometry or HandGeometry()
    kp = np.asarray(keypoints, dtype=float)
    return kp[0] + _unit(kp[0] - kp[9]) * g.forearm_length * g.scale


# --------------------------------------------------------------------------------------------
# Ray casting kernels. A pixel's ray is o + t·d with d = ((u - cx)/fx, (v - cy)/fy, 1) and the
# origin o = (ox, 0, 0) (ox = 0: the camera; the projector's baseline: the projector), so that t is
# the depth z of the hit point. Each kernel z-tests its hits into zbuf and writes the cosine
# between the outward normal and the reversed ray (cosb) and the label (labb).


@njit(cache=True, nogil=True, inline="always")
def _bbox(lx, ly, lz, hx, hy, hz, ox, fx, fy, cx, cy, W, H):
    """Pixel rectangle [u0, u1) x [v0, v1) covering the projection of an axis-aligned box."""
    if lz <= 1e-3:
        if hz <= 1e-3:
            return 0, 0, 0, 0
        return 0, W, 0, H  # straddles the camera plane: the whole image
    umin, umax, vmin, vmax = 1e30, -1e30, 1e30, -1e30
    for x in (lx, hx):
        for y in (ly, hy):
            for z in (lz, hz):
                uu = fx * (x - ox) / z + cx
                vv = fy * y / z + cy
                umin = min(umin, uu)
                umax = max(umax, uu)
                vmin = min(vmin, vv)
                vmax = max(vmax, vv)
    u0 = max(int(np.floor(umin)), 0)
    u1 = min(int(np.ceil(umax)) + 1, W)
    v0 = max(int(np.floor(vmin)), 0)
    v1 = min(int(np.ceil(vmax)) + 1, H)
    if u1 <= u0 or v1 <= v0:
        return 0, 0, 0, 0
    return u0, u1, v0, v1


@njit(cache=True, nogil=True, inline="always")
def _sphere_t(ox, oy, oz, dx, dy, dz, rdrd, sx, sy, sz, r):
    ocx, ocy, ocz = ox - sx, oy - sy, oz - sz
    b = dx * ocx + dy * ocy + dz * ocz
    c = ocx * ocx + ocy * ocy + ocz * ocz - r * r
    h = b * b - rdrd * c
    if h < 0.0:
        return -1.0
    return (-b - np.sqrt(h)) / rdrd


@njit(cache=True, nogil=True, inline="always")
def _store(zbuf, cosb, labb, v, u, t, cos, lab):
    """Write a hit that passed the z-buffer test: depth ``t``, view cosine ``cos``, label ``lab``."""
    zbuf[v, u] = t
    cosb[v, u] = cos
    labb[v, u] = lab


@njit(cache=True, nogil=True, inline="always")
def _hit(zbuf, cosb, labb, v, u, t, nx, ny, nz, dx, dy, ray_len, lab):
    """A surface hit at ray parameter ``t`` (the z-buffer test passed): its depth, the cosine
    between its normal (nx, ny, nz, any length) and the view ray (dx, dy, 1) of length ``ray_len``,
    and its label."""
    nn = np.sqrt(nx * nx + ny * ny + nz * nz)
    _store(zbuf, cosb, labb, v, u, t, -(nx * dx + ny * dy + nz) / (nn * ray_len) if nn > 0 else 1.0, lab)


@njit(cache=True, nogil=True, inline="always")
def _plane_normal(ux, uy, uz, vx, vy, vz):
    """The unit normal u x v / |u x v| of the plane spanned by u and v, and False where u and v
    are (nearly) parallel."""
    nx, ny, nz = uy * vz - uz * vy, uz * vx - ux * vz, ux * vy - uy * vx
    nn = np.sqrt(nx * nx + ny * ny + nz * nz)
    if nn < 1e-15:
        return 0.0, 0.0, 0.0, False
    return nx / nn, ny / nn, nz / nn, True


@njit(cache=True, nogil=True, inline="always")
def _ray_dn(u, v, fx, fy, cx, cy, nx, ny, nz):
    """Pixel (u, v)'s ray direction (dx, dy, 1) and its dot product with the unit normal n."""
    dx = (u - cx) / fx
    dy = (v - cy) / fy
    return dx, dy, dx * nx + dy * ny + nz


@njit(cache=True, nogil=True)
def _draw_capsules(caps, labels, ox, fx, fy, cx, cy, zbuf, cosb, labb):
    H, W = zbuf.shape
    for k in range(caps.shape[0]):
        ax, ay, az, bx, by, bz, r = caps[k, 0], caps[k, 1], caps[k, 2], caps[k, 3], caps[k, 4], caps[k, 5], caps[k, 6]
        u0, u1, v0, v1 = _bbox(min(ax, bx) - r, min(ay, by) - r, min(az, bz) - r, max(ax, bx) + r,
                               max(ay, by) + r, max(az, bz) + r, ox, fx, fy, cx, cy, W, H)
        bax, bay, baz = bx - ax, by - ay, bz - az
        baba = bax * bax + bay * bay + baz * baz
        oax, oay, oaz = ox - ax, -ay, -az
        baoa = bax * oax + bay * oay + baz * oaz
        oaoa = oax * oax + oay * oay + oaz * oaz
        lab = labels[k]
        for v in range(v0, v1):
            dy = (v - cy) / fy
            for u in range(u0, u1):
                dx = (u - cx) / fx
                rdrd = dx * dx + dy * dy + 1.0
                t = -1.0
                cxs, cys, czs = ax, ay, az  # centre of the hit sphere, if a cap is hit
                body = False
                if baba > 1e-18:
                    bard = bax * dx + bay * dy + baz
                    rdoa = dx * oax + dy * oay + oaz
                    qa = baba * rdrd - bard * bard
                    if qa > 1e-12 * baba * rdrd:
                        qb = baba * rdoa - baoa * bard
                        qc = baba * oaoa - baoa * baoa - r * r * baba
                        h = qb * qb - qa * qc
                        if h < 0.0:
                            continue
                        t = (-qb - np.sqrt(h)) / qa
                        y = baoa + t * bard
                        if 0.0 < y < baba:
                            body = True
                        else:
                            if y >= baba:
                                cxs, cys, czs = bx, by, bz
                            t = _sphere_t(ox, 0.0, 0.0, dx, dy, 1.0, rdrd, cxs, cys, czs, r)
                    else:  # the ray runs along the axis: the nearer of the two caps
                        t = _sphere_t(ox, 0.0, 0.0, dx, dy, 1.0, rdrd, ax, ay, az, r)
                        t2 = _sphere_t(ox, 0.0, 0.0, dx, dy, 1.0, rdrd, bx, by, bz, r)
                        if t2 > 0.0 and (t <= 0.0 or t2 < t):
                            t = t2
                            cxs, cys, czs = bx, by, bz
                else:
                    t = _sphere_t(ox, 0.0, 0.0, dx, dy, 1.0, rdrd, ax, ay, az, r)
                if t <= 0.0 or t >= zbuf[v, u]:
                    continue
                px, py, pz = ox + t * dx, t * dy, t
                if body:
                    y = (bax * (px - ax) + bay * (py - ay) + baz * (pz - az)) / baba
                    nx, ny, nz = px - ax - bax * y, py - ay - bay * y, pz - az - baz * y
                else:
                    nx, ny, nz = px - cxs, py - cys, pz - czs
                _hit(zbuf, cosb, labb, v, u, t, nx, ny, nz, dx, dy, np.sqrt(rdrd), lab)


@njit(cache=True, nogil=True)
def _draw_triangles(tris, labels, ox, fx, fy, cx, cy, zbuf, cosb, labb):
    H, W = zbuf.shape
    for k in range(tris.shape[0]):
        ax, ay, az = tris[k, 0], tris[k, 1], tris[k, 2]
        e1x, e1y, e1z = tris[k, 3] - ax, tris[k, 4] - ay, tris[k, 5] - az
        e2x, e2y, e2z = tris[k, 6] - ax, tris[k, 7] - ay, tris[k, 8] - az
        r = tris[k, 9]
        nx, ny, nz, ok = _plane_normal(e1x, e1y, e1z, e2x, e2y, e2z)
        if not ok:
            continue
        d00 = e1x * e1x + e1y * e1y + e1z * e1z
        d01 = e1x * e2x + e1y * e2y + e1z * e2z
        d11 = e2x * e2x + e2y * e2y + e2z * e2z
        den = d00 * d11 - d01 * d01
        lx = min(ax, ax + e1x, ax + e2x) - r
        ly = min(ay, ay + e1y, ay + e2y) - r
        lz = min(az, az + e1z, az + e2z) - r
        hx = max(ax, ax + e1x, ax + e2x) + r
        hy = max(ay, ay + e1y, ay + e2y) + r
        hz = max(az, az + e1z, az + e2z) + r
        u0, u1, v0, v1 = _bbox(lx, ly, lz, hx, hy, hz, ox, fx, fy, cx, cy, W, H)
        lab = labels[k]
        for v in range(v0, v1):
            for u in range(u0, u1):
                dx, dy, dn = _ray_dn(u, v, fx, fy, cx, cy, nx, ny, nz)
                if abs(dn) < 1e-12:
                    continue
                best = 1e30
                sgn = 0.0
                for s in (-1.0, 1.0):
                    # plane through a + s·r·n
                    t = ((ax + s * r * nx - ox) * nx + (ay + s * r * ny) * ny + (az + s * r * nz) * nz) / dn
                    if t <= 0.0 or t >= best:
                        continue
                    qx, qy, qz = ox + t * dx - s * r * nx - ax, t * dy - s * r * ny - ay, t - s * r * nz - az
                    d20 = qx * e1x + qy * e1y + qz * e1z
                    d21 = qx * e2x + qy * e2y + qz * e2z
                    bv = (d11 * d20 - d01 * d21) / den
                    bw = (d00 * d21 - d01 * d20) / den
                    if bv >= 0.0 and bw >= 0.0 and bv + bw <= 1.0:
                        best = t
                        sgn = s
                if sgn == 0.0 or best >= zbuf[v, u]:
                    continue
                _store(zbuf, cosb, labb, v, u, best, -sgn * dn / np.sqrt(dx * dx + dy * dy + 1.0), lab)


@njit(cache=True, nogil=True)
def _draw_ellipsoids(ells, labels, ox, fx, fy, cx, cy, zbuf, cosb, labb):
    H, W = zbuf.shape
    for k in range(ells.shape[0]):
        c = ells[k, 0:3]
        R = ells[k, 3:12].reshape(3, 3)  # columns: the ellipsoid's axes
        rr = ells[k, 12:15]
        ext = np.zeros(3)
        for i in range(3):
            ext[i] = np.sqrt((R[i, 0] * rr[0]) ** 2 + (R[i, 1] * rr[1]) ** 2 + (R[i, 2] * rr[2]) ** 2)
        u0, u1, v0, v1 = _bbox(c[0] - ext[0], c[1] - ext[1], c[2] - ext[2], c[0] + ext[0], c[1] + ext[1],
                               c[2] + ext[2], ox, fx, fy, cx, cy, W, H)
        # origin in the unit sphere's frame
        o = np.array([ox - c[0], -c[1], -c[2]])
        ol = np.zeros(3)
        for i in range(3):
            ol[i] = (R[0, i] * o[0] + R[1, i] * o[1] + R[2, i] * o[2]) / rr[i]
        oo = ol[0] * ol[0] + ol[1] * ol[1] + ol[2] * ol[2]
        lab = labels[k]
        for v in range(v0, v1):
            dy = (v - cy) / fy
            for u in range(u0, u1):
                dx = (u - cx) / fx
                l0 = (R[0, 0] * dx + R[1, 0] * dy + R[2, 0]) / rr[0]
                l1 = (R[0, 1] * dx + R[1, 1] * dy + R[2, 1]) / rr[1]
                l2 = (R[0, 2] * dx + R[1, 2] * dy + R[2, 2]) / rr[2]
                a = l0 * l0 + l1 * l1 + l2 * l2
                b = ol[0] * l0 + ol[1] * l1 + ol[2] * l2
                h = b * b - a * (oo - 1.0)
                if h < 0.0:
                    continue
                t = (-b - np.sqrt(h)) / a
                if t <= 0.0 or t >= zbuf[v, u]:
                    continue
                q0, q1, q2 = (ol[0] + t * l0) / rr[0], (ol[1] + t * l1) / rr[1], (ol[2] + t * l2) / rr[2]
                nx = R[0, 0] * q0 + R[0, 1] * q1 + R[0, 2] * q2
                ny = R[1, 0] * q0 + R[1, 1] * q1 + R[1, 2] * q2
                nz = R[2, 0] * q0 + R[2, 1] * q1 + R[2, 2] * q2
                _hit(zbuf, cosb, labb, v, u, t, nx, ny, nz, dx, dy, np.sqrt(dx * dx + dy * dy + 1.0), lab)


@njit(cache=True, nogil=True)
def _draw_quads(quads, labels, ox, fx, fy, cx, cy, zbuf, cosb, labb):
    H, W = zbuf.shape
    for k in range(quads.shape[0]):
        c0, c1, c2 = quads[k, 0], quads[k, 1], quads[k, 2]
        Ux, Uy, Uz, Vx, Vy, Vz = quads[k, 3], quads[k, 4], quads[k, 5], quads[k, 6], quads[k, 7], quads[k, 8]
        nx, ny, nz, ok = _plane_normal(Ux, Uy, Uz, Vx, Vy, Vz)
        if not ok:
            continue
        UU = Ux * Ux + Uy * Uy + Uz * Uz
        VV = Vx * Vx + Vy * Vy + Vz * Vz
        lx = hx = c0
        ly = hy = c1
        lz = hz = c2
        for su in (-1.0, 1.0):
            for sv in (-1.0, 1.0):
                x, y, z = c0 + su * Ux + sv * Vx, c1 + su * Uy + sv * Vy, c2 + su * Uz + sv * Vz
                lx, ly, lz = min(lx, x), min(ly, y), min(lz, z)
                hx, hy, hz = max(hx, x), max(hy, y), max(hz, z)
        u0, u1, v0, v1 = _bbox(lx, ly, lz, hx, hy, hz, ox, fx, fy, cx, cy, W, H)
        num = (c0 - ox) * nx + c1 * ny + c2 * nz
        lab = labels[k]
        for v in range(v0, v1):
            for u in range(u0, u1):
                dx, dy, dn = _ray_dn(u, v, fx, fy, cx, cy, nx, ny, nz)
                if abs(dn) < 1e-12:
                    continue
                t = num / dn
                if t <= 0.0 or t >= zbuf[v, u]:
                    continue
                px, py, pz = ox + t * dx - c0, t * dy - c1, t - c2
                if abs(px * Ux + py * Uy + pz * Uz) > UU or abs(px * Vx + py * Vy + pz * Vz) > VV:
                    continue
                _store(zbuf, cosb, labb, v, u, t, abs(dn) / np.sqrt(dx * dx + dy * dy + 1.0), lab)


@njit(cache=True, nogil=True)
def _shade_kernel(label, cosv, palette, noise, tex, offs, out):
    """Lambert shading from a light at the camera plus per-pixel, per-channel noise (the noise
    field read at three offsets that keep the image inside it)."""
    H, W = label.shape
    for v in range(H):
        for u in range(W):
            light = pixel_light(label, cosv, out, v, u, 0.55, 0.45)
            if light < 0.0:
                continue
            lab = label[v, u]
            for k in range(3):
                n = noise * tex[v + offs[2 * k], u + offs[2 * k + 1]]
                out[v, u, k] = to_byte(palette[lab, k] * light + n + 0.5)  # rounded


class RenderResult(NamedTuple):
    depth: np.ndarray  # (H, W) float32 metres after the sensor model, 0 = no data
    color: np.ndarray  # (H, W, 3) uint8, registered to depth
    label: np.ndarray  # (H, W) int16 scene label of each pixel (before dropouts), -1 = nothing
    true_depth: np.ndarray  # (H, W) float32 metres, noise-free, inf = nothing
    raw: np.ndarray  # (H, W) uint16 Kinect 11-bit disparity (2047 = no data)
    cos_view: np.ndarray  # (H, W) float32 cosine between surface normal and the ray


@dataclass
class Layer:
    """Rendered buffers of a set of primitives (camera view, and the projector's depth)."""

    z: np.ndarray
    cos: np.ndarray
    label: np.ndarray
    z_projector: np.ndarray | None


class KeypointRenderer:
    """Ray-casts ``Primitives`` into a Kinect v1 depth + registered colour frame."""

    def __init__(self, intr: Intrinsics = KINECT_V1, noise: KinectNoiseModel | None = None,
                 color_noise: float = 4.0) -> None:
        self.intr = intr
        self.noise = noise or KinectNoiseModel()
        self.color_noise = float(color_noise)

    def _cast(self, prims, ox: float, base: Layer | None, projector: bool) -> tuple:
        H, W = self.intr.height, self.intr.width
        if base is None:
            z = np.full((H, W), np.inf)
            cos = np.zeros((H, W), dtype=np.float32)
            lab = np.full((H, W), LABEL_NONE, dtype=np.int16)
        else:
            src = base.z_projector if projector else base.z
            z = src.copy()
            cos = base.cos.copy() if not projector else np.zeros((H, W), dtype=np.float32)
            lab = base.label.copy() if not projector else np.full((H, W), LABEL_NONE, dtype=np.int16)
        caps, tris, ells, quads, (lc, lt, le, lq) = prims.packed() if isinstance(prims, Primitives) else prims
        i = self.intr
        args = (ox, float(i.fx), float(i.fy), float(i.cx), float(i.cy), z, cos, lab)
        if len(quads):
            _draw_quads(quads, lq, *args)
        if len(ells):
            _draw_ellipsoids(ells, le, *args)
        if len(tris):
            _draw_triangles(tris, lt, *args)
        if len(caps):
            _draw_capsules(caps, lc, *args)
        return z, cos, lab

    def layer(self, prims: Primitives) -> Layer:
        """Render a static set of primitives once (camera and projector), to draw moving ones over."""
        prims = prims.packed()
        z, cos, lab = self._cast(prims, 0.0, None, False)
        zp = self._cast(prims, self.noise.baseline, None, True)[0] if self.noise.enabled else None
        return Layer(z, cos, lab, zp)

    def geometry(self, prims: Primitives, base: Layer | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Noise-free depth (inf = nothing), cosine of the view angle and labels of the primitives
        drawn over ``base``."""
        return self._cast(prims, 0.0, base, False)

    def render(self, prims: Primitives, palette: dict, rng: np.random.Generator,
               base: Layer | None = None) -> RenderResult:
        """One frame of ``prims`` drawn over ``base``: depth through the Kinect sensor model, and
        colour (``palette``: label -> RGB)."""
        prims = prims.packed()
        z, cos, lab = self._cast(prims, 0.0, base, False)
        shadow = None
        if self.noise.enabled:
            zp = self._cast(prims, self.noise.baseline, base, True)[0]
            shadow = self.noise.projector_shadow(z, zp, self.intr)
        valid = self.noise.valid_mask(z, cos, shadow)
        raw = self.noise.measure_raw(z, valid, rng)
        depth = self.noise.raw_to_depth(raw).astype(np.float32)
        color = self.shade(lab, cos, palette, rng)
        return RenderResult(depth, color, lab, z.astype(np.float32), raw, cos)

    def shade(self, label: np.ndarray, cos: np.ndarray, palette: dict, rng: np.random.Generator) -> np.ndarray:
        pal = np.zeros((N_LABELS, 3), dtype=np.float64)
        for k, rgb in palette.items():
            pal[int(k)] = rgb
        tex = gaussian_texture()
        span = (tex.shape[0] - label.shape[0] + 1, tex.shape[1] - label.shape[1] + 1)
        if min(span) < 1:
            raise ValueError(f"image {label.shape} larger than the noise field {tex.shape}")
        offs = np.array([int(rng.integers(0, span[j % 2])) for j in range(6)], dtype=np.int64)
        out = np.empty(label.shape + (3,), dtype=np.uint8)
        _shade_kernel(label, np.ascontiguousarray(cos, dtype=np.float32), pal, self.color_noise, tex, offs, out)
        return out
