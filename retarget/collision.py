"""Finger self-collision: the URDF's collision geometry between links of different fingers.

Two views of the same geometry:

- **checking** (``penetrations``): Pinocchio's collision model (``buildGeomFromUrdf``) through coal
  (hpp-fcl), meshes as their convex hulls, every pair of geometries on different fingers — exact,
  about a millisecond a posture: for benchmarks, tests and ``teleop hands check``;
- **solving** (``CapsuleSet``): one capsule per finger link, fitted to that link's collision
  geometry (its principal axis, its extent across it), distances between capsules of different
  fingers in closed form with their Jacobians — a few tens of microseconds, inside the IK
  (``retarget.retargeter.ik_solve`` keeps every pair at least ``margin`` apart).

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


def _fit_capsule(points: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
    c = points.mean(axis=0)
    _, _, vt = np.linalg.svd(points - c, full_matrices=False)
    ax = vt[0]
    t = (points - c) @ ax
    ext = np.abs((points - c) @ vt[1:].T).max(axis=0) if len(vt) > 1 else np.zeros(2)
    r = float(ext.mean())
    lo, hi = t.min() + r, t.max() - r
    if lo > hi:
        lo = hi = 0.5 * (t.min() + t.max())
    return c + lo * ax, c + hi * ax, r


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


def _segment_distances(p1, q1, p2, q2):
    """Closest points of segments (p1,q1) and (p2,q2), vectorised over rows (Ericson 5.1.9)."""
    d1, d2, r = q1 - p1, q2 - p2, p1 - p2
    a = np.einsum("ij,ij->i", d1, d1)
    e = np.einsum("ij,ij->i", d2, d2)
    f = np.einsum("ij,ij->i", d2, r)
    c = np.einsum("ij,ij->i", d1, r)
    b = np.einsum("ij,ij->i", d1, d2)
    denom = a * e - b * b
    eps = 1e-12
    s = np.where(denom > eps, np.clip((b * f - c * e) / np.maximum(denom, eps), 0.0, 1.0), 0.0)
    t = (b * s + f) / np.maximum(e, eps)
    s = np.where(t < 0, np.clip(-c / np.maximum(a, eps), 0.0, 1.0), np.where(t > 1, np.clip((b - c) / np.maximum(a, eps), 0.0, 1.0), s))
    t = np.clip(t, 0.0, 1.0)
    c1 = p1 + d1 * s[:, None]
    c2 = p2 + d2 * t[:, None]
    return c1, c2


class CapsuleSet:
    """Capsules on the finger links and the pairs of them on different fingers."""

    def __init__(self, robot: RobotHand, capsules: list[Capsule], source: str) -> None:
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
        self.rsum = self.radius[self.pairs[:, 0]] + self.radius[self.pairs[:, 1]] if len(pairs) else np.zeros(0)

    @staticmethod
    def build(robot: RobotHand) -> "CapsuleSet":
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
        for j, f in sorted(jf.items()):
            if j in pts:
                a, b, r = _fit_capsule(np.concatenate(pts[j]))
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
        return CapsuleSet(robot, caps, source)

    def _world(self) -> tuple[np.ndarray, np.ndarray]:
        d = self.robot.data
        A = np.empty_like(self.A)
        B = np.empty_like(self.B)
        for i, j in enumerate(self.joints):
            M = d.oMi[j]
            R, p = M.rotation, M.translation
            A[i] = R @ self.A[i] + p
            B[i] = R @ self.B[i] + p
        return A, B

    def distances(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Signed distances (P,) between the capsule pairs at the robot's last forward kinematics
        (``robot.data``), and the closest points (P, 3) in the world frame."""
        if not len(self.pairs):
            z = np.zeros((0, 3))
            return np.zeros(0), z, z
        A, B = self._world()
        i, k = self.pairs[:, 0], self.pairs[:, 1]
        c1, c2 = _segment_distances(A[i], B[i], A[k], B[k])
        return np.linalg.norm(c1 - c2, axis=1) - self.rsum, c1, c2

    def distance_jacobian(self, rows: np.ndarray, c1: np.ndarray, c2: np.ndarray) -> np.ndarray:
        """∂d/∂q_actuated (len(rows), n) for the given pairs; needs ``computeJointJacobians`` at q."""
        pin = self.robot.pin
        m, d = self.robot.model, self.robot.data
        out = np.zeros((len(rows), self.robot.n))
        for r, (pi, x1, x2) in enumerate(zip(rows, c1, c2)):
            i, k = self.pairs[pi]
            nrm = x1 - x2
            L = np.linalg.norm(nrm)
            if L < 1e-9:
                continue
            nrm /= L
            J = np.zeros((3, m.nv))
            for cap, x, sgn in ((i, x1, 1.0), (k, x2, -1.0)):
                j = self.joints[cap]
                Jj = pin.getJointJacobian(m, d, j, pin.LOCAL_WORLD_ALIGNED)
                off = x - d.oMi[j].translation
                J += sgn * (Jj[:3] - np.cross(off, Jj[3:].T).T)
            out[r] = nrm @ J @ self.robot.E
        return out


class Penetration(NamedTuple):
    depth_mm: float  # the deepest penetration (0: none)
    pairs: list[tuple[str, str, float]]  # (geometry, geometry, depth mm) with depth > tolerance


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
        for a in range(len(self.finger)):
            for b in range(a + 1, len(self.finger)):
                if self.finger[a] >= 0 and self.finger[b] >= 0 and self.finger[a] != self.finger[b]:
                    gm.addCollisionPair(pin.CollisionPair(a, b))
        self.model = gm
        self.data = pin.GeometryData(gm)

    @property
    def n_pairs(self) -> int:
        return len(self.model.collisionPairs)

    def penetration(self, q: np.ndarray, tolerance_mm: float = 1.0) -> Penetration:
        pin, r = self.pin, self.robot
        pin.computeDistances(r.model, r.data, self.model, self.data, r.full(q))
        deep, bad = 0.0, []
        for cp, res in zip(self.model.collisionPairs, self.data.distanceResults):
            dmm = -1000.0 * res.min_distance
            if dmm > 0:
                deep = max(deep, dmm)
                if dmm > tolerance_mm:
                    bad.append((self.model.geometryObjects[cp.first].name, self.model.geometryObjects[cp.second].name,
                                round(dmm, 2)))
        return Penetration(deep, bad)
