"""Synthetic Kinect v1 renderer: a posed hand with its forearm in front of a body, a head and a wall.

Renders a 640x480 depth image (metres, 0 = no data, with the Kinect v1 sensor model applied) and a
colour image registered to it (skin tone on hand, arm and face; shirt and wall colours elsewhere),
from a hand parameter vector θ. The rendered hand's shape is the ``HandModel`` given here, which
benchmarks set different from the tracker's.
"""
from __future__ import annotations

import os
from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np
from numba import njit

from tracker.camera import KINECT_V1, Intrinsics
from tracker.model.hand_mesh import HandMesh, build_hand_mesh
from tracker.model.hand_model import HandModel
from tracker.sim.kinect_noise import KinectNoiseModel, gaussian_texture, pixel_light, to_byte
from tracker.model.raster import rasterize
from tracker.model.rotations import rot_y

LABEL_NONE, LABEL_HAND, LABEL_ARM, LABEL_BODY, LABEL_HEAD, LABEL_WALL = -1, 1, 2, 3, 4, 5
PART_BASE = 100  # hand triangles are labelled PART_BASE + bone inside the renderer
LABEL_NAMES = {LABEL_HAND: "hand", LABEL_ARM: "arm", LABEL_BODY: "body", LABEL_HEAD: "head", LABEL_WALL: "wall"}


@dataclass(frozen=True)
class SceneConfig:
    """The static scene in the camera frame (metres) and its colours (RGB 0-255)."""

    wall_z: float = 1.9
    body_center: tuple = (0.02, 0.42, 1.30)
    body_radii: tuple = (0.24, 0.34, 0.13)
    head_center: tuple = (0.0, -0.12, 1.35)
    head_radius: float = 0.10
    forearm_length: float = 0.27  # wrist to elbow
    forearm_radii: tuple = (0.024, 0.036)  # at the wrist, at the elbow
    forearm_tilt_deg: float = 0.0  # forearm bent at the wrist stub, about the hand's y axis (degrees)
    skin_rgb: tuple = (206, 150, 118)
    shirt_rgb: tuple = (38, 66, 128)
    wall_rgb: tuple = (178, 186, 174)
    color_noise: float = 5.0
    colors: dict = field(default_factory=dict)


class RenderResult(NamedTuple):
    depth: np.ndarray  # (H, W) float32 metres after the sensor model, 0 = no data
    color: np.ndarray  # (H, W, 3) uint8, registered to depth
    label: np.ndarray  # (H, W) int16 scene label of each pixel (before dropouts)
    true_depth: np.ndarray  # (H, W) float32 metres, noise-free, inf = nothing
    raw: np.ndarray  # (H, W) uint16 Kinect 11-bit disparity (2047 = no data)
    part: np.ndarray | None = None  # (H, W) int16 hand bone of each hand pixel (-1 elsewhere)


def _icosphere(subdivisions: int) -> tuple[np.ndarray, np.ndarray]:
    """trimesh's unit icosphere, kept in the file cache: importing trimesh costs the camera
    process 0.6 s before its first frame, loading two arrays a millisecond."""
    from importlib import metadata

    from tracker.paths import cache_dir

    path = cache_dir() / "icosphere" / f"{subdivisions}-trimesh{metadata.version('trimesh')}.npz"
    try:
        with np.load(path) as z:
            return z["vertices"], z["faces"]
    except Exception:  # noqa: BLE001 - not built yet, or unreadable (a truncated file): build it
        pass
    import trimesh

    sphere = trimesh.creation.icosphere(subdivisions=subdivisions)
    v, f = np.asarray(sphere.vertices), np.asarray(sphere.faces)
    tmp = path.with_suffix(f".{os.getpid()}.tmp.npz")
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        np.savez(tmp, vertices=v, faces=f)
        os.replace(tmp, path)
    except OSError:
        tmp.unlink(missing_ok=True)  # built again next time
    return v, f


def _ellipsoid(center, radii, subdivisions=3):
    v, f = _icosphere(subdivisions)
    return v * np.asarray(radii) + np.asarray(center), f


def truncated_cone(length: float, r0: float, r1: float, segments: int = 24, rings: int = 6):
    """Closed truncated cone along -x from the origin (radius r0) to x = -length (radius r1)."""
    ang = np.linspace(0, 2 * np.pi, segments, endpoint=False)
    xs = np.linspace(0.0, -length, rings)
    rs = np.linspace(r0, r1, rings)
    verts = [np.stack([np.full(segments, x), r * np.cos(ang), r * np.sin(ang)], 1) for x, r in zip(xs, rs)]
    V = np.concatenate(verts + [np.array([[0.0, 0, 0], [-length, 0, 0]])])
    F = []
    for k in range(rings - 1):
        for j in range(segments):
            a, b = k * segments + j, k * segments + (j + 1) % segments
            c, d = a + segments, b + segments
            F += [(a, c, b), (b, c, d)]
    c0, c1 = len(V) - 2, len(V) - 1
    last = (rings - 1) * segments
    for j in range(segments):
        F.append((c0, (j + 1) % segments, j))
        F.append((c1, last + j, last + (j + 1) % segments))
    return V, np.asarray(F)


class SyntheticKinect:
    """Renders frames of a hand (``model``'s shape) with the Kinect v1 sensor model."""

    def __init__(self, model: HandModel | None = None, intr: Intrinsics = KINECT_V1,
                 noise: KinectNoiseModel | None = None, scene: SceneConfig | None = None) -> None:
        self.model = model or HandModel()
        self.intr = intr
        self.noise = noise or KinectNoiseModel()
        self.scene = scene or SceneConfig()
        self.mesh: HandMesh = build_hand_mesh(self.model)
        sc = self.scene
        wz = sc.wall_z
        wall_v = np.array([[-3.0, -3.0, wz], [3.0, -3.0, wz], [3.0, 3.0, wz], [-3.0, 3.0, wz]])
        wall_f = np.array([[0, 1, 2], [0, 2, 3]])
        body_v, body_f = _ellipsoid(sc.body_center, sc.body_radii)
        head_v, head_f = _ellipsoid(sc.head_center, (sc.head_radius,) * 3)
        parts = [(wall_v, wall_f, LABEL_WALL), (body_v, body_f, LABEL_BODY), (head_v, head_f, LABEL_HEAD)]
        self._static_v, self._static_f, self._static_l = self._concat(parts)
        self._arm_v, self._arm_f = truncated_cone(sc.forearm_length, *sc.forearm_radii)
        self._arm_v[:, 0] -= 0.03  # start inside the hand mesh's forearm stub
        # The elbow lies further from the camera than the wrist (a reach towards the camera).
        self._arm_v = self._arm_v @ rot_y(np.radians(sc.forearm_tilt_deg)).T
        # The moving part's faces and labels do not change: hand faces carry PART_BASE + their
        # bone (so a render also tells which bone each pixel shows), the forearm LABEL_ARM.
        hf = self.mesh.faces_oriented
        arm_f = self._arm_f[:, ::-1] if self.model.side == "left" else self._arm_f
        _, self._dyn_faces, self._dyn_labels = self._concat(
            [(self.mesh.vertices_rest, hf, PART_BASE + self.mesh.bone[hf[:, 0]]), (self._arm_v, arm_f, LABEL_ARM)])
        self._colors = {LABEL_HAND: sc.skin_rgb, LABEL_ARM: sc.skin_rgb, LABEL_HEAD: sc.skin_rgb,
                        LABEL_BODY: sc.shirt_rgb, LABEL_WALL: sc.wall_rgb, **sc.colors}

    @staticmethod
    def _concat(parts):
        vs, fs, ls, off = [], [], [], 0
        for v, f, lab in parts:
            vs.append(v)
            fs.append(f + off)
            ls.append(np.full(len(f), lab, dtype=np.int16) if np.isscalar(lab) else np.asarray(lab, dtype=np.int16))
            off += len(v)
        return np.concatenate(vs), np.concatenate(fs), np.concatenate(ls)

    def _static_buffers(self):
        # The background (wall, body, head) does not move: rendered once from the camera and
        # from the projector, and each frame's hand and arm are drawn over copies.
        if getattr(self, "_static", None) is None:
            cam = rasterize(self._static_v, self._static_f, self._static_l, self.intr)
            proj = rasterize(self._static_v - np.array([self.noise.baseline, 0.0, 0.0]), self._static_f,
                             self._static_l, self.intr)
            self._static = (cam, proj)
        return self._static

    def dynamic_mesh(self, theta: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The hand and forearm triangles at θ in the camera frame, with per-triangle labels."""
        pose = self.model.forward(theta)
        V = np.concatenate([self.mesh.skinned(pose), self._arm_v @ pose.M.T + pose.t])
        return V, self._dyn_faces, self._dyn_labels

    def scene_mesh(self, theta: np.ndarray | None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """All triangles of the scene in the camera frame, with per-triangle scene labels (to render
        it from another viewpoint, e.g. a colour camera)."""
        parts = [(self._static_v, self._static_f, self._static_l)]
        if theta is not None:
            V, F, L = self.dynamic_mesh(theta)
            parts.append((V, F, np.where(L >= PART_BASE, LABEL_HAND, L).astype(np.int16)))
        return self._concat(parts)

    def render(self, theta: np.ndarray | None, rng: np.random.Generator, occlude: tuple = (),
               merge: tuple = ()) -> RenderResult:
        """Render one frame; ``theta=None`` renders the scene without the hand.

        Incomplete data (paper Fig. 8): ``occlude`` lists hand bones whose pixels return no depth
        (a finger hidden, e.g. behind an object); ``merge`` lists bones whose pixels are grown
        into each other's gaps, so that those fingers form one segment of the point cloud."""
        cam_bg, proj_bg = self._static_buffers()
        part = None
        if theta is None:
            z, label, cosv = (b.copy() for b in cam_bg)
            zp = proj_bg[0]
        else:
            V, F, L = self.dynamic_mesh(theta)
            z, label, cosv = rasterize(V, F, L, self.intr, base=cam_bg)
            part = np.where(label >= PART_BASE, label - PART_BASE, -1).astype(np.int16)
            label = np.where(label >= PART_BASE, LABEL_HAND, label).astype(np.int16)
            zp = None
            if self.noise.enabled:
                zp, _, _ = rasterize(V - np.array([self.noise.baseline, 0.0, 0.0]), F, L, self.intr, base=proj_bg)
        shadow = self.noise.projector_shadow(z, zp if zp is not None else proj_bg[0], self.intr) \
            if self.noise.enabled else None
        valid = self.noise.valid_mask(z, cosv, shadow)
        if occlude and part is not None:
            valid &= ~np.isin(part, occlude)
        raw = self.noise.measure_raw(z, valid, rng)
        depth = self.noise.raw_to_depth(raw).astype(np.float32)
        color = self._shade(label, cosv, rng)
        if merge and part is not None:
            depth = _merge_parts(depth, part, merge)
        return RenderResult(depth, color, label, z.astype(np.float32), raw, part)

    def _shade(self, label: np.ndarray, cosv: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        palette = np.zeros((8, 3), dtype=np.float64)
        for lab, rgb in self._colors.items():
            palette[lab] = rgb
        out = np.empty(label.shape + (3,), dtype=np.uint8)
        tex = gaussian_texture()
        oy, ox = (int(rng.integers(0, n)) for n in tex.shape)
        _shade_kernel(label, cosv, palette, float(self.scene.color_noise), tex, oy, ox, out)
        return out


@njit(cache=True, nogil=True)
def _shade_kernel(label, cosv, palette, noise, tex, oy, ox, out):
    # Lambert-like shading from a light at the camera, plus per-pixel sensor noise (one value per
    # pixel, on all three channels: luminance noise).
    H, W = label.shape
    TH, TW = tex.shape
    for v in range(H):
        trow = tex[(v + oy) % TH]
        for u in range(W):
            light = pixel_light(label, cosv, out, v, u, 0.6, 0.4)
            if light < 0.0:
                continue
            lab = label[v, u]
            n = noise * trow[(u + ox) % TW]
            for k in range(3):
                out[v, u, k] = to_byte(palette[lab, k] * light + n)


def _merge_parts(depth: np.ndarray, part: np.ndarray, bones: tuple, grow: int = 4) -> np.ndarray:
    """Fill the gaps between the pixels of the given bones with their nearest depth, as a sensor
    does that cannot separate two fingers pressed together."""
    from scipy import ndimage

    sel = np.isin(part, bones) & (depth > 0)
    if not sel.any():
        return depth
    grown = ndimage.binary_closing(sel, structure=np.ones((3, 3)), iterations=grow) & ~sel
    _, idx = ndimage.distance_transform_edt(~sel, return_indices=True)
    out = depth.copy()
    out[grown] = depth[idx[0][grown], idx[1][grown]]
    return out
