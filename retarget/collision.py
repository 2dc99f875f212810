"""Finger self-collision: the URDF's collision geometry between links of different fingers.

Two views of the same geometry:

- **checking** (``CollisionChecker.penetration``): Pinocchio's collision model
  (``buildGeomFromUrdf``) through coal (hpp-fcl), meshes as their convex hulls, every pair of
  geometries on different fingers — exact, about a millisecond a posture: for benchmarks and tests.
  "Colliding" there means a penetration deeper than 1 mm, the fingertip links of a pinching
  thumb/finger pair (``contact``) excepted;
- **solving** (``CapsuleSet``): capsules bounding each finger link's collision geometry (every
  vertex inside; a flat link gets up to three side by side), distances between capsules of
  different fingers in closed form with their Jacobians (``retarget.kinematics``, compiled: a
  microsecond or so for all pairs), inside the IK (``retarget.retargeter.ik_solve`` pushes pairs
  closer than a margin apart, the fingertip links of a pinching pair excepted). Because they bound
  the geometry, capsules kept apart keep the exact geometry apart; pairs already overlapping in the
  open hand (knuckles side by side) are kept no closer than they are there.

Without coal, or for links without collision geometry, the capsule is the link's segment (joint →
next joint or fingertip) with a radius of 7% of the finger's length.
"""
from __future__ import annotations

import logging
from typing import NamedTuple

import numpy as np

from .robot_hand import RobotHand

log = logging.getLogger(__name__)

FALLBACK_RADIUS = 0.07  # x the finger's length, for a link without collision geometry
PINCH_TOUCH = -0.001  # m: a pinching pair's fingertip capsules may overlap this much (bounding capsules are
# rounder than the geometry they hold: at 0 Allegro's tip geometries stayed a few mm apart)
CONTACT_TOLERANCE_MM = 2.0  # a pinching pair's fingertips touching deeper than this counts as colliding


def _shape_points(geom) -> np.ndarray | None:
    """Points on (the hull of) a coal collision shape, in its own frame."""
    name = type(geom).__name__
    if name == "Box":
        h = np.asarray(geom.halfSide)
        return np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)]) * h
    if name in ("Cylinder", "Capsule", "Cone"):
        r, hl = float(geom.radius), float(geom.halfLength)
        a = np.linspace(0, 2 * np.pi, 12, endpoint=False)
        ring = np.stack([r * np.cos(a), r * np.sin(a), np.zeros_like(a)], axis=1)
        pts = [ring + [0, 0, -hl], ring + [0, 0, hl]]
        if name == "Capsule":
            pts.append(np.array([[0, 0, -hl - r], [0, 0, hl + r]]))
        return np.concatenate(pts)
    if name == "Sphere":
        r = float(geom.radius)
        return np.concatenate([np.eye(3) * r, -np.eye(3) * r])
    if hasattr(geom, "vertices"):
        v = np.asarray(geom.vertices(), dtype=float)
        return v if len(v) else None
    return None


def _fit_capsule(parts: list[np.ndarray], axis: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray, float]:
    """The bounding capsule of a link's geometries (point sets, joint frame): along the principal
    axis of their bounding boxes' corners (each geometry weighs the same, however many vertices its
    mesh has: a 700-vertex fingertip ball turned Allegro's distal capsule sideways), radius the
    largest distance of a point from that axis, the segment as short as covers every point (so the
    capsule holds the whole link)."""
    corners = np.concatenate([_box_corners(p) for p in parts])
    points = np.concatenate(parts)
    c = corners.mean(axis=0)
    if axis is None:
        _, _, vt = np.linalg.svd(corners - c, full_matrices=False)
        ax = vt[0]
    else:
        ax = axis
        c = points.mean(axis=0)
    t = (points - c) @ ax
    rho = np.linalg.norm((points - c) - t[:, None] * ax, axis=1)
    r = float(rho.max())
    cap = np.sqrt(np.maximum(r * r - rho * rho, 0.0))
    lo, hi = float((t + cap).min()), float((t - cap).max())
    if lo > hi:
        lo = hi = 0.5 * (lo + hi)
    return c + lo * ax, c + hi * ax, r


MAX_SPLIT = 3  # capsules per link at most


def _fit_capsules(parts: list[np.ndarray]) -> list[tuple[np.ndarray, np.ndarray, float]]:
    """Bounding capsules of a link: one, or for a flat link (its bounding boxes' corners wider across
    one side than the other by 1.6x or more; Inspire's thumb links, Allegro's knuckles) up to
    MAX_SPLIT side by side, each bounding the points of one slice across the wide side: together
    they hold every point, with radii about the thin side's (one capsule there is as wide as the
    wide side, which pushed fingers apart that were not touching)."""
    corners = np.concatenate([_box_corners(p) for p in parts])
    c = corners.mean(axis=0)
    _, sv, vt = np.linalg.svd(corners - c, full_matrices=False)
    points = np.concatenate(parts)
    u = (points - c) @ vt[1]
    w = (points - c) @ vt[2]
    wide, thin = np.ptp(u), max(np.ptp(w), 1e-6)
    k = int(min(MAX_SPLIT, max(1, np.floor(wide / thin / 1.6 + 0.5)))) if wide > 1.6 * thin else 1
    if k == 1:
        return [_fit_capsule(parts)]
    edges = np.linspace(u.min(), u.max(), k + 1)
    out = []
    for i in range(k):
        sl = points[(u >= edges[i] - 1e-12) & (u <= edges[i + 1] + 1e-12)]
        if len(sl):
            out.append(_fit_capsule([sl], vt[0]))
    return out


TIP_SLICES = 2  # capsules along a fingertip link made of one dense mesh. Measured: Shadow's sliced
# fingertips let the ring finger's pinch close (surfaces 4.5 -> 0.4 mm apart); Allegro's fingertip
# links (a phalanx and a ball, two geometries) sliced took twice the solve time and closed no better


def _fit_tip_capsules(parts: list[np.ndarray]) -> list[tuple[np.ndarray, np.ndarray, float]]:
    """Bounding capsules of a fingertip link: for one mesh (dense vertices, 200 or more), TIP_SLICES
    slices along its length, each bounded as ``_fit_capsules`` does (together they
    hold every vertex); otherwise ``_fit_capsules``."""
    points = np.concatenate(parts)
    if len(parts) > 1 or len(points) < 200:
        return _fit_capsules(parts)
    corners = np.concatenate([_box_corners(p) for p in parts])  # each geometry weighs the same
    c = corners.mean(axis=0)
    _, _, vt = np.linalg.svd(corners - c, full_matrices=False)
    t = (points - c) @ vt[0]
    edges = np.linspace(t.min(), t.max(), TIP_SLICES + 1)
    out = []
    for i in range(TIP_SLICES):
        sl = points[(t >= edges[i] - 1e-12) & (t <= edges[i + 1] + 1e-12)]
        if len(sl) >= 4:
            out.extend(_fit_capsules([sl]))
    return out


def _box_corners(p: np.ndarray) -> np.ndarray:
    lo, hi = p.min(0), p.max(0)
    return np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])


def _geometry_model(robot: RobotHand):
    import pinocchio as pin

    cfg = robot.config
    return pin.buildGeomFromUrdf(robot.model, str(cfg.urdf), pin.COLLISION,
                                 package_dirs=[str(cfg.package_dir), str(cfg.urdf.parent)])


def joint_fingers(robot: RobotHand) -> dict[int, int]:
    """Pinocchio joint id → the index of the finger whose chain holds it (joints below the palm)."""
    m = robot.model
    palm_support = set(m.supports[m.frames[robot.palm_id].parentJoint])
    out = {}
    for f, tid in enumerate(robot.tip_ids):
        for j in m.supports[m.frames[tid].parentJoint]:
            if j != 0 and j not in palm_support:
                out.setdefault(int(j), f)
    return out


class Capsule(NamedTuple):
    joint: int  # Pinocchio joint id the capsule moves with
    finger: int
    a: np.ndarray  # segment ends in the joint's frame
    b: np.ndarray
    radius: float


class CapsuleSet:
    """Capsules on the finger links and the pairs of them on different fingers."""

    def __init__(self, robot: RobotHand, capsules: list[Capsule], source: str, open_q: np.ndarray | None = None) -> None:
        self.robot = robot
        self.capsules = capsules
        self.source = source  # "urdf collision geometry" | "link segments"
        n = len(capsules)
        pairs = [(i, k) for i in range(n) for k in range(i + 1, n) if capsules[i].finger != capsules[k].finger]
        self.pairs = np.array(pairs, dtype=int).reshape(-1, 2)
        self.joints = [c.joint for c in capsules]
        self.A = np.array([c.a for c in capsules]).reshape(-1, 3)
        self.B = np.array([c.b for c in capsules]).reshape(-1, 3)
        self.radius = np.array([c.radius for c in capsules])
        from .kinematics import Capsules

        self.arrays = Capsules(np.array(self.joints, dtype=np.int64).reshape(-1) - 1, np.ascontiguousarray(self.A),
                               np.ascontiguousarray(self.B), self.radius.astype(float),
                               np.ascontiguousarray(self.pairs, dtype=np.int64), np.full(len(self.pairs), np.inf))
        # Pairs already close in the open hand (adjacent knuckles, where a capsule's rounding overlaps
        # what the exact geometry does not) are kept no closer than they are there.
        q0 = robot.clamp(np.zeros(robot.n)) if open_q is None else np.asarray(open_q, float)
        self.arrays = self.arrays._replace(rest=self.distances(q0))
        # per finger: the pairs between its fingertip link's capsules and another finger's fingertip link's
        tip_joint = {f: robot.model.frames[t].parentJoint for f, t in enumerate(robot.tip_ids)}
        on_tip = np.array([c.joint == tip_joint[c.finger] for c in capsules], dtype=bool)
        fing = np.array([c.finger for c in capsules], dtype=int)
        self._tip_pairs = {}
        for f in range(len(robot.tip_ids)):
            for g in range(len(robot.tip_ids)):
                if f != g and len(pairs):
                    i, k = self.pairs[:, 0], self.pairs[:, 1]
                    m = on_tip[i] & on_tip[k] & (((fing[i] == f) & (fing[k] == g)) | ((fing[i] == g) & (fing[k] == f)))
                    self._tip_pairs[(f, g)] = m
        self._none = np.zeros(len(self.pairs), dtype=np.bool_)
        # per finger: how deep its tip frame sits inside its fingertip link's capsules (the distance
        # from the frame to the surface); a pinch aims the tip frames this far apart (surface contact)
        depth = np.zeros(len(robot.tip_ids))
        for f, tid in enumerate(robot.tip_ids):
            p = np.asarray(robot.model.frames[tid].placement.translation, float)
            for c in capsules:
                if c.finger == f and c.joint == tip_joint[f]:
                    d = c.b - c.a
                    t = float(np.clip((p - c.a) @ d / max(d @ d, 1e-18), 0.0, 1.0))
                    depth[f] = max(depth[f], c.radius - float(np.linalg.norm(p - (c.a + t * d))))
        self.tip_depth = depth

        F = len(robot.tip_ids)
        # tip-frame distance at which two fingertips touch (surface contact), and how far their
        # capsules may overlap then: from the capsules, refined on the exact geometry by
        # ``retarget.pinch.calibrate_contact``
        self.contact = self.tip_depth[:, None] + self.tip_depth[None, :]
        np.fill_diagonal(self.contact, 0.0)
        self.touch = np.full((F, F), -PINCH_TOUCH)

    @staticmethod
    def _closure(pinch) -> np.ndarray:
        return np.ones(len(pinch.a)) if pinch.closure is None else np.asarray(pinch.closure, float)

    def exempt(self, pinch) -> np.ndarray:
        """(P,) bool: the pairs in contact mode for this frame, the fingertip links of each thumb/finger
        pair the human is actually pinching (within PINCH_CLOSE: ``Pinch.closure`` 1). These may
        touch (``rest_for``), never pass through each other."""
        if pinch is None or not len(self.pairs):
            return self._none
        m = self._none.copy()
        for a, b, k in zip(pinch.a, pinch.b, self._closure(pinch)):
            if k >= 1.0:
                m |= self._tip_pairs[(int(a), int(b))]
        return m

    def rest_for(self, pinch, margin: float) -> np.ndarray:
        """The least distance each pair is held to for this frame: the open hand's (``arrays.rest``,
        capped by ``margin`` in the solve); for the fingertips of a thumb/finger pair in a pinch, from
        ``margin`` (the human pair at PINCH_OPEN) down to touching (within PINCH_CLOSE: their capsules
        overlapping by ``touch``, which leaves the exact geometry touching)."""
        if pinch is None or not len(self.pairs):
            return self.arrays.rest
        rest = self.arrays.rest
        relief = np.zeros(len(pinch.a)) if pinch.relief is None else pinch.relief
        for a, b, k, e in zip(pinch.a, pinch.b, self._closure(pinch), relief):
            a, b = int(a), int(b)
            touch = self.touch[a, b] - e
            r = -touch + (1.0 - min(k, 1.0)) * (touch + margin)
            rest = np.where(self._tip_pairs[(a, b)], np.minimum(rest, r), rest)
        return rest

    @staticmethod
    def build(robot: RobotHand, open_q: np.ndarray | None = None) -> "CapsuleSet":
        jf = joint_fingers(robot)
        pts: dict[int, list[np.ndarray]] = {}
        source = "urdf collision geometry"
        try:
            gm = _geometry_model(robot)
            for o in gm.geometryObjects:
                if o.parentJoint in jf:
                    p = _shape_points(o.geometry)
                    if p is not None:
                        M = o.placement
                        pts.setdefault(int(o.parentJoint), []).append(p @ M.rotation.T + M.translation)
        except Exception as e:  # noqa: BLE001 - no coal, or geometry Pinocchio cannot load: segments
            log.info("%s: no collision geometry for the capsules (%s); using link segments", robot.config.urdf, e)
            source = "link segments"
        m = robot.model
        robot.fingertips(robot.clamp(np.zeros(robot.n)))
        d = robot.data
        caps = []
        tip_joints = {int(m.frames[t].parentJoint) for t in robot.tip_ids}
        for j, f in sorted(jf.items()):
            if j in pts:
                fit = _fit_tip_capsules if j in tip_joints else _fit_capsules
                for a, b, r in fit(pts[j]):
                    caps.append(Capsule(j, f, np.asarray(a, float), np.asarray(b, float), float(r)))
                continue
            else:
                # the segment from this joint to its child on the same finger (or the tip frame)
                child = [k for k, g in jf.items() if g == f and m.parents[k] == j]
                Mj = d.oMi[j]
                end = d.oMi[child[0]].translation if child else d.oMf[robot.tip_ids[f]].translation
                b = Mj.rotation.T @ (end - Mj.translation)
                a = np.zeros(3)
                length = np.linalg.norm(d.oMf[robot.tip_ids[f]].translation - d.oMi[min(k for k, g in jf.items() if g == f)].translation)
                r = FALLBACK_RADIUS * length
                if np.linalg.norm(b) < 1e-6:
                    continue  # a joint at its child's origin (a 2-DoF knuckle): its child's capsule covers it
            caps.append(Capsule(j, f, np.asarray(a, float), np.asarray(b, float), float(r)))
        return CapsuleSet(robot, caps, source, open_q)

    def distances(self, q: np.ndarray) -> np.ndarray:
        """Signed distances (P,) between the capsule pairs at q (closed form, compiled)."""
        from .kinematics import pair_distances

        k, c = self.robot.kin, self.arrays
        return pair_distances(np.asarray(q, float), k.parent, k.place, k.axis, k.kind, k.E, k.c, c.joint, c.a, c.b,
                              c.radius, c.pairs)

    def near(self, q: np.ndarray, margin: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The pairs closer than ``margin`` at q: indices, distances and ∂d/∂q_actuated rows."""
        from .kinematics import pair_rows

        k, c = self.robot.kin, self.arrays
        return pair_rows(np.asarray(q, float), k.parent, k.place, k.axis, k.kind, k.anc, k.E, k.c, c.joint, c.a, c.b,
                         c.radius, c.pairs, float(margin))


class Penetration(NamedTuple):
    depth_mm: float  # the deepest penetration that counts (0: none)
    pairs: list[tuple[str, str, float]]  # (geometry, geometry, depth mm) that count, deeper than the tolerance
    contact_mm: float = 0.0  # the deepest pinch contact left out (a ``contact`` pair within its tolerance)


class CollisionChecker:
    """The URDF's collision geometry (convex hulls for meshes) between different fingers, by coal."""

    def __init__(self, robot: RobotHand) -> None:
        import pinocchio as pin

        self.pin = pin
        self.robot = robot
        gm = _geometry_model(robot)
        jf = joint_fingers(robot)
        for o in gm.geometryObjects:
            g = o.geometry
            if hasattr(g, "buildConvexRepresentation"):
                g.buildConvexRepresentation(False)
                o.geometry = g.convex
        self.finger = [jf.get(int(o.parentJoint), -1) for o in gm.geometryObjects]
        tip_joint = {f: robot.model.frames[t].parentJoint for f, t in enumerate(robot.tip_ids)}
        # the geometries moving with each fingertip (the distal link and the tip): these may touch in a pinch
        self.on_tip = [f >= 0 and int(o.parentJoint) == tip_joint[f] for f, o in zip(self.finger, gm.geometryObjects)]
        for a in range(len(self.finger)):
            for b in range(a + 1, len(self.finger)):
                if self.finger[a] >= 0 and self.finger[b] >= 0 and self.finger[a] != self.finger[b]:
                    gm.addCollisionPair(pin.CollisionPair(a, b))
        self.model = gm
        self.data = pin.GeometryData(gm)
        self._tip_index: dict = {}

    @property
    def n_pairs(self) -> int:
        return len(self.model.collisionPairs)

    def penetration(self, q: np.ndarray, tolerance_mm: float = 1.0, contact=(),
                    contact_tolerance_mm: float = CONTACT_TOLERANCE_MM) -> Penetration:
        """The deepest penetration between different fingers' geometry at q, and the pairs deeper
        than ``tolerance_mm``. ``contact``: (finger, finger) index pairs the human is pinching: their
        fingertip-to-fingertip geometry pairs may touch, penetrating up to ``contact_tolerance_mm``
        (reported as ``contact_mm``); deeper, they count like any other pair."""
        dist = self._distances(q, range(self.n_pairs))
        touch = {frozenset(p) for p in contact}
        deep, bad, touching = 0.0, [], 0.0
        for cp, dm in zip(self.model.collisionPairs, dist):
            dmm = -1000.0 * dm
            if dmm > 0:
                a, b = cp.first, cp.second
                if (touch and dmm <= contact_tolerance_mm and self.on_tip[a] and self.on_tip[b]
                        and frozenset((self.finger[a], self.finger[b])) in touch):
                    touching = max(touching, dmm)
                    continue
                deep = max(deep, float(dmm))
                if dmm > tolerance_mm:
                    bad.append((self.model.geometryObjects[a].name, self.model.geometryObjects[b].name,
                                round(dmm, 2)))
        return Penetration(deep, bad, touching)

    def _distances(self, q: np.ndarray, indices) -> np.ndarray:
        """Signed distances (m) of the collision pairs ``indices`` at q, each by coal with a fresh
        request: through Pinocchio's shared GeometryData the same posture gave penetrations from
        -6 to +2 mm (Shadow's fingertips; cached GJK/EPA state from the previous call)."""
        import coal

        pin, r = self.pin, self.robot
        pin.updateGeometryPlacements(r.model, r.data, self.model, self.data, r.full(q))
        objs, oMg = self.model.geometryObjects, self.data.oMg
        out = []
        for k in indices:
            cp = self.model.collisionPairs[k]
            M1, M2 = oMg[cp.first], oMg[cp.second]
            req = coal.DistanceRequest()
            req.enable_signed_distance = True
            out.append(coal.distance(objs[cp.first].geometry, coal.Transform3s(M1.rotation, M1.translation),
                                     objs[cp.second].geometry, coal.Transform3s(M2.rotation, M2.translation),
                                     req, coal.DistanceResult()))
        return np.array(out, dtype=float)

    def _tip_pair_indices(self, a: int, b: int) -> list[int]:
        key = frozenset((a, b))
        if key not in self._tip_index:
            self._tip_index[key] = [k for k, cp in enumerate(self.model.collisionPairs)
                                    if self.on_tip[cp.first] and self.on_tip[cp.second]
                                    and frozenset((self.finger[cp.first], self.finger[cp.second])) == key]
        return self._tip_index[key]

    def tip_gaps_mm(self, q: np.ndarray, pairs) -> np.ndarray:
        """Signed distances (mm; negative: penetration) between the fingertip link geometries of
        each (finger, finger) pair at q: how far apart the fingertip surfaces are (only those pairs'
        geometry is looked at: tens of microseconds)."""
        idx = [self._tip_pair_indices(int(a), int(b)) for a, b in pairs]
        d = self._distances(q, [k for ks in idx for k in ks]) * 1000.0
        out, i = np.full(len(pairs), np.inf), 0
        for n, ks in enumerate(idx):
            if ks:
                out[n] = d[i:i + len(ks)].min()
                i += len(ks)
        return out

    def tip_gap_mm(self, q: np.ndarray, a: int, b: int) -> float:
        """The signed distance (mm; negative: penetration) between fingers a's and b's fingertip
        link geometries at q: how far apart the fingertip surfaces are."""
        return float(self.tip_gaps_mm(q, [(a, b)])[0])
