"""Procedural hand surface: a watertight triangle mesh bound to the hand model's bones.

The surface is the zero level set of a smooth union of the model's round cones (``HandModel.capsules``),
extracted once at the rest posture by marching cubes (scikit-image) and cleaned with trimesh. Each
vertex is bound rigidly to its nearest bone (paper eq. 2: v = T_b(θ) v_b, used by the tracker) and
carries linear-blend-skinning weights over up to four bones (paper eq. 3: v = Σ w_b T_b(θ) T_b(θ0)⁻¹ v0,
used for display and rendering).
"""
from __future__ import annotations

import logging
import os
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
from numba import njit

from tracker.model.hand_model import N_BONES, HandModel, HandPose, HandShape

log = logging.getLogger(__name__)

MAX_INFLUENCES = 4


@njit(cache=True, nogil=True, fastmath=True)
def _lbs(rel, W, B, V, M, t, out):
    # v' = M (Σ_k w_k rel[b_k]) v + t for every vertex
    for i in range(V.shape[0]):
        x, y, z = V[i, 0], V[i, 1], V[i, 2]
        px = py = pz = 0.0
        for k in range(W.shape[1]):
            w = W[i, k]
            if w == 0.0:
                continue
            T = rel[B[i, k]]
            px += w * (T[0, 0] * x + T[0, 1] * y + T[0, 2] * z + T[0, 3])
            py += w * (T[1, 0] * x + T[1, 1] * y + T[1, 2] * z + T[1, 3])
            pz += w * (T[2, 0] * x + T[2, 1] * y + T[2, 2] * z + T[2, 3])
        for r in range(3):
            out[i, r] = M[r, 0] * px + M[r, 1] * py + M[r, 2] * pz + t[r]


def round_cone_sdf(p: np.ndarray, a: np.ndarray, b: np.ndarray, r1: float, r2: float) -> np.ndarray:
    """Signed distance (metres) from points p (N, 3) to the round cone a→b with radii r1, r2."""
    ba = b - a
    l2 = float(ba @ ba)
    rr = r1 - r2
    a2 = l2 - rr * rr
    il2 = 1.0 / l2
    pa = p - a
    y = pa @ ba
    z = y - l2
    x2 = np.sum((pa * l2 - np.outer(y, ba)) ** 2, axis=1)
    y2 = y * y * l2
    z2 = z * z * l2
    k = np.sign(rr) * rr * rr * x2
    d_mid = (np.sqrt(np.maximum(x2 * a2 * il2, 0.0)) + y * rr) * il2 - r1
    d_end = np.sqrt(x2 + z2) * il2 - r2
    d_start = np.sqrt(x2 + y2) * il2 - r1
    out = np.where(np.sign(y) * a2 * y2 < k, d_start, d_mid)
    return np.where(np.sign(z) * a2 * z2 > k, d_end, out)


def smooth_min(a: np.ndarray, b: np.ndarray, k: float) -> np.ndarray:
    """Polynomial smooth minimum: blends two distance fields over a band of width k (metres)."""
    h = np.maximum(k - np.abs(a - b), 0.0) / k
    return np.minimum(a, b) - h * h * k * 0.25


@dataclass(frozen=True)
class HandMesh:
    """Triangle mesh of a hand model, in the model's rest posture, with its bone bindings.

    ``vertices_rest``: (V, 3) in the right-handed root frame at the rest posture; ``faces``: (F, 3);
    ``bone``: (V,) rigid binding; ``local``: (V, 3) vertex in its bone's frame; ``weight_bones`` /
    ``weights``: (V, 4) LBS influences (weights sum to 1).
    """

    model: HandModel
    vertices_rest: np.ndarray
    faces: np.ndarray
    bone: np.ndarray
    local: np.ndarray
    weight_bones: np.ndarray
    weights: np.ndarray
    rest_pose: HandPose

    @property
    def faces_oriented(self) -> np.ndarray:
        """Faces wound counter-clockwise seen from outside, also for a mirrored (left) hand."""
        return self.faces[:, ::-1] if self.model.side == "left" else self.faces

    def rigid(self, pose: HandPose) -> np.ndarray:
        """Camera-frame vertices by rigid per-bone binding (paper eq. 2)."""
        return self.model.points(pose, self.bone, self.local)

    def skinned(self, pose: HandPose, weights: np.ndarray | None = None,
                weight_bones: np.ndarray | None = None) -> np.ndarray:
        """Camera-frame vertices by linear blend skinning (paper eq. 3)."""
        W = self.weights if weights is None else weights
        B = self.weight_bones if weight_bones is None else weight_bones
        # Relative bone motion in the root frame: T_b(θ) T_b(θ0)⁻¹
        rel = pose.root_frames @ np.linalg.inv(self.rest_pose.root_frames)
        out = np.empty_like(self.vertices_rest)
        _lbs(rel, np.ascontiguousarray(W, dtype=np.float64), np.ascontiguousarray(B, dtype=np.int64),
             self.vertices_rest, pose.M, pose.t, out)
        return out

    def trimesh(self, pose: HandPose | None = None, skinned: bool = True):
        import trimesh

        if pose is None:
            v = self.vertices_rest @ self.model.mirror.T
        else:
            v = self.skinned(pose) if skinned else self.rigid(pose)
        return trimesh.Trimesh(v, self.faces_oriented, process=False)

    def export(self, path: str | Path, pose: HandPose | None = None) -> Path:
        """Write the mesh (rest or posed) to OBJ, GLB, PLY or STL, by the file's extension."""
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        self.trimesh(pose).export(str(path))
        return path


def build_hand_mesh(model: HandModel, voxel: float = 0.002, blend: float = 0.004) -> HandMesh:
    """Mesh the model's round cones at the rest posture (cached per shape, voxel and blend)."""
    # Every length and width scales with ``shape.scale``, so the mesh of a scaled hand is the
    # scaled mesh of the unscaled one (and the voxel size scales with it): one marching-cubes run
    # serves every scale the tracker calibrates to.
    s = model.shape.scale
    unit = replace(model.shape, scale=1.0)
    key = (repr(unit), voxel, blend)
    if key not in _CACHE:
        if len(_CACHE) >= 8:
            _CACHE.pop(next(iter(_CACHE)))
        _CACHE[key] = _cached_build(unit, voxel, blend)
    verts, faces, bone, local, order, w = _CACHE[key]
    rest_pose = model.forward(np.zeros(28))
    return HandMesh(model, verts * s, faces, bone, local * s, order, w, rest_pose)


_CACHE: dict = {}
_ARRAYS = ("verts", "faces", "bone", "local", "order", "w")


def _cached_build(shape: HandShape, voxel: float, blend: float):
    """``_build`` through a file cache: the mesh of a shape costs ~2 s (the distance field, marching
    cubes, trimesh's clean-up), loading it ~5 ms; every process that renders or exports pays it
    (the demo's camera process did, before its first frame). The key holds the shape, the grid and a
    digest of the code that builds it, so a change to either builds anew."""
    import hashlib

    from tracker.paths import cache_dir

    here = Path(__file__).resolve()
    code = here.read_bytes() + (here.parent / "hand_model.py").read_bytes()
    digest = hashlib.sha1(repr((repr(shape), voxel, blend)).encode() + code).hexdigest()[:16]
    path = cache_dir() / "hand_mesh" / f"{digest}.npz"
    try:
        with np.load(path) as z:
            return tuple(z[k] for k in _ARRAYS)
    except Exception:  # noqa: BLE001 - not built yet, or unreadable (a truncated file): build it
        pass
    arrays = _build(shape, voxel, blend)
    tmp = path.with_suffix(f".{os.getpid()}.tmp.npz")
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        np.savez(tmp, **dict(zip(_ARRAYS, arrays)))
        os.replace(tmp, path)  # atomic: a concurrent reader sees the whole file or none
    except OSError as e:
        log.warning("hand mesh cache not written (%s): it is rebuilt next time", e)
        tmp.unlink(missing_ok=True)
    return arrays


def _build(shape: HandShape, voxel: float, blend: float):
    import trimesh
    from skimage.measure import marching_cubes

    model = HandModel(shape)
    rest = model.forward(np.zeros(28))
    caps = model.capsules()
    # Round cones in the root frame at the rest posture.
    seg = []
    for c in caps:
        F = rest.root_frames[c.bone]
        seg.append((F[:3, :3] @ c.p0 + F[:3, 3], F[:3, :3] @ c.p1 + F[:3, 3], c.r0, c.r1, c.bone))
    lo = np.min([np.minimum(a, b) - max(r0, r1) for a, b, r0, r1, _ in seg], axis=0) - 3 * voxel
    hi = np.max([np.maximum(a, b) + max(r0, r1) for a, b, r0, r1, _ in seg], axis=0) + 3 * voxel
    axes = [np.arange(lo[i], hi[i] + voxel, voxel) for i in range(3)]
    grid = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
    field = np.full(len(grid), np.inf)
    for a, b, r0, r1, _ in seg:
        field = smooth_min(field, round_cone_sdf(grid, a, b, r0, r1), blend) if np.isfinite(field).any() \
            else round_cone_sdf(grid, a, b, r0, r1)
    field = field.reshape(len(axes[0]), len(axes[1]), len(axes[2]))
    verts, faces, _, _ = marching_cubes(field, level=0.0, spacing=(voxel, voxel, voxel))
    verts = verts + lo
    tm = trimesh.Trimesh(verts, faces, process=True)
    tm.fix_normals()
    if not tm.is_watertight:
        log.warning("hand mesh is not watertight (%d vertices)", len(tm.vertices))
    verts = np.asarray(tm.vertices)
    faces = np.asarray(tm.faces)
    # Distances from every vertex to every bone's round cones.
    dist = np.full((len(verts), N_BONES), np.inf)
    for a, b, r0, r1, bone in seg:
        dist[:, bone] = np.minimum(dist[:, bone], np.abs(round_cone_sdf(verts, a, b, r0, r1)))
    bone = np.argmin(dist, axis=1)
    inv = np.linalg.inv(rest.root_frames[bone])
    local = np.einsum("vij,vj->vi", inv[:, :3, :3], verts) + inv[:, :3, 3]
    # LBS weights: a soft falloff over the nearest bones, so that skin blends across joints.
    order = np.argsort(dist, axis=1)[:, :MAX_INFLUENCES]
    dk = np.take_along_axis(dist, order, axis=1)
    w = np.exp(-((dk - dk[:, :1]) / (0.35 * blend + 0.003)) ** 2)
    w /= w.sum(axis=1, keepdims=True)
    log.debug("hand mesh: %d vertices, %d faces", len(verts), len(faces))
    return verts, faces, bone, local, order, w


def export_hand(out: str | Path, side: str = "right", gesture: str | None = None) -> dict:
    """The default hand's surface at rest or in a named gesture (``tracker.model.postures``) to
    ``out`` (the extension picks the format: OBJ, GLB, PLY, STL); returns what was written."""
    from tracker.errors import InputError
    from tracker.model.postures import GESTURES

    model = HandModel(side=side)
    mesh = build_hand_mesh(model)
    pose = None
    if gesture:
        if gesture not in GESTURES:
            raise InputError(f"unknown gesture '{gesture}' (known: {', '.join(GESTURES)})")
        th = np.zeros(28)
        th[6:] = GESTURES[gesture]
        pose = model.forward(model.clamp(th))
    path = mesh.export(out, pose)
    tm = mesh.trimesh(pose)
    return {"out": str(path), "vertices": len(tm.vertices), "faces": len(tm.faces),
            "watertight": bool(mesh.trimesh().is_watertight)}
