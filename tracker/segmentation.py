"""Cut the hand out of a depth (+ registered colour) frame: target points for the tracker.

Steps: valid depth → working volume (z range, optional x/y box, metres, camera frame) → skin colour
(YCrCb box, when the frame has colour) → break the mask at depth discontinuities → connected
components; the component nearest to the camera with enough pixels wins → the palm centre is the
point deepest inside the silhouette (largest metric distance to its border) → keep what lies within
``hand_radius`` of it, which drops the forearm beyond the wrist. A frame with no such component
gives status "no_hand", never an exception.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
from scipy import ndimage

from .frames import Frame


@dataclass(frozen=True)
class SegmentationConfig:
    z_min: float = 0.35  # metres
    z_max: float = 1.15
    x_range: tuple | None = None  # (min, max) metres in the camera frame, or None
    y_range: tuple | None = None
    use_color: bool = True  # use skin colour when the frame has colour
    cr_range: tuple = (135, 180)  # YCrCb skin box (Chai & Ngan)
    cb_range: tuple = (80, 135)
    depth_band: float = 0.14  # keep pixels within this depth (metres) behind the hand's near side
    depth_edge: float = 0.008  # metres at 1 m (scaled by z): neighbours further apart are cut
    min_pixels: int = 250
    min_area: float = 0.0025  # m^2: the least visible surface of a hand (a fist seen edge-on)
    max_area: float = 0.06  # m^2: more than a hand with its forearm
    hand_radius: float = 0.16  # metres around the palm centre
    max_hand_pixels: int = 60000


class Segmentation(NamedTuple):
    status: str  # "hand" | "no_hand"
    mask: np.ndarray  # (H, W) bool: the hand's pixels
    points: np.ndarray  # (N, 3) camera-frame metres
    palm_center: np.ndarray | None  # (3,)
    reason: str  # why there is no hand, or ""

    @property
    def pixel_count(self) -> int:
        return int(self.mask.sum())


def skin_mask(color: np.ndarray, cr_range=(135, 180), cb_range=(80, 135)) -> np.ndarray:
    """Skin-coloured pixels of an RGB uint8 image by a YCrCb box."""
    c = color.astype(np.float32)
    y = 0.299 * c[..., 0] + 0.587 * c[..., 1] + 0.114 * c[..., 2]
    cr = 128.0 + 0.713 * (c[..., 0] - y)
    cb = 128.0 + 0.564 * (c[..., 2] - y)
    return (cr >= cr_range[0]) & (cr <= cr_range[1]) & (cb >= cb_range[0]) & (cb <= cb_range[1])


def _no_hand(shape, reason: str) -> Segmentation:
    return Segmentation("no_hand", np.zeros(shape, dtype=bool), np.zeros((0, 3)), None, reason)


class HandSegmenter:
    """Frame → hand target points, with a fixed config (all per-frame work vectorised)."""

    def __init__(self, config: SegmentationConfig | None = None) -> None:
        self.config = config or SegmentationConfig()
        self._rays = None

    def _ray_grid(self, intr):
        if self._rays is None or self._rays[0] != intr:
            rx, ry = intr.ray_grid()
            self._rays = (intr, rx, ry)
        return self._rays[1], self._rays[2]

    def __call__(self, frame: Frame) -> Segmentation:
        cfg = self.config
        d = frame.depth
        H, W = d.shape
        mask = (d >= cfg.z_min) & (d <= cfg.z_max)
        if not mask.any():
            return _no_hand((H, W), "no depth inside the working volume" if frame.valid_pixels else "no valid depth")
        rx, ry = self._ray_grid(frame.intrinsics)
        if cfg.x_range is not None:
            x = rx * d
            mask &= (x >= cfg.x_range[0]) & (x <= cfg.x_range[1])
        if cfg.y_range is not None:
            y = ry * d
            mask &= (y >= cfg.y_range[0]) & (y <= cfg.y_range[1])
        if cfg.use_color and frame.color is not None:
            mask &= skin_mask(frame.color, cfg.cr_range, cfg.cb_range)
        if mask.sum() < cfg.min_pixels:
            return _no_hand((H, W), "too few candidate pixels")
        # Break at depth discontinuities so that a hand in front of the body is its own component.
        dz = np.where(mask, d, np.nan)
        thr = cfg.depth_edge * np.maximum(d, 0.3)
        with np.errstate(invalid="ignore"):
            jump_r = np.abs(dz[:, 1:] - dz[:, :-1]) > thr[:, 1:]
            jump_d = np.abs(dz[1:, :] - dz[:-1, :]) > thr[1:, :]
        edge = np.zeros((H, W), dtype=bool)
        edge[:, 1:] |= jump_r
        edge[:, :-1] |= jump_r
        edge[1:, :] |= jump_d
        edge[:-1, :] |= jump_d
        body = mask & ~edge
        labels, n = ndimage.label(body)
        if n == 0:
            return _no_hand((H, W), "no connected component")
        sizes = np.bincount(labels.ravel(), minlength=n + 1)
        sizes[0] = 0
        big = np.nonzero(sizes >= cfg.min_pixels)[0]
        if len(big) == 0:
            return _no_hand((H, W), f"no component of at least {cfg.min_pixels} pixels")
        # The hand: the nearest component (10th-percentile depth) whose visible surface has the
        # area of a hand; specks and split-off fingers are too small, a body too large. When only
        # too-large components remain (hand touching the body), the nearest of them is cut below.
        lab = labels.ravel()
        dv = d.ravel()
        near, large = {}, {}
        for b in big:
            z10, z50 = np.percentile(dv[lab == b], (10, 50))
            area = sizes[b] * (z50 / frame.intrinsics.fx) ** 2
            if area > cfg.max_area:
                large[int(b)] = float(z10)
            elif area >= cfg.min_area:
                near[int(b)] = float(z10)
        pool = {**near, **large}
        if not pool:
            return _no_hand((H, W), f"no component with the area of a hand ({cfg.min_area * 1e4:.0f} cm^2)")
        best = min(pool, key=pool.get)
        comp = labels == best
        z_near = float(np.percentile(d[comp], 2))
        in_band = mask & (d <= z_near + cfg.depth_band)
        comp &= in_band
        if comp.sum() < cfg.min_pixels:
            return _no_hand((H, W), "hand candidate too small")
        # Palm centre: deep inside the silhouette (metric distance to its border) and near the
        # camera, which tells the palm from a thick forearm further back.
        ys, xs = np.nonzero(comp)
        y0, y1, x0, x1 = ys.min(), ys.max() + 1, xs.min(), xs.max() + 1
        sub = comp[y0:y1, x0:x1]
        dsub = d[y0:y1, x0:x1]
        dist = ndimage.distance_transform_edt(np.pad(sub, 1))[1:-1, 1:-1]
        score = dist * dsub / frame.intrinsics.fx - 0.5 * np.where(sub, dsub - z_near, np.inf)
        k = int(np.argmax(score))
        cy, cx = np.unravel_index(k, sub.shape)
        cy += y0
        cx += x0
        zc = float(d[cy, cx])
        center = np.array([rx[cy, cx] * zc, ry[cy, cx] * zc, zc])
        # The hand: every candidate pixel in the depth band within hand_radius of the palm centre
        # (this also takes back fingers that noisy depth edges split off).
        ys, xs = np.nonzero(in_band)
        dd = d[ys, xs]
        P = np.stack([rx[ys, xs] * dd, ry[ys, xs] * dd, dd], axis=1).astype(np.float64)
        keep = np.sum((P - center) ** 2, axis=1) <= cfg.hand_radius ** 2
        final = np.zeros((H, W), dtype=bool)
        final[ys[keep], xs[keep]] = True
        if keep.sum() < cfg.min_pixels:
            return _no_hand((H, W), "hand candidate too small")
        if keep.sum() > cfg.max_hand_pixels:
            return _no_hand((H, W), "candidate too large to be a hand")
        return Segmentation("hand", final, P[keep], center, "")
