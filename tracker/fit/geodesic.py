"""Geodesic distances over a depth mask, and the ends they reach: where a hand joins the body.

A hand raised beside the head, or held a few centimetres in front of the body, is one connected
surface with the arm, the shoulder and the torso in the depth image: the arm slopes back to the
shoulder with no depth edge. Nearest-first then picks whatever of that surface lies nearest, and
a palm-sized interior near it (the head, the chest). Along the surface, though, the hand lies at
the end of the arm: measured from the middle of the torso, its fingertips are among the points
farthest away, as are the top of the head and the other hand. ``SurfaceEnds`` finds those ends;
the segmentation tries a hand at each (``SegmentationConfig.surface_ends``).

Distances are in metres along the surface (8-neighbour steps between the pixels' 3-D points, on
a grid thinned by ``step``), in the camera frame.
"""
from __future__ import annotations

import heapq  # numba compiles heapq on a list of tuples

import numpy as np
from numba import njit
from scipy import ndimage


@njit(cache=True, nogil=True)
def _geodesic(P, valid, src, max_jump, out):
    """Dijkstra over the valid pixels of the (h, w) grid of 3-D points P (h, w, 3) from pixel
    ``src`` (flat index): ``out`` (h, w) gets the shortest path's length in metres (inf where not
    reached). A step whose depth changes by more than ``max_jump`` times the depth is a cut."""
    h, w = valid.shape
    for i in range(h):
        for j in range(w):
            out[i, j] = np.inf
    si, sj = src // w, src % w
    out[si, sj] = 0.0
    heap = [(0.0, src)]
    while len(heap) > 0:
        dist, k = heapq.heappop(heap)
        i, j = k // w, k % w
        if dist > out[i, j]:
            continue
        for di in range(-1, 2):
            for dj in range(-1, 2):
                if di == 0 and dj == 0:
                    continue
                a, b = i + di, j + dj
                if a < 0 or a >= h or b < 0 or b >= w or not valid[a, b]:
                    continue
                dz = P[a, b, 2] - P[i, j, 2]
                if abs(dz) > max_jump * P[i, j, 2]:
                    continue
                dx = P[a, b, 0] - P[i, j, 0]
                dy = P[a, b, 1] - P[i, j, 1]
                nd = dist + np.sqrt(dx * dx + dy * dy + dz * dz)
                if nd < out[a, b]:
                    out[a, b] = nd
                    heapq.heappush(heap, (nd, a * w + b))


class SurfaceEnds:
    """The ends of a connected surface (a component of the depth image), found as accumulative
    geodesic extrema (Plagemann et al., "Real-time identification and localization of body parts
    from depth images", ICRA 2010): the pixel farthest along the surface from its core (the pixel
    deepest inside it, the middle of a torso) is the first end; each next end is the pixel
    farthest from the core and every end before (the distances from a new end are folded in by
    one more Dijkstra pass), so a limb gives one end, not a row of them along it.

    ``ends``: (row, col) pixels, farthest first. ``distance(k)``: each pixel's distance along the
    surface from end k; those within a hand's reach are a hand's own pixels, not the head or the
    chest it is held in front of (a depth edge lies between them, which the surface does not cross)."""

    def __init__(self, comp: np.ndarray, d: np.ndarray, rx: np.ndarray, ry: np.ndarray, max_jump: float,
                 count: int = 4, min_distance: float = 0.2, step: int = 3) -> None:
        ys, xs = np.nonzero(comp)
        y0, y1, x0, x1 = ys.min(), ys.max() + 1, xs.min(), xs.max() + 1
        c = np.ascontiguousarray(comp[y0:y1:step, x0:x1:step])
        dd = d[y0:y1:step, x0:x1:step].astype(np.float64)
        P = np.ascontiguousarray(np.stack([rx[y0:y1:step, x0:x1:step] * dd, ry[y0:y1:step, x0:x1:step] * dd, dd], axis=2))
        inside = ndimage.distance_transform_edt(np.pad(c, 1))[1:-1, 1:-1]
        # A thinned step spans ``step`` pixels, but a depth edge is a jump between neighbours: the
        # per-pixel threshold, not a multiple of it, keeps a hand held 5 cm in front of the head apart.
        jump = float(max_jump)
        acc = np.empty(c.shape)
        _geodesic(P, c, int(np.argmax(inside)), jump, acc)
        self.ends, self._from_end = [], []
        for _ in range(count):
            a = np.where(np.isfinite(acc), acc, -1.0)
            k = int(np.argmax(a))
            if a.flat[k] < min_distance:
                break
            i, j = divmod(k, c.shape[1])
            self.ends.append(np.array([y0 + i * step, x0 + j * step]))
            g = np.empty(c.shape)
            _geodesic(P, c, k, jump, g)
            self._from_end.append(g)
            np.minimum(acc, g, out=acc)
        # Each pixel takes the distance of the nearest sample that lies on the component (its own
        # block's corner may lie just off it, at the outline or in a thin finger), so no pixel of the
        # component is lost; one whose nearest sample the surface does not reach stays unreached.
        gy = np.clip(np.rint((ys - y0) / step).astype(np.int64), 0, c.shape[0] - 1)
        gx = np.clip(np.rint((xs - x0) / step).astype(np.int64), 0, c.shape[1] - 1)
        _, (ny, nx) = ndimage.distance_transform_edt(~c, return_indices=True)
        self._shape, self._cells = comp.shape, (ys, xs, ny[gy, gx], nx[gy, gx])

    def distance(self, k: int) -> np.ndarray:
        """Each pixel's distance (metres, along the surface) from end k, full size (inf outside
        the component and where the thinned grid does not reach)."""
        ys, xs, gy, gx = self._cells
        full = np.full(self._shape, np.inf)
        full[ys, xs] = self._from_end[k][gy, gx]
        return full
