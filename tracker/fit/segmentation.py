"""Cut the hand out of a depth (+ registered colour) frame: target points for the tracker.

Steps: valid depth → working volume (z range, optional x/y box, metres, camera frame) → skin colour
(YCrCb box, when the frame has colour) → break the mask at depth discontinuities → connected
components; the component nearest to the camera with enough pixels wins → the palm centre is the
point deepest inside the silhouette (largest metric distance to its border) → keep what lies within
``hand_radius`` of it, which drops the forearm beyond the wrist. A frame with no such component
gives status "no_hand", never an exception.
"""
from __future__ import annotations

import numbers
from dataclasses import dataclass, replace
from typing import NamedTuple

import numpy as np
from numba import njit
from scipy import ndimage

from tracker.errors import InputError, is_count, is_length
from tracker.fit.geodesic import SurfaceEnds
from tracker.frame import Frame


@dataclass(frozen=True)
class SegmentationConfig:
    z_min: float = 0.35  # metres
    z_max: float = 1.15
    # When nothing inside z_max is a hand, a search from a lost hand (``far=True``) looks again out
    # to this depth (metres; 0: off): a hand held at 1.15-1.2 m (the held-out scenes: 5-6% of the
    # frames with a hand) was cut by z_max, while a volume reaching this far on every frame takes
    # in the person's body behind the hand (held-out dev scenes, 40 sequences, an earlier round's
    # build, the volume to 1.3 m: 25.1 -> 41.1 mm).
    # Not beyond z_max: nothing more to look at (off).
    z_max_far: float = 1.3
    x_range: tuple | None = None  # (min, max) metres in the camera frame, or None
    y_range: tuple | None = None
    # Depth decides: a fixed skin-colour box passes faces and misses pale, dark, brightly lit or gloved
    # hands (held-out scenes, dev split: mean keypoint error 179 mm when it chose the candidate,
    # 33 mm without it; the synthetic benchmark the same either way). True: the chosen hand is
    # trimmed to its skin-coloured pixels when at least skin_trim_fraction of it is skin, and the
    # crop around a tracked hand keeps skin-coloured pixels only (for skin-coloured hands in good light).
    use_color: bool = False
    skin_trim_fraction: float = 0.6
    cr_range: tuple = (135, 180)  # YCrCb skin box (Chai & Ngan)
    cb_range: tuple = (80, 135)
    depth_band: float = 0.14  # keep pixels within this depth (metres) behind the hand's near side
    depth_edge: float = 0.025  # metres at 1 m (scaled by z): neighbours further apart are cut
    depth_edge_fine: float = 0.008  # the second try, for sensors that smooth depth edges
    # Pieces smaller than a hand (``min_area``), each of at least 50 px, that meet (within 3 px),
    # the median depths of their facing sides less than this far apart (metres), are one component
    # (``join_pieces``; in chains): a hand whose fingers point
    # at the camera is cut at its own depth edges (a finger's side in front of the palm, 4-8 cm)
    # into pieces none of which has a hand's area, and a piece of the forearm or the body behind
    # was taken instead. Held-out dev split, 40 sequences a suite, every third frame: the hand found
    # (the region covers half its pixels) scenes 89.1 -> 93.6% (the forearm taken 10.7 -> 6.2%),
    # gestures 95.2 -> 95.9%, motion 97.2 -> 98.8%; the scenes' frames without a hand given one
    # 13 -> 16 of 264 (pieces of a table seen at a grazing angle). The test split (24 sequences a
    # suite, not tuned on): found scenes 89.3 -> 90.6%, gestures 92.7 -> 95.6%, motion 91.7 -> 98.9%,
    # but motion's palm centres more than 80 mm off 8.8 -> 12.1%; frames without a hand given one
    # 19 -> 21 of 267 (tracking: docs/architecture.md). 0: off.
    join_gap: float = 0.10
    min_pixels: int = 250
    min_area: float = 0.0035  # m^2: the least visible surface of a hand (a fist seen edge-on)
    max_area: float = 0.06  # m^2: more than a hand with its forearm
    hand_radius: float = 0.16  # metres around the palm centre
    # metres back from the hand's end along the arm (when the forearm is seen) that still count as
    # the hand: a long hand (21 cm at 1.15 times the adult size) and the model's 7 cm forearm stub
    # (shorter cuts took the stub's data away: the synthetic benchmark 3.5 -> 3.9 mm at 22 cm)
    hand_reach: float = 0.30
    palm_search_radius: float = 0.13  # metres from the hand's nearest point to its palm centre, at most
    max_hand_pixels: int = 60000
    max_candidates: int = 4  # hand-sized components tried, nearest first
    # A hand's outline has fingers or knuckles: its area fills at most this fraction of its convex
    # hull (``solidity``; measured on segmented hands: 0.56-0.84 on the synthetic benchmark and the
    # held-out dev split, fists up to 0.90; the rounded end of a forearm 0.91-0.97, a head or a patch
    # of the body up to 0.96). 1.0: off.
    max_solidity: float = 0.93
    # ... and a palm-sized interior with no fingers around it is a head or a patch of the body: a
    # candidate whose largest inscribed circle has a radius above ``wide_radius`` (metres) fills at
    # most ``wide_max_solidity`` of its hull (held-out dev split: hands that wide 0.60-0.87, heads
    # and bodies 0.90-0.98; hands' inscribed radius 14-51 mm, heads and bodies 52-77 mm).
    # A component longer than a hand's reach (a hand with its forearm) is cut at either end; the far
    # end wins when its solidity is lower by this much (the held-out dev split: hands 0.56-0.84,
    # forearm ends that the near-end rule took 0.86-0.92)
    end_solidity_margin: float = 0.08
    # ... but only from less than this far (metres) behind the near end (their nearest depths): a
    # hand raised behind a forearm that points at the camera lies at most 13 cm behind the
    # forearm's end in the held-out dev suites, while a far end 14 cm or more behind a near end that
    # is a hand's outline was the arm's elbow end against the body (held-out dev split, every third
    # frame, where the far end won by its solidity: at 14 cm or more behind, the near end's centre
    # lay within 6 cm of the hand's in 30 of 37 such frames of the scenes 0-79 and the far end's in
    # none, in 1 frame of the gestures both, in motion no such frame; nearer, the far end's in 91
    # of 156 frames, the near end's in 11). The test split, 24 sequences a suite, not tuned on: the
    # tracking figures moved within the compiler's noise (README). 0: off (the solidity alone).
    end_max_behind: float = 0.14
    # The hand at an end of the component's principal axis (off by default: 0). A component
    # longer than ``axis_length`` (metres) along that axis is a hand with its forearm: its hand is
    # the end whose end region (the last ``axis_end_length`` along the axis) is less convex by
    # ``axis_end_margin`` (a forearm ends in a rounded cap or a cut), else the nearer end; one
    # longer than ``axis_cut_length`` with exactly one end region cut by the image's edge has its
    # hand at the other end. The palm centre is then the point deepest inside that end region.
    # Held-out dev split, 40 sequences a suite, every third frame, 0.28 / 0.12 / 0.12 / 0.20: palm
    # centres more than 80 mm off 24.9 -> 7.1% (gestures), 12.8 -> 2.8% (motion), 19.0 -> 17.2%
    # (scenes), the hand found in 95.0 -> 98.4%, 97.2 -> 96.6%, 85.8 -> 85.2% of the frames; the
    # test split (not tuned on; the benchmark's sequences, every second frame): 22.4 -> 0.0%,
    # 1.6 -> 1.6%, 18.4 -> 6.1%, found 99.0 -> 99.5%, 91.1 -> 91.1%, 90.4 -> 90.4%. Not on
    # by default: the fits do not follow (the tracked frames more than 25 mm off, of the frames
    # with the hand, 5.3 -> 10.6% gestures, 5.7 -> 6.2% motion, and fewer within 25 mm), nor do
    # they from the true palm centre (docs/architecture.md, "Where the wrong initialisations come from").
    axis_length: float = 0.0
    axis_end_length: float = 0.12
    axis_end_margin: float = 0.12
    axis_cut_length: float = 0.20
    # With ``axis_length`` off, a component longer than this (metres; 0: never), or longer than
    # ``axis_cut_length`` with exactly one end cut by the image's edge, still gets the palm centre
    # by the arm-axis rule above, as a second opinion (``Segmentation.axis_center``):
    # the tracker does not track on from a fresh fit whose palm lies far from it
    # (``TrackerConfig.init_axis_offset``), a fit on the forearm's far end (the elbow) where the
    # default centre lay there too. The palm centre itself stays the default rule's.
    check_axis_length: float = 0.28
    # A surface larger than a hand (a hand joined to the body by its arm, raised beside the head or
    # held in front of the chest) is also tried at its ends along the surface (``tracker.fit.geodesic``:
    # the points farthest from the middle of the torso: fingertips, the top of the head, the other
    # hand), at most this many; the nearest candidate that is a hand's outline wins (0: the near
    # end only)
    surface_ends: int = 4
    wide_radius: float = 0.040
    wide_max_solidity: float = 0.88
    # A surface that crosses the working volume's far limit (a head, an arm or the body standing
    # just beyond z_max) leaves a hand-sized slice inside it, whose outline runs on smoothly into
    # depth just beyond z_max; a hand's outline meets the background or its own forearm. Above
    # this share of its outline, a candidate is such a slice. 1.0: off.
    max_beyond: float = 0.4
    # A candidate whose outline runs on smoothly into the surface beyond it (``runs_on``) over more
    # than this share, at two or more separate stretches, is a piece of a longer structure (an
    # arm between its shoulder and its hand): it is taken only when no other candidate tried (up
    # to ``max_candidates`` components, the nearest large surface's best end) is a hand's outline,
    # and then marked (``Segmentation.piece``): the tracker does not track on from its fresh fit.
    # Held-out dev split, every third frame, before ``piece_ends``: it marked 5-7% of the right
    # scene segmentations and 35-43% of the wrong ones, 2 of 1188 right ones in gestures and motion
    # (no held-out figure of this measurement); the test split's fits held back as pieces (24
    # sequences a suite, not tuned on), then: scenes 33, 20 of them more than 25 mm off; motion 5,
    # none; gestures none (docs/architecture.md). 1.0: off.
    piece_runs_on: float = 0.3
    # ... and whose run-on outline lies mostly at its two ends: its two largest stretches hold at
    # least this share of the pixels in its stretches (``RunsOn.ends_share``). A hand lying
    # against a surface (the fingers on the body, a hand beside the head) runs on in many short
    # stretches around its fingers; a piece of an arm runs on where it was cut. Held-out dev
    # scenes, every third frame, the candidates the share alone called pieces: median 0.64-1.0 a
    # set within 6 cm of the hand, 0.88-1.0 elsewhere; at 0.6 it frees 33 of the 132 hand
    # candidates and 1 of the 196 others (the two overlap; no held-out figure of this
    # measurement; the test split's tracking with it: docs/architecture.md). 0: every candidate
    # over ``piece_runs_on`` at two stretches is a piece.
    piece_ends: float = 0.6

    @property
    def axis_rule_used(self) -> bool:
        """Whether the arm-axis rule runs at all: as the palm centre (``axis_length``) or as the
        second opinion (``check_axis_length``)."""
        return self.axis_length > 0 or self.check_axis_length > 0

    def __post_init__(self) -> None:
        for name, want in (("z_min", "a depth in metres"), ("z_max", "a depth in metres"),
                           ("z_max_far", "0 (off) or a depth in metres")):
            if not is_length(getattr(self, name)):
                raise InputError(f"SegmentationConfig.{name} must be {want}, got {getattr(self, name)!r}")
        if not self.z_min < self.z_max:
            raise InputError(f"SegmentationConfig.z_min ({self.z_min!r}) must be less than z_max ({self.z_max!r})")
        if not is_count(self.surface_ends) or self.surface_ends < 0:
            raise InputError(f"SegmentationConfig.surface_ends must be a count >= 0 (0: off), got {self.surface_ends!r}")
        for name in ("axis_length", "axis_end_length", "axis_cut_length", "check_axis_length"):
            if not is_length(getattr(self, name)):
                raise InputError(f"SegmentationConfig.{name} must be a length in metres, got {getattr(self, name)!r}")
        if not (isinstance(self.axis_end_margin, numbers.Real) and np.isfinite(self.axis_end_margin)):
            raise InputError(f"SegmentationConfig.axis_end_margin must be a finite number, got {self.axis_end_margin!r}")
        if self.axis_rule_used and not self.axis_end_length > 0:
            raise InputError("SegmentationConfig.axis_end_length must be > 0 with axis_length or check_axis_length on, "
                             f"got {self.axis_end_length!r}")
        if not is_length(self.end_max_behind):
            raise InputError(f"SegmentationConfig.end_max_behind must be 0 (off) or a length in metres, "
                             f"got {self.end_max_behind!r}")
        if not is_length(self.join_gap):
            raise InputError(f"SegmentationConfig.join_gap must be 0 (off) or a length in metres, got {self.join_gap!r}")
        if not 0.0 <= self.max_beyond <= 1.0:
            raise InputError(f"SegmentationConfig.max_beyond must be in [0, 1], got {self.max_beyond!r}")
        for name, off in (("piece_runs_on", 1), ("piece_ends", 0)):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, numbers.Real) or not 0.0 <= v <= 1.0:
                raise InputError(f"SegmentationConfig.{name} must be a share in [0, 1] ({off}: off), got {v!r}")


class Segmentation(NamedTuple):
    status: str  # "hand" | "no_hand"
    mask: np.ndarray  # (H, W) bool: the hand's pixels
    points: np.ndarray  # (N, 3) camera-frame metres
    palm_center: np.ndarray | None  # (3,); with "no_hand": the rejected candidate's, if any
    reason: str  # why there is no hand, or ""
    arm_direction: np.ndarray | None = None  # (3,) unit vector from the forearm towards the palm, if seen
    far: bool = False  # found (or rejected) by the farther look, beyond z_max (``HandSegmenter(frame, far=True)``)
    # (3,) camera frame, metres: the palm centre by the arm-axis rule (``SegmentationConfig.
    # check_axis_length``) where the end region that rule picks does not hold ``palm_center``
    # (mostly the arm's other end); else ``palm_center`` (with "hand"); None with "no_hand"
    axis_center: np.ndarray | None = None
    # with "hand": the hand is a piece of a longer structure, taken because no other candidate was a
    # hand's outline (``SegmentationConfig.piece_runs_on``)
    piece: bool = False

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


@njit(cache=True)
def _window_candidates(depth, color, v0, v1, u0, u1, z_lo, z_hi, use_color, cr_lo, cr_hi, cb_lo, cb_hi,
                       mask, vs, us):
    """The candidate pixels of an image window (rows v0:v1, columns u0:u1): depth within
    [z_lo, z_hi] and, with ``use_color``, skin-coloured by the same float32 YCrCb box as
    ``skin_mask``. Fills the window's ``mask`` and, in row-major order, the window coordinates
    ``vs``, ``us``; returns how many. One pass instead of a comparison, a nonzero and a colour
    conversion over separate arrays."""
    n = 0
    for v in range(v0, v1):
        for u in range(u0, u1):
            d = depth[v, u]
            if not (d >= z_lo and d <= z_hi):
                continue
            if use_color:
                r, g, b = np.float32(color[v, u, 0]), np.float32(color[v, u, 1]), np.float32(color[v, u, 2])
                y = np.float32(0.299) * r + np.float32(0.587) * g + np.float32(0.114) * b
                cr = np.float32(128.0) + np.float32(0.713) * (r - y)
                cb = np.float32(128.0) + np.float32(0.564) * (b - y)
                if not (cr >= cr_lo and cr <= cr_hi and cb >= cb_lo and cb <= cb_hi):
                    continue
            mask[v - v0, u - u0] = True
            vs[n] = v - v0
            us[n] = u - u0
            n += 1
    return n


def window_candidates(frame: Frame, v0: int, v1: int, u0: int, u1: int, z_lo: float, z_hi: float,
                      config: "SegmentationConfig") -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Candidate hand pixels of a window of ``frame`` (depth in [z_lo, z_hi] metres, skin colour
    when the frame has colour and the config uses it): the window's mask (v1-v0, u1-u0) and the
    window coordinates (vs, us) of its pixels, row-major."""
    h, w = v1 - v0, u1 - u0
    mask = np.zeros((h, w), dtype=bool)
    vs = np.empty(h * w, dtype=np.int64)
    us = np.empty(h * w, dtype=np.int64)
    use_color = frame.color is not None and config.use_color
    color = frame.color if use_color else np.zeros((1, 1, 3), dtype=np.uint8)
    n = _window_candidates(frame.depth, color, v0, v1, u0, u1, float(z_lo), float(z_hi), use_color,
                           float(config.cr_range[0]), float(config.cr_range[1]),
                           float(config.cb_range[0]), float(config.cb_range[1]), mask, vs, us)
    return mask, vs[:n], us[:n]


def solidity(mask: np.ndarray, origin: tuple[int, int] = (0, 0)) -> float:
    """The fraction of its convex hull that a mask fills (1: convex). The hull of the boundary
    pixels' corners, so that a one-pixel-wide part counts as area. ``origin``: the (row, column)
    of the mask's first pixel in a larger image, whose coordinates the hull is computed in (a crop
    gives the same figure, bit for bit, as the image it was cut from)."""
    from scipy.spatial import ConvexHull, QhullError

    edge = mask & ~ndimage.binary_erosion(mask)
    ys, xs = np.nonzero(edge)
    if len(ys) < 3:
        return 1.0
    ys, xs = ys + origin[0], xs + origin[1]
    corners = np.concatenate([np.stack([xs + dx, ys + dy], axis=1) for dx in (0, 1) for dy in (0, 1)]).astype(float)
    try:
        hull = ConvexHull(corners).volume  # 2-D: the area
    except QhullError:
        return 1.0
    return float(mask.sum()) / max(hull, 1.0)


_CROSS = ndimage.generate_binary_structure(2, 1)


def _outline(mask: np.ndarray, d: np.ndarray):
    """``mask`` and ``d`` cut to ``mask``'s box widened by a pixel, and the ring of pixels just
    outside the mask there (4-neighbours); None for an empty mask or one without such pixels."""
    rows, cols = np.flatnonzero(mask.any(axis=1)), np.flatnonzero(mask.any(axis=0))  # (not every pixel's index)
    if len(rows) == 0:
        return None
    y0, y1 = max(rows[0] - 1, 0), min(rows[-1] + 2, mask.shape[0])
    x0, x1 = max(cols[0] - 1, 0), min(cols[-1] + 2, mask.shape[1])
    m = mask[y0:y1, x0:x1]
    ring = ndimage.binary_dilation(m, structure=_CROSS) & ~m
    return (m, d[y0:y1, x0:x1], ring) if ring.any() else None


def beyond_far_limit(mask: np.ndarray, d: np.ndarray, z_max: float, edge: float) -> float:
    """The share of ``mask``'s outline (the pixels just outside it, 4-neighbours; pixels without
    depth count, as not running on) whose depth lies beyond ``z_max`` and within a depth edge
    (``edge`` metres at 1 m, scaled by depth) of the deepest masked pixel beside it: where the
    masked surface runs on smoothly out of the working volume. A hand in front of a body that
    stands beyond ``z_max`` meets it across a jump and does not count."""
    out = _outline(mask, d)
    if out is None:
        return 0.0
    m, dc, ring = out
    beside = ndimage.grey_dilation(np.where(m, dc, 0.0), footprint=_CROSS)[ring]
    dr = dc[ring]
    return float(np.mean((dr > z_max) & (dr - beside <= edge * dr)))


#: pixels: a component smaller than this is noise at an edge, never joined (``join_pieces``)
JOIN_MIN_PIXELS = 50
#: pixels: pieces this near each other meet: a depth edge marks the pixels on both of its sides,
#: so two pieces it cuts apart lie 3 px apart
JOIN_REACH = 3
_RING = np.ones((3, 3), dtype=bool)


def surface_area(pixels, depth, fx: float):
    """The area (m^2) that ``pixels`` pixels cover at ``depth`` metres from a camera of focal
    length ``fx`` (pixels), facing it: what a component's size is judged by (``min_area``)."""
    return pixels * (depth / fx) ** 2


@njit(cache=True, nogil=True)
def _label_stats(labels, d, n):
    """Per label 0..n-1 (label 0 left out): its nearest depth (metres; inf where a label has no
    pixel) and its bounding box (first row, last row + 1, first column, last column + 1), in one
    pass (``ndimage.find_objects`` allocates a slice per label: a fine pass's thousands of noise
    labels took it 2.5 ms on a scene's frame)."""
    H, W = labels.shape
    z_near = np.full(n, np.inf)
    box = np.empty((n, 4), dtype=np.int64)
    box[:, 0] = H
    box[:, 1] = 0
    box[:, 2] = W
    box[:, 3] = 0
    for r in range(H):
        for c in range(W):
            b = labels[r, c]
            if b == 0:
                continue
            if d[r, c] < z_near[b]:
                z_near[b] = d[r, c]
            if r < box[b, 0]:
                box[b, 0] = r
            if r + 1 > box[b, 1]:
                box[b, 1] = r + 1
            if c < box[b, 2]:
                box[b, 2] = c
            if c + 1 > box[b, 3]:
                box[b, 3] = c + 1
    return z_near, box


def join_pieces(labels: np.ndarray, sizes: np.ndarray, d: np.ndarray, fx: float, min_area: float,
                gap: float, min_pixels: int = JOIN_MIN_PIXELS) -> tuple[np.ndarray, np.ndarray]:
    """Labels (from ``ndimage.label``) and their pixel counts (``sizes``, label 0's set to 0) with
    neighbouring pieces smaller than a hand joined.

    A hand whose fingers point at the camera is cut at its own depth edges (a finger's side in
    front of the palm) into pieces none of which has a hand's area (``min_area``, m^2: a piece's
    ``surface_area`` at its median depth ``d``, metres, as the components are judged; ``fx`` in
    pixels). Two such pieces of at least ``min_pixels`` (>= 1) are one component where they meet:
    within ``JOIN_REACH`` px of each other, the depths of their facing sides (the median of each
    one's pixels that near the other) less than ``gap`` (metres) apart. A component of a hand's
    area or more is never joined (a hand in front of the body stays apart from it). A joined
    component is not connected: the edge pixels between its pieces are in none (``_hand_near``
    takes them back into the hand). Returns the labels (joined pieces under their smallest label)
    and their counts; the arrays given when nothing was joined."""
    z_near, boxes = _label_stats(labels, d, len(sizes))
    # a piece whose nearest depth gives it a hand's area has one at its median depth too
    maybe = np.nonzero(sizes >= max(min_pixels, 1))[0]
    maybe = maybe[surface_area(sizes[maybe], z_near[maybe], fx) < min_area]
    if len(maybe) < 2:
        return labels, sizes
    is_small = np.zeros(len(sizes), dtype=bool)
    for b in maybe:
        r0, r1, c0, c1 = boxes[b]
        z50 = float(np.median(d[r0:r1, c0:c1][labels[r0:r1, c0:c1] == b]))
        is_small[b] = surface_area(sizes[b], z50, fx) < min_area
    small = np.nonzero(is_small)[0]
    if len(small) < 2:
        return labels, sizes
    parent = np.arange(len(sizes))

    def root(a: int) -> int:
        while parent[a] != a:
            parent[a] = parent[parent[a]]
            a = parent[a]
        return a

    H, W = labels.shape
    joined = False
    for b in small:
        r0, r1, c0, c1 = boxes[b]
        r0, r1 = max(r0 - JOIN_REACH, 0), min(r1 + JOIN_REACH, H)
        c0, c1 = max(c0 - JOIN_REACH, 0), min(c1 + JOIN_REACH, W)
        L, D = labels[r0:r1, c0:c1], d[r0:r1, c0:c1]
        mine = L == b
        near_me = ndimage.binary_dilation(mine, _RING, iterations=JOIN_REACH)
        for o in np.unique(L[near_me & ~mine]):
            if o <= b or not is_small[o] or root(int(o)) == root(int(b)):
                continue  # each pair once (from its smaller label; the reach is symmetric)
            other = L == o
            theirs = D[near_me & other]
            ours = D[mine & ndimage.binary_dilation(other, _RING, iterations=JOIN_REACH)]
            if abs(float(np.median(theirs)) - float(np.median(ours))) < gap:
                ra, rb = root(int(b)), root(int(o))
                parent[max(ra, rb)] = min(ra, rb)
                joined = True
    if not joined:
        return labels, sizes
    while True:  # every label to its root (a group's smallest label)
        up = parent[parent]
        if np.array_equal(up, parent):
            break
        parent = up
    labels = parent.astype(labels.dtype)[labels]
    sizes = np.bincount(labels.ravel(), minlength=len(sizes))
    sizes[0] = 0
    return labels, sizes


class RunsOn(NamedTuple):
    """Where a mask's surface runs on smoothly beyond its outline (``runs_on``)."""

    share: float  # of the pixels just outside the mask
    exits: int  # separate stretches of them (8-connected) of at least ``min_exit_px`` each
    # of the pixels in those stretches (shorter ones left out: a few pixels of contact are no
    # place where the surface runs on), the share that the two largest hold (0 with none)
    ends_share: float


def runs_on(mask: np.ndarray, d: np.ndarray, edge: float, min_exit_px: int = 10) -> RunsOn:
    """Where ``mask``'s surface runs on smoothly beyond its outline: the share of the pixels just
    outside it (4-neighbours; pixels without depth count, as not running on) whose depth lies
    within a depth edge (``edge`` metres at 1 m, scaled by depth) of the nearest or the deepest
    masked pixel beside them, how many separate stretches of such pixels (8-connected, at least
    ``min_exit_px`` each) there are, and how much of them the two largest stretches hold. A hand
    with its forearm runs on at its wrist only; a piece cut from the middle of an arm, or from
    where an arm meets the shoulder, runs on at both its ends (two stretches hold nearly all); a
    hand lying against a surface (fingers on the body) runs on in many short stretches around it."""
    out = _outline(mask, d)
    if out is None:
        return RunsOn(0.0, 0, 0.0)
    m, dc, ring = out
    near = ndimage.grey_erosion(np.where(m, dc, np.inf), footprint=_CROSS)[ring]
    deep = ndimage.grey_dilation(np.where(m, dc, 0.0), footprint=_CROSS)[ring]
    dr = dc[ring]
    with np.errstate(invalid="ignore"):
        run = (dr > 0) & ((np.abs(dr - deep) <= edge * dr) | (np.abs(dr - near) <= edge * dr))
    on = np.zeros(m.shape, dtype=bool)
    on[ring] = run
    labels, n = ndimage.label(on, structure=np.ones((3, 3)))
    sizes = np.bincount(labels.ravel(), minlength=n + 1)[1:]
    sizes = sizes[sizes >= min_exit_px]
    ends_share = float(np.sort(sizes)[-2:].sum() / sizes.sum()) if len(sizes) else 0.0
    return RunsOn(float(run.mean()), len(sizes), ends_share)


class _Candidate(NamedTuple):
    """A hand candidate in the working window: its mask, points (N, 3) and palm centre (camera
    frame, metres), its solidity, the direction from its forearm (if seen) towards it."""

    mask: np.ndarray
    points: np.ndarray
    center: np.ndarray
    solidity: float
    arm_direction: np.ndarray | None
    radius: float  # metres: the largest inscribed circle's, at the palm centre
    beyond: float = 0.0  # share of its outline where its surface runs on beyond the far limit z_max
    axis_center: np.ndarray | None = None  # the arm-axis rule's palm centre (``Segmentation.axis_center``), if other

    def not_a_hand(self, cfg: "SegmentationConfig") -> str:
        """Why the candidate's outline is not a hand's, or ""."""
        if self.solidity > cfg.max_solidity:
            return "a convex blob, no fingers or knuckles (a forearm's end, a head, the body)"
        if self.radius > cfg.wide_radius and self.solidity > cfg.wide_max_solidity:
            return f"wider than a palm ({1000 * self.radius:.0f} mm inscribed radius) with no fingers (a head, the body)"
        if self.beyond > cfg.max_beyond:
            return (f"a slice of a larger surface: {100 * self.beyond:.0f}% of its outline runs on beyond the "
                    f"working volume's far limit (a head, an arm or the body at z_max)")
        return ""


def _first_rejection(reason, center, why: str, cand):
    """The reason of the first rejected candidate, and the centre of the first rejected one that
    has a centre (a candidate too small to be one has none): a tracker checks whether its estimate
    sits on a rejected region (a head, a forearm's end), so a centre must not be lost because an
    earlier rejection had none."""
    if center is None and not isinstance(cand, str):
        center = cand.center
    return (why if reason is None else reason), center


#: pixels from the image's edge: an end of a surface whose nearest part (``palm_search_radius``
#: along it) comes this close is where the view cuts the surface
END_EDGE_PX = 4


def _nearest_hand(cands: list, cfg: SegmentationConfig):
    """Of several candidates of one surface, the nearest (median depth) that is a hand's outline;
    the first when none is."""
    hands = [c for c in cands if isinstance(c, _Candidate) and not c.not_a_hand(cfg)]
    if not hands:
        return cands[0]
    return min(hands, key=lambda c: float(np.median(c.points[:, 2])))


def _no_hand(shape, reason: str, center: np.ndarray | None = None) -> Segmentation:
    """No hand; ``center``: where the rejected candidate was (camera frame), if there was one."""
    return Segmentation("no_hand", np.zeros(shape, dtype=bool), np.zeros((0, 3)), center, reason)


class HandSegmenter:
    """Frame → hand target points, with a fixed config (all per-frame work vectorised)."""

    def __init__(self, config: SegmentationConfig | None = None) -> None:
        self.config = config or SegmentationConfig()
        self._rays = None
        far = self.config.z_max_far
        # the second look, out to z_max_far: the same rules with the far limit there, but not at the
        # ends of a large surface: out there that is the body standing behind, whose ends are the
        # person's own hands hanging by their side (held-out dev scenes: found before the hand)
        self._far = (HandSegmenter(replace(self.config, z_max=far, z_max_far=0.0, surface_ends=0))
                     if far > self.config.z_max else None)

    def _ray_grid(self, intr):
        if self._rays is None or self._rays[0] != intr:
            rx, ry = intr.ray_grid()
            self._rays = (intr, rx, ry)
        return self._rays[1], self._rays[2]

    def _components(self, d: np.ndarray, mask: np.ndarray, edge_thr: float, fx: float):
        """Connected components of ``mask`` cut at depth jumps above ``edge_thr`` (metres at 1 m),
        those below a hand's area that meet joined (``join_pieces``: a joined one is not connected).

        Returns the labels, {label: 10th-percentile depth} of the components with at least a
        hand's area (``min_area``), and {label: larger than ``max_area``}.
        """
        cfg = self.config
        H, W = d.shape
        dz = np.where(mask, d, np.nan)
        thr = edge_thr * np.maximum(d, 0.3)
        with np.errstate(invalid="ignore"):
            jump_r = np.abs(dz[:, 1:] - dz[:, :-1]) > thr[:, 1:]
            jump_d = np.abs(dz[1:, :] - dz[:-1, :]) > thr[1:, :]
        edge = np.zeros((H, W), dtype=bool)
        edge[:, 1:] |= jump_r
        edge[:, :-1] |= jump_r
        edge[1:, :] |= jump_d
        edge[:-1, :] |= jump_d
        labels, n = ndimage.label(mask & ~edge)
        sizes = np.bincount(labels.ravel(), minlength=n + 1)
        sizes[0] = 0
        if cfg.join_gap > 0:
            labels, sizes = join_pieces(labels, sizes, d, fx, cfg.min_area, cfg.join_gap)
        pool, is_large = {}, {}
        lab = labels.ravel()
        dv = d.ravel()
        for b in np.nonzero(sizes >= cfg.min_pixels)[0]:
            z10, z50 = np.percentile(dv[lab == b], (10, 50))
            area = surface_area(sizes[b], z50, fx)
            if area >= cfg.min_area:
                pool[int(b)] = float(z10)
                is_large[int(b)] = bool(area > cfg.max_area)
        return labels, pool, is_large

    def __call__(self, frame: Frame, far: bool = False) -> Segmentation:
        """The frame's hand. ``far``: when nothing inside ``z_max`` is a hand, look again out to
        ``z_max_far`` (a search for a lost hand, or the check of a hand found out there). With no
        hand either way, the farther look's answer where it rejected a candidate (with its centre),
        so that a tracker can tell that its estimate sits on a region rejected out there, else the
        working volume's. Results of the farther look have ``far`` set."""
        seg = self._segment(frame)
        if not far or self._far is None or seg.status == "hand":
            return seg
        d = frame.depth
        if not np.any((d > self.config.z_max) & (d <= self.config.z_max_far)):
            return seg  # nothing out there: no second pass (a person standing in view costs one)
        beyond = self._far._segment(frame)
        if beyond.status == "hand" or beyond.palm_center is not None:
            return beyond._replace(far=True)
        return seg

    def _segment(self, frame: Frame) -> Segmentation:
        cfg = self.config
        d = frame.depth
        H, W = d.shape
        mask = (d >= cfg.z_min) & (d <= cfg.z_max)
        if not mask.any():
            return _no_hand((H, W), "no depth inside the working volume" if frame.valid_pixels else "no valid depth")
        rx, ry = self._ray_grid(frame.intrinsics)
        # Work inside the bounding box of the working volume only (everything after is per pixel
        # or per component, so the result is the same).
        rows = np.nonzero(mask.any(axis=1))[0]
        cols = np.nonzero(mask.any(axis=0))[0]
        r0, r1, c0, c1 = rows[0], rows[-1] + 1, cols[0], cols[-1] + 1
        d = d[r0:r1, c0:c1]
        mask = mask[r0:r1, c0:c1]
        rx = rx[r0:r1, c0:c1]
        ry = ry[r0:r1, c0:c1]
        color = frame.color[r0:r1, c0:c1] if frame.color is not None else None
        border = None
        if cfg.axis_rule_used and cfg.axis_cut_length > 0:
            # the window's pixels within END_EDGE_PX of the image's edge, where the view cuts a surface
            e = END_EDGE_PX
            rows, cols = np.arange(r0, r1), np.arange(c0, c1)
            border = ((rows < e) | (rows >= H - e))[:, None] | ((cols < e) | (cols >= W - e))[None, :]
        if cfg.x_range is not None:
            x = rx * d
            mask &= (x >= cfg.x_range[0]) & (x <= cfg.x_range[1])
        if cfg.y_range is not None:
            y = ry * d
            mask &= (y >= cfg.y_range[0]) & (y <= cfg.y_range[1])
        # colour never chooses the candidate (a face is skin, a gloved hand is not): with use_color
        # it only trims the chosen hand to its skin-coloured pixels, when most of it is skin
        skin = skin_mask(color, cfg.cr_range, cfg.cb_range) if cfg.use_color and color is not None else None
        if mask.sum() < cfg.min_pixels:
            return _no_hand((H, W), "too few candidate pixels")
        # Break at depth discontinuities so that a hand in front of the body is its own component.
        # First with a coarse threshold (sharp sensors: noise must not split the hand); when no
        # component of a hand's size is then a hand (a sensor that smooths its edges, so that hand
        # and body join), again with a fine one; components larger than a hand last. Nearest
        # first, up to ``max_candidates``: the nearest hand-sized structure may be a table's edge, a
        # knee or a forearm's end, and the hand the next one.
        first_reason, first_center, tried = None, None, 0
        large = []
        fallback = None
        for edge_thr in (cfg.depth_edge, cfg.depth_edge_fine):
            labels, pool, is_large = self._components(d, mask, edge_thr, frame.intrinsics.fx)
            for b in sorted(pool, key=pool.get):
                if is_large[b]:
                    large.append(labels == b)
                    continue
                if tried >= cfg.max_candidates:
                    break
                tried += 1
                cand = self._candidate(d, mask, labels == b, rx, ry, frame.intrinsics.fx, border)
                why = cand if isinstance(cand, str) else cand.not_a_hand(cfg)
                if not why:
                    if self._a_piece(cand, d):
                        if fallback is None:
                            fallback = cand  # taken only when no other candidate is a hand
                        continue
                    return self._hand(cand, (H, W), (r0, r1, c0, c1), skin)
                first_reason, first_center = _first_rejection(first_reason, first_center, why, cand)
        for comp in large[:1]:  # the nearest of them (one try: a body is never a hand)
            cand = self._candidate(d, mask, comp, rx, ry, frame.intrinsics.fx, axis=False)
            if cfg.surface_ends > 0:
                ends = self._end_candidates(d, comp, rx, ry, frame.intrinsics.fx, (H, W), (r0, c0))
                cand = _nearest_hand([cand] + ends, cfg)
            why = cand if isinstance(cand, str) else cand.not_a_hand(cfg)
            if not why and not self._a_piece(cand, d):
                return self._hand(cand, (H, W), (r0, r1, c0, c1), skin)
            if not why:
                fallback = cand if fallback is None else fallback
            else:
                first_reason, first_center = _first_rejection(first_reason, first_center, why, cand)
        if fallback is not None:
            return self._hand(fallback, (H, W), (r0, r1, c0, c1), skin)._replace(piece=True)
        if first_reason is None:
            return _no_hand((H, W), f"no component with the area of a hand ({cfg.min_area * 1e4:.0f} cm^2)")
        return _no_hand((H, W), first_reason, first_center)

    def _a_piece(self, cand: "_Candidate", d: np.ndarray) -> bool:
        """Whether the candidate is a piece of a longer structure (``piece_runs_on``)."""
        cfg = self.config
        if cfg.piece_runs_on >= 1.0:
            return False
        r = runs_on(cand.mask, d, cfg.depth_edge)
        return r.share > cfg.piece_runs_on and r.exits >= 2 and r.ends_share >= cfg.piece_ends

    def _hand(self, cand: "_Candidate", shape, window, skin: np.ndarray | None = None) -> Segmentation:
        r0, r1, c0, c1 = window
        mask, points = cand.mask, cand.points
        if skin is not None:
            on_skin = skin[mask]  # row-major, as the points are
            if on_skin.mean() >= self.config.skin_trim_fraction and on_skin.sum() >= self.config.min_pixels:
                mask, points = mask & skin, points[on_skin]
        full = np.zeros(shape, dtype=bool)
        full[r0:r1, c0:c1] = mask
        axis_center = cand.axis_center if cand.axis_center is not None else cand.center
        return Segmentation("hand", full, points, cand.center, "", cand.arm_direction, axis_center=axis_center)

    def _candidate(self, d, mask, comp, rx, ry, fx, border=None, axis=True):
        """The hand candidate of one hand-sized component (a ``_Candidate``, or the reason there is
        none): with ``axis_length`` on, at the hand's end of its principal axis (``_axis_end``),
        where that end gives a hand's outline; else at the end nearest to the camera (a hand
        reaching towards it), or, when the component runs on beyond a hand's reach (an arm) and
        that end is not a hand's outline (the rounded end of a forearm that points at the camera,
        the hand raised behind it), at its other end. ``border``: the window's pixels at the
        image's edge (or None); ``axis``: False for a surface larger than a hand (a body is no
        hand with its forearm)."""
        cfg = self.config
        win = self._reach_window(d, comp, rx, ry)  # one for every candidate of this component
        end = self._axis_end(d, comp, rx, ry, border) if axis and cfg.axis_length > 0 else None
        if end is not None:
            cand = self._axis_candidate(win, d, mask, end, comp, rx, ry, fx)
            if cand is not None:
                return cand
        z_near = float(np.percentile(d[comp], 2))
        cand = self._hand_near_in(win, d, mask, comp, comp, z_near, rx, ry, fx)
        far = self._far_end(d, comp, cand.center, rx, ry) if isinstance(cand, _Candidate) else None
        if far is not None:
            z_far = float(np.percentile(d[far], 2))
            in_reach = cfg.end_max_behind <= 0 or z_far - z_near < cfg.end_max_behind
            near_rejected = cand.not_a_hand(cfg)
            if in_reach or near_rejected:  # (else the far end cannot win: not cut out at all)
                other = self._hand_near_in(win, d, mask, comp & far, comp, z_far, rx, ry, fx)
                if isinstance(other, _Candidate) and not other.not_a_hand(cfg) and (
                        near_rejected or other.solidity < cand.solidity - cfg.end_solidity_margin):
                    cand = other
        if axis and cfg.axis_length <= 0 < cfg.check_axis_length and isinstance(cand, _Candidate) \
                and not cand.not_a_hand(cfg):  # (a rejected candidate's second opinion is never read)
            # the second opinion: the arm-axis rule's centre, where it lies away from this one's
            end = self._axis_end(d, comp, rx, ry, border, cfg.check_axis_length)
            if end is not None and not end[self._pixel(cand.center, rx, ry)]:
                other = self._axis_candidate(win, d, mask, end, comp, rx, ry, fx)
                if other is not None:
                    cand = cand._replace(axis_center=other.center)
        return cand

    def _axis_candidate(self, win, d, mask, end, comp, rx, ry, fx) -> "_Candidate | None":
        """The hand candidate centred in a component's end region (``_axis_end``), or None where
        that end is no hand's outline or is wider than a palm. ``win``: ``_reach_window`` of
        ``comp``."""
        cfg = self.config
        cand = self._hand_near_in(win, d, mask, end, comp, float(np.percentile(d[end], 2)), rx, ry, fx,
                                  centre_in=end)
        if isinstance(cand, _Candidate) and cand.radius <= cfg.wide_radius and not cand.not_a_hand(cfg):
            return cand
        return None

    @staticmethod
    def _pixel(point: np.ndarray, rx, ry) -> tuple[int, int]:
        """The window's pixel (row, column) whose ray passes nearest a camera-frame point (the
        rays' x/z vary along the columns only, y/z along the rows only)."""
        return (int(np.argmin(np.abs(ry[:, 0] - point[1] / point[2]))),
                int(np.argmin(np.abs(rx[0, :] - point[0] / point[2]))))

    def _end_candidates(self, d, comp, rx, ry, fx, shape, origin) -> list:
        """Hand candidates at the ends of a large surface (``geodesic.SurfaceEnds``), each from the
        part of the surface within a hand's reach of its end along the surface. ``shape``: the
        image's (H, W); ``origin``: the window's first row and column in it."""
        cfg = self.config
        ends = SurfaceEnds(comp, d, rx, ry, cfg.depth_edge, cfg.surface_ends)
        out = []
        H, W = shape
        for k in range(len(ends.ends)):
            g = ends.distance(k)
            region = g <= cfg.hand_reach
            seed = g <= cfg.palm_search_radius
            if seed.sum() < cfg.min_pixels:
                continue
            sy, sx = np.nonzero(seed)
            sy, sx = sy + origin[0], sx + origin[1]
            if min(sy.min(), sx.min(), H - 1 - sy.max(), W - 1 - sx.max()) < END_EDGE_PX:
                continue  # where the image cuts the surface (a table, the body): it runs on out of view
            z_near = float(np.percentile(d[seed], 2))
            # work in the region's box (the outline just outside it included): the same candidate, its
            # solidity to rounding (the hull of shifted coordinates), at a fraction of the cost
            ys, xs = np.nonzero(region)
            win = (slice(max(ys.min() - 4, 0), ys.max() + 5), slice(max(xs.min() - 4, 0), xs.max() + 5))
            cand = self._hand_near(d[win], region[win], seed[win], region[win], z_near, rx[win], ry[win], fx)
            if isinstance(cand, _Candidate):
                full = np.zeros(comp.shape, dtype=bool)
                full[win] = cand.mask
                cand = cand._replace(mask=full)
            if isinstance(cand, _Candidate) and cand.radius > cfg.wide_radius:
                # an end of the surface wider than a palm is the top of a head or a corner of the body
                cand = f"an end of a larger surface wider than a palm ({1000 * cand.radius:.0f} mm inscribed radius)"
            out.append(cand)
        return out

    def _axis_end(self, d, comp, rx, ry, border=None, min_length: float | None = None) -> np.ndarray | None:
        """The hand's end region of a component along its principal axis (3-D, camera frame): the
        pixels within ``axis_end_length`` of the axis's end that is the only one cut by the image's
        edge (``border``; a component longer than ``axis_cut_length``), else, for one longer than
        ``axis_length``, of the end whose region is less convex by ``axis_end_margin``, else of the
        nearer end (5th-percentile depth); None for a shorter component. ``min_length``: instead
        of ``axis_length``."""
        cfg = self.config
        min_length = cfg.axis_length if min_length is None else min_length
        ys, xs = np.nonzero(comp)
        zz = d[ys, xs]
        P = np.stack([rx[ys, xs] * zz, ry[ys, xs] * zz, zz], axis=1)
        Q = P - P.mean(axis=0)
        _, V = np.linalg.eigh(Q.T @ Q)  # the 3x3 scatter's (cheaper than an SVD of every point)
        t = Q @ V[:, -1]
        length = float(t.max() - t.min())
        cut_rule = border is not None and cfg.axis_cut_length > 0 and length > cfg.axis_cut_length
        if length <= min_length and not cut_rule:
            return None
        ends = []
        for sel in (t >= t.max() - cfg.axis_end_length, t <= t.min() + cfg.axis_end_length):
            m = np.zeros(comp.shape, dtype=bool)
            m[ys[sel], xs[sel]] = True
            cut = border is not None and bool(border[ys[sel], xs[sel]].any())
            ends.append((float(np.percentile(zz[sel], 5)), m, cut))
        if cut_rule and ends[0][2] != ends[1][2]:
            return ends[1][1] if ends[0][2] else ends[0][1]
        if length <= min_length:
            return None
        near, other = sorted(ends, key=lambda e: e[0])
        return other[1] if solidity(other[1]) < solidity(near[1]) - cfg.axis_end_margin else near[1]

    def _far_end(self, d, comp, center, rx, ry) -> np.ndarray | None:
        """The pixels of ``comp`` within ``palm_search_radius`` of its point furthest (in 3-D)
        from ``center``, when that point lies beyond ``hand_radius`` (the component is a hand
        with its forearm, not a hand alone)."""
        cfg = self.config
        ys, xs = np.nonzero(comp)
        zz = d[ys, xs]
        P = np.stack([rx[ys, xs] * zz, ry[ys, xs] * zz, zz], axis=1)
        r2 = np.sum((P - center) ** 2, axis=1)
        k = int(np.argmax(r2))
        if r2[k] <= cfg.hand_radius ** 2:
            return None
        near = np.sum((P - P[k]) ** 2, axis=1) <= cfg.palm_search_radius ** 2
        out = np.zeros(comp.shape, dtype=bool)
        out[ys[near], xs[near]] = True
        return out

    def _reach_window(self, d, comp, rx, ry) -> tuple[slice, slice]:
        """The window's rows and columns that can hold a pixel within ``hand_radius`` (3-D) of a
        pixel of ``comp``, with a margin of 2 (the box of ``comp``'s points widened by the radius,
        its depth no nearer than ``z_min``, projected through its corners: x/z and y/z take their
        extremes there; the rays' x/z vary along the columns only, y/z along the rows only)."""
        cfg = self.config
        ys, xs = np.nonzero(comp)
        zz = d[ys, xs]
        R = cfg.hand_radius
        z_lo, z_hi = max(float(zz.min()) - R, cfg.z_min, 1e-3), float(zz.max()) + R
        out = []
        for axis, ray, idx in ((0, ry[:, 0], ys), (1, rx[0, :], xs)):
            w = ray[idx] * zz
            lo, hi = float(w.min()) - R, float(w.max()) + R
            ends = [lo / z_lo, lo / z_hi, hi / z_lo, hi / z_hi]
            first = int(np.searchsorted(ray, min(ends), "left")) - 2
            last = int(np.searchsorted(ray, max(ends), "right")) + 2
            out.append(slice(max(min(first, int(idx.min())), 0), min(max(last, int(idx.max()) + 1), comp.shape[axis])))
        return out[0], out[1]

    def _hand_near_in(self, win, d, mask, seed, comp_full, z_near, rx, ry, fx, centre_in=None):
        """``_hand_near`` inside ``win`` (``_reach_window`` of ``comp_full``, which holds ``seed``
        and ``centre_in``): the same candidate, bit for bit, its mask in the whole window, at the
        cost of the window (a scene's working volume holds the body too)."""
        r0, c0 = win[0].start, win[1].start
        cand = self._hand_near(d[win], mask[win], seed[win], comp_full[win], z_near, rx[win], ry[win], fx,
                               None if centre_in is None else centre_in[win], origin=(r0, c0))
        if isinstance(cand, _Candidate):
            full = np.zeros(comp_full.shape, dtype=bool)
            full[win] = cand.mask
            cand = cand._replace(mask=full)
        return cand

    def _hand_near(self, d, mask, seed, comp_full, z_near, rx, ry, fx, centre_in=None, origin=(0, 0)):
        """The hand around the palm centre found within ``palm_search_radius`` of ``seed``'s
        nearest point (given ``centre_in``, a mask: the point deepest inside that region): a
        ``_Candidate``, or the reason there is none (str). ``origin``: the arrays' first row and
        column in the working window (``_hand_near_in``), where the outline's solidity is taken."""
        cfg = self.config
        in_band = mask & (d <= z_near + cfg.depth_band)
        comp = seed & in_band
        if comp.sum() < cfg.min_pixels:
            return "hand candidate too small"
        # Palm centre: the point deepest inside the silhouette (metric distance to its border)
        # among those within ``palm_search_radius`` of the hand's nearest point; a hand reaching
        # towards the camera has its nearest point on the hand, while a thick forearm or a body
        # behind it lies further away.
        ys, xs = np.nonzero(comp)
        zz = d[ys, xs]
        k_near = int(np.argmin(np.abs(zz - z_near)))
        P = np.stack([rx[ys, xs] * zz, ry[ys, xs] * zz, zz], axis=1)
        near_pt = P[k_near]
        y0, y1, x0, x1 = ys.min(), ys.max() + 1, xs.min(), xs.max() + 1
        # the distance to the border of the whole component in the band (a seed is part of it)
        band = comp_full & in_band
        # given centre_in, deepest inside that region itself: a forearm thicker than a hand seen
        # edge-on would otherwise draw the centre to where the region meets it
        dt_band = band if centre_in is None else band & centre_in
        by, bx = np.nonzero(dt_band)
        Y0, Y1, X0, X1 = min(y0, by.min()), max(y1, by.max() + 1), min(x0, bx.min()), max(x1, bx.max() + 1)
        dist = ndimage.distance_transform_edt(np.pad(dt_band[Y0:Y1, X0:X1], 1))[1:-1, 1:-1]
        radius = dist[ys - Y0, xs - X0] * zz / fx
        if centre_in is None:
            radius[np.sum((P - near_pt) ** 2, axis=1) > cfg.palm_search_radius ** 2] = -1.0
        else:
            radius[~centre_in[ys, xs]] = -1.0
        k = int(np.argmax(radius))
        palm_radius = float(radius[k])
        cy, cx = int(ys[k]), int(xs[k])
        zc = float(d[cy, cx])
        center = np.array([rx[cy, cx] * zc, ry[cy, cx] * zc, zc])
        # The hand: every candidate pixel in the depth band within hand_radius of the palm centre
        # (this also takes back fingers that noisy depth edges split off).
        ys, xs = np.nonzero(in_band)
        dd = d[ys, xs]
        P = np.stack([rx[ys, xs] * dd, ry[ys, xs] * dd, dd], axis=1).astype(np.float64)
        keep = np.sum((P - center) ** 2, axis=1) <= cfg.hand_radius ** 2
        final = np.zeros(d.shape, dtype=bool)
        final[ys[keep], xs[keep]] = True
        # Only pieces connected to the chosen component (a split-off finger is; a patch of the
        # body that happens to lie within reach is not).
        pieces, n_pieces = ndimage.label(final, structure=np.ones((3, 3)))
        touching = np.unique(pieces[band & final])
        final &= np.isin(pieces, touching[touching > 0])
        keep = final[ys, xs]
        if keep.sum() < cfg.min_pixels:
            return "hand candidate too small"
        if keep.sum() > cfg.max_hand_pixels:
            return "candidate too large to be a hand"
        # The forearm: the chosen component beyond the hand's radius. Where it lies tells which
        # way the fingers point (away from it).
        arm_dir = None
        arm = comp_full & ~final
        if arm.sum() >= cfg.min_pixels // 2:
            av, au = np.nonzero(arm)
            az = d[av, au]
            arm_c = np.array([np.mean(rx[av, au] * az), np.mean(ry[av, au] * az), np.mean(az)])
            v = center - arm_c
            if np.linalg.norm(v) > 1e-3:
                arm_dir = v / np.linalg.norm(v)
        if arm_dir is not None and cfg.hand_reach > 0:
            # The wrist cut along the arm: nothing further than a hand's reach back from the
            # hand's end (a hand seen edge-on is thinner than its forearm, so the palm centre
            # above can sit on the arm, and the sphere around it takes in much of the arm)
            kv, ku = ys[keep], xs[keep]
            along = P[keep] @ arm_dir
            beyond = along < along.max() - cfg.hand_reach
            if beyond.any() and (~beyond).sum() >= cfg.min_pixels:
                final[kv[beyond], ku[beyond]] = False
                keep = final[ys, xs]
                if float(center @ arm_dir) < along.max() - cfg.hand_reach:
                    # the palm centre was cut off: take the deepest point of what is left
                    fy, fx_ = np.nonzero(final)
                    y0, y1, x0, x1 = fy.min(), fy.max() + 1, fx_.min(), fx_.max() + 1
                    dt = ndimage.distance_transform_edt(np.pad(final[y0:y1, x0:x1], 1))[1:-1, 1:-1]
                    k = int(np.argmax(dt[fy - y0, fx_ - x0]))
                    cy, cx = int(fy[k]), int(fx_[k])
                    zc = float(d[cy, cx])
                    center = np.array([rx[cy, cx] * zc, ry[cy, cx] * zc, zc])
        sol = solidity(final, origin) if min(cfg.max_solidity, cfg.wide_max_solidity) < 1.0 else 0.0
        cand = _Candidate(final, P[keep], center, sol, arm_dir, palm_radius)
        if cfg.max_beyond < 1.0 and not cand.not_a_hand(cfg):  # (no cost where the outline already rejects it)
            cand = cand._replace(beyond=beyond_far_limit(final, d, cfg.z_max, cfg.depth_edge))
        return cand
