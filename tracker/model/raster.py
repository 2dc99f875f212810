"""Z-buffer triangle rasteriser (numba): depth, per-pixel triangle label and view-angle cosine.

Used by the synthetic Kinect renderer and by the previews that draw the fitted model over real frames. Pixel centres are at integer coordinates, as in
``Intrinsics.project``; depth is interpolated perspective-correctly (1/z is linear in screen space).
"""
from __future__ import annotations

import numpy as np
from numba import njit

from tracker.camera import Intrinsics


@njit(cache=True, nogil=True)
def _raster(V, F, labels, fx, fy, cx, cy, W, H, near, zbuf, lbuf, cbuf):
    nf = F.shape[0]
    for t in range(nf):
        i0, i1, i2 = F[t, 0], F[t, 1], F[t, 2]
        z0, z1, z2 = V[i0, 2], V[i1, 2], V[i2, 2]
        if z0 < near or z1 < near or z2 < near:
            continue
        u0 = fx * V[i0, 0] / z0 + cx
        v0 = fy * V[i0, 1] / z0 + cy
        u1 = fx * V[i1, 0] / z1 + cx
        v1 = fy * V[i1, 1] / z1 + cy
        u2 = fx * V[i2, 0] / z2 + cx
        v2 = fy * V[i2, 1] / z2 + cy
        area = (u1 - u0) * (v2 - v0) - (u2 - u0) * (v1 - v0)
        if abs(area) < 1e-12:
            continue
        # Face normal and its cosine with the view ray through the centroid (for grazing-angle dropout).
        ax, ay, az = V[i1, 0] - V[i0, 0], V[i1, 1] - V[i0, 1], V[i1, 2] - V[i0, 2]
        bx, by, bz = V[i2, 0] - V[i0, 0], V[i2, 1] - V[i0, 1], V[i2, 2] - V[i0, 2]
        nx, ny, nz = ay * bz - az * by, az * bx - ax * bz, ax * by - ay * bx
        nn = np.sqrt(nx * nx + ny * ny + nz * nz)
        mx = (V[i0, 0] + V[i1, 0] + V[i2, 0]) / 3.0
        my = (V[i0, 1] + V[i1, 1] + V[i2, 1]) / 3.0
        mz = (z0 + z1 + z2) / 3.0
        mn = np.sqrt(mx * mx + my * my + mz * mz)
        cosv = abs(nx * mx + ny * my + nz * mz) / (nn * mn + 1e-30)
        umin = max(int(np.ceil(min(u0, u1, u2))), 0)
        umax = min(int(np.floor(max(u0, u1, u2))), W - 1)
        vmin = max(int(np.ceil(min(v0, v1, v2))), 0)
        vmax = min(int(np.floor(max(v0, v1, v2))), H - 1)
        inv_area = 1.0 / area
        iz0, iz1, iz2 = 1.0 / z0, 1.0 / z1, 1.0 / z2
        for v in range(vmin, vmax + 1):
            for u in range(umin, umax + 1):
                w0 = ((u1 - u) * (v2 - v) - (u2 - u) * (v1 - v)) * inv_area
                w1 = ((u2 - u) * (v0 - v) - (u0 - u) * (v2 - v)) * inv_area
                w2 = 1.0 - w0 - w1
                if w0 < 0.0 or w1 < 0.0 or w2 < 0.0:
                    continue
                z = 1.0 / (w0 * iz0 + w1 * iz1 + w2 * iz2)
                if z < zbuf[v, u]:
                    zbuf[v, u] = z
                    lbuf[v, u] = labels[t]
                    cbuf[v, u] = cosv


def rasterize(vertices: np.ndarray, faces: np.ndarray, labels: np.ndarray, intr: Intrinsics,
              near: float = 0.05, base: tuple | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Render camera-frame triangles: depth (H, W) metres (inf: empty), label (H, W) int16 (-1: empty),
    and |cos| of the angle between the surface normal and the view ray (H, W).

    ``base``: buffers (depth, label, cos) of an earlier render to draw over (copied, not changed),
    e.g. a static background rendered once."""
    H, W = intr.height, intr.width
    if base is not None:
        zbuf, lbuf, cbuf = (b.copy() for b in base)
    else:
        zbuf = np.full((H, W), np.inf)
        lbuf = np.full((H, W), -1, dtype=np.int16)
        cbuf = np.zeros((H, W))
    _raster(np.ascontiguousarray(vertices, dtype=np.float64), np.ascontiguousarray(faces, dtype=np.int64),
            np.ascontiguousarray(labels, dtype=np.int16), float(intr.fx), float(intr.fy), float(intr.cx),
            float(intr.cy), W, H, near, zbuf, lbuf, cbuf)
    return zbuf, lbuf, cbuf
