"""Held-out test suites: Kinect v1 frames with ground-truth keypoints that the tracker was not built on.

The project's own synthetic frames (``tracker.sim.source``) are rendered with the tracker's own
surface, from motion that passed through the tracker's own IK, palm towards the camera at
0.64-0.80 m. These suites share none of that: the hand is rendered from its 21 keypoints alone by
``tracker.sim.keypoint_render`` (capsules and a sphere-swept palm slab, not round cones), and the
keypoints come from

* ``motion``: the real MediaPipe right-hand motion (``../shared/data/postures``, 621 frames) as the
  person made it. MediaPipe's bone lengths change from frame to frame by 4-16 %: each bone keeps
  its median length over the 621 frames (times a per-sequence hand size, x0.85-1.15) and its
  direction from the data, re-chained from the wrist outwards (no smoothing, no IK). Random global
  orientations (palm towards the camera, palm away, seen from the thumb or the little finger's
  side, fingers towards the camera; plus tilts of +-25 deg and rolls of +-40 deg), palm centre at
  0.5-1.2 m, a smooth global motion within each sequence. The dev split draws its sequences from
  frames 0-299 of the 621, the test split from frames 320-620 (a sequence longer than its range
  plays back and forth);
* ``gestures``: spread, fist, pinch, point, thumb_up, victory, relaxed, ok, posed directly as
  keypoints by the forward kinematics here (own finger lengths and joint angles, the thumb of
  pinch, ok, fist, point and victory placed on its target by a small IK of its own; nothing from ``tracker.model``), each joint
  angle perturbed by a few degrees per sequence; one gesture per sequence, held still or slowly
  moving, orientations and distances as above;
* ``scenes``: a person in view (torso, head, neck, upper arm, maybe a table and their other hand,
  relaxed, lower in the image) with the hand in front of the body, at the side or near the face,
  moving slowly between gestures; hand colours skin / pale / dark / glove (see
  ``keypoint_render.HAND_COLORS`` for which the tracker's skin box misses); and sequences with a
  face and a body and no hand at all (``visible=False``, keypoints NaN).

Every hand sequence starts with the hand out of view: 3-6 frames without it (``visible=False``,
keypoints where the hand waits out of view), then it enters (slides in from the side of its
forearm, in scenes from the person's right, over 8-12 frames). ``visible`` is true where 15 of its
21 keypoints project into the image and at least 150 pixels of it are not hidden behind
something else (the plan's ``visible`` holds the first condition only).

Spec: ``heldout:suite=motion,split=dev,sequences=4,frames=60,seed=0`` or with the suite in the name,
``heldout_motion:split=test``. Options:

=========  ========================================================================================
suite      motion | gestures | scenes (or the ``heldout_<suite>`` name)
split      dev (tune on it; sequence seeds 1000-1999) | test (report it; seeds 2000-2999)
sequences  how many sequences (default 6 motion, 8 gestures, 8 scenes)
frames     frames per sequence at 30 Hz (default 75 motion, 60 gestures and scenes)
seed       offset of the first sequence in its split's seed range (default 0): sequence k has the
           seed split base + seed + k, so seed + sequences <= 1000
noise      1 (the Kinect v1 sensor model) | 0 (exact depth, quantised only)
color      auto (skin for motion and gestures, all four for scenes) | skin | pale | dark | glove
entry      1 (each sequence starts without the hand, then it enters) | 0 (the hand is in view from the first frame)
side       right (default) | left: the same sequences mirrored, a left hand (and a person reaching with
           their left arm): every image flipped left to right about its centre, the principal point
           mirrored with it, ground truth x -> -x, and the meta rotation then takes the mirrored
           (left) hand's data frame, whose y points away from the thumb, to the camera. Both sides
           share their sequences, so a gap between their figures is the tracker's own asymmetry,
           not other data.
=========  ========================================================================================

A sequence depends on its suite, its seed and the options frames, color, entry, noise and side only (not
on ``sequences`` or on which other sequences are opened), so the same spec gives bit-identical
frames, and dev and test never share a sequence. Ground truth: ``GroundTruth(theta=None,
keypoints_m=(21, 3) camera frame, visible)``: no θ, joint-angle errors are not defined. Frame meta:
suite, split, sequence, sequence_seed, sequence_frame, orientation, hand_color, hand_scale,
layout, gesture, source_frame (motion), rotation (hand data frame -> camera), in_view (keypoints in
the image), hand_pixels, entering, label (the rendered label image, ``keypoint_render.LABEL_*``),
raw (11-bit disparity), disparity_ab.
"""
from __future__ import annotations

import logging
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Iterator

import numpy as np
from scipy.spatial.transform import Rotation

from tracker.camera import KINECT_V1, Intrinsics
from tracker.errors import InputError
from tracker.frame import FRAME_PERIOD_NS, Frame, GroundTruth
from tracker.paths import shared_path
from tracker.sim.keypoint_render import (HAND_COLORS, LABEL_ARM, LABEL_BODY, LABEL_HAND, LABEL_HEAD, LABEL_NAMES,
                                         LABEL_OTHER_ARM, LABEL_OTHER_HAND, LABEL_SLEEVE, LABEL_TABLE, LABEL_WALL,
                                         PARENT, HandGeometry, KeypointRenderer, Layer, Primitives, forearm_end,
                                         hand_primitives)
from tracker.sim.kinect_noise import KinectNoiseModel

log = logging.getLogger(__name__)

MOTION_PATH = shared_path("data", "postures", "mediapipe_right_hand_621.npy")

SUITES = ("motion", "gestures", "scenes")
#: First sequence seed of each split; each split owns SPLIT_SIZE seeds.
SPLIT_BASE = {"dev": 1000, "test": 2000}
SPLIT_SIZE = 1000
#: Frames of the 621-frame MediaPipe motion each split draws from (end exclusive; a gap between).
MOTION_RANGES = {"dev": (0, 300), "test": (320, 621)}
DEFAULT_SEQUENCES = {"motion": 6, "gestures": 8, "scenes": 8}
DEFAULT_FRAMES = {"motion": 75, "gestures": 60, "scenes": 60}
_SUITE_CODE = {"motion": 101, "gestures": 102, "scenes": 103}

ORIENTATIONS = ("palm", "back", "side_thumb", "side_pinky", "fingers")
GESTURE_NAMES = ("spread", "fist", "pinch", "point", "thumb_up", "victory", "relaxed", "ok")
LAYOUTS = ("front", "side", "face", "nohand")
COLORS = ("skin", "pale", "dark", "glove")
MIN_IN_VIEW = 15  # keypoints inside the image for a frame to count as showing the hand
MIN_HAND_PIXELS = 150  # ... and pixels of the hand not hidden behind something else
MIN_KEYPOINT_Z = 0.47  # metres: no keypoint nearer (the Kinect v1 measures from 0.45 m)
UPPER_ARM = 0.28  # metres, shoulder to elbow (scenes)

# The hand's data frame (the MediaPipe file's wrist frame): x palmar (the palm's normal), y radial
# (towards the thumb), z distal (wrist -> middle MCP); a right hand.
_X, _Y, _Z = np.eye(3)
_FLIP_X = np.diag([-1.0, 1.0, 1.0])  # the camera frame mirrored (a left hand's scene)
_FLIP_Y = np.diag([1.0, -1.0, 1.0])  # the hand data frame mirrored (``mirror``)
_PALM_CENTRE_KP = [0, 5, 9, 13, 17]  # the wrist and the four finger MCPs

_SKIN_BASE = HAND_COLORS["skin"][0]
_SHIRTS = ((38, 66, 128), (58, 60, 66), (40, 104, 72), (196, 198, 204), (22, 24, 28), (92, 60, 130))
_WALLS = ((178, 186, 174), (206, 204, 196), (150, 160, 176), (120, 124, 120))
_TABLES = ((200, 200, 196), (60, 62, 66), (236, 236, 232))


# ----------------------------------------------------------------------------- real motion

def load_motion(path: str | Path | None = None) -> np.ndarray:
    """The MediaPipe keypoint sequence (n, 21, 3), metres, wrist frame."""
    path = Path(path) if path else MOTION_PATH
    if not path.is_file():
        raise InputError(f"held-out motion: the real hand motion file is missing: {path}")
    kp = np.load(path)
    if kp.ndim != 3 or kp.shape[1:] != (21, 3):
        raise InputError(f"{path}: expected (n, 21, 3) keypoints, got {kp.shape}")
    return np.asarray(kp, dtype=np.float64)


def bone_lengths(kp: np.ndarray) -> np.ndarray:
    """(21,) median length over the sequence of the bone ending at each keypoint (0 for the wrist)."""
    out = np.zeros(21)
    for j in range(1, 21):
        out[j] = np.median(np.linalg.norm(kp[:, j] - kp[:, PARENT[j]], axis=1))
    return out


def bone_directions(kp: np.ndarray) -> np.ndarray:
    """(n, 21, 3) unit direction of the bone ending at each keypoint (zeros for the wrist)."""
    d = np.zeros_like(kp)
    for j in range(1, 21):
        v = kp[:, j] - kp[:, PARENT[j]]
        d[:, j] = v / np.maximum(np.linalg.norm(v, axis=1, keepdims=True), 1e-12)
    return d


def rechain(kp: np.ndarray, lengths: np.ndarray) -> np.ndarray:
    """Keypoints with each bone's direction from ``kp`` and its length from ``lengths``, chained from the wrist."""
    kp = np.asarray(kp, dtype=float)
    single = kp.ndim == 2
    kp = kp[None] if single else kp
    d = bone_directions(kp)
    out = np.zeros_like(kp)
    out[:, 0] = kp[:, 0]
    for j in range(1, 21):  # parents come before their children
        out[:, j] = out[:, PARENT[j]] + lengths[j] * d[:, j]
    return out[0] if single else out


def _pingpong(k: np.ndarray, m: int) -> np.ndarray:
    if m <= 1:
        return np.zeros_like(k)
    p = 2 * (m - 1)
    k = np.mod(k, p)
    return np.where(k < m, k, p - k)


# ----------------------------------------------------------------------------- gestures

#: Palm layout (scale 1): wrist -> thumb CMC / finger MCP (length, unit direction in the data frame).
_PALM = {1: (0.036, (0.23, 0.735, 0.637)), 5: (0.092, (0.0, 0.267, 0.964)), 9: (0.090, (0.0, 0.0, 1.0)),
         13: (0.086, (0.095, -0.218, 0.971)), 17: (0.080, (0.203, -0.422, 0.884))}
#: Phalanx lengths (proximal, middle, distal to the tip); thumb: metacarpal, proximal, distal.
_PHALANX = {"thumb": (0.040, 0.032, 0.028), "index": (0.040, 0.024, 0.022), "middle": (0.045, 0.028, 0.023),
            "ring": (0.042, 0.027, 0.023), "pinky": (0.033, 0.020, 0.020)}
_FINGER_MCP = {"index": 5, "middle": 9, "ring": 13, "pinky": 17}
_REST_SPREAD = {"index": 6.0, "middle": 0.0, "ring": -6.0, "pinky": -13.0}  # degrees, towards radial
_FINGER_ORDER = ("index", "middle", "ring", "pinky")

_EXT = (0.0, 0.0, 0.0, 0.0)
_CURL = (82.0, 100.0, 60.0, 0.0)
#: Gestures: per finger (MCP flexion, PIP, DIP, abduction towards radial), degrees; the thumb as
#: (azimuth from distal towards radial, elevation towards palmar, flexion-plane angle, MCP, IP) and
#: optionally a target for its tip that a small IK places it on.
GESTURES = {
    "spread": {"fingers": ((0, 0, 0, 12), (0, 0, 0, 2), (0, 0, 0, -8), (0, 0, 0, -18)),
               "thumb": (62, 8, 45, 0, 0)},
    "fist": {"fingers": (_CURL, (85, 102, 60, 0), (88, 100, 60, 0), (90, 98, 60, 0)),
             "thumb": (20, 55, 60, 30, 30), "target": ("over", "middle")},
    "pinch": {"fingers": ((38, 45, 25, 0), (30, 40, 20, 0), (35, 45, 22, 0), (40, 50, 25, 0)),
              "thumb": (35, 40, 50, 15, 10), "target": ("tip", "index")},
    "point": {"fingers": ((0, 0, 0, 2), (85, 102, 60, 0), (88, 100, 60, 0), (90, 98, 60, 0)),
              "thumb": (20, 55, 60, 30, 30), "target": ("over", "middle")},
    "thumb_up": {"fingers": (_CURL, (85, 102, 60, 0), (88, 100, 60, 0), (90, 98, 60, 0)),
                 "thumb": (78, 0, 45, 0, 5)},
    "victory": {"fingers": ((0, 0, 0, 10), (0, 0, 0, -6), (88, 100, 60, 0), (90, 98, 60, 0)),
                "thumb": (20, 55, 60, 30, 30), "target": ("over", "ring")},
    "relaxed": {"fingers": ((18, 28, 14, 2), (22, 34, 16, 0), (28, 40, 20, -3), (34, 46, 22, -8)),
                "thumb": (38, 32, 45, 12, 12)},
    "ok": {"fingers": ((48, 62, 40, 0), (6, 6, 4, -2), (8, 8, 5, -7), (10, 10, 6, -14)),
           "thumb": (35, 40, 50, 15, 10), "target": ("tip", "index")},
}
_THUMB_LO = np.radians([-20.0, -25.0, 0.0, 0.0, 0.0])
_THUMB_HI = np.radians([95.0, 90.0, 90.0, 70.0, 90.0])


def _finger_frames(name: str, abd_deg: float):
    mcp = _PALM[_FINGER_MCP[name]]
    a = np.asarray(mcp[1])
    al = np.radians(_REST_SPREAD[name] + abd_deg)
    d0 = np.array([0.5 * a[0], np.sin(al), np.cos(al)])
    d0 /= np.linalg.norm(d0)
    n = _X - (_X @ d0) * d0
    return mcp[0] * a, d0, n / np.linalg.norm(n)


def _thumb_chain(c: np.ndarray, th: np.ndarray) -> np.ndarray:
    """Thumb MCP, IP and tip (3, 3) from the CMC ``c`` and (az, el, beta, mcp, ip) radians."""
    az, el, be, f1, f2 = th
    m = np.cos(el) * (np.sin(az) * _Y + np.cos(az) * _Z) + np.sin(el) * _X
    g = np.cos(be) * _X - np.sin(be) * _Y
    f = g - (g @ m) * m
    f /= max(np.linalg.norm(f), 1e-9)
    L1, L2, L3 = _PHALANX["thumb"]
    p2 = c + L1 * m
    p3 = p2 + L2 * (np.cos(f1) * m + np.sin(f1) * f)
    p4 = p3 + L3 * (np.cos(f1 + f2) * m + np.sin(f1 + f2) * f)
    return np.stack([p2, p3, p4])


def gesture_params(name: str, rng: np.random.Generator | None = None, jitter_deg: float = 0.0) -> np.ndarray:
    """(21,) parameters of a gesture (radians): 4 x (MCP, PIP, DIP, abduction) then the thumb's
    5, with the joint angles perturbed by N(0, jitter_deg) and the thumb placed on its target."""
    g = GESTURES[name]
    fing = np.radians(np.asarray(g["fingers"], dtype=float))
    thumb = np.radians(np.asarray(g["thumb"], dtype=float))
    if rng is not None and jitter_deg > 0:
        j = np.radians(jitter_deg)
        fing = fing + rng.normal(0.0, j, fing.shape) * np.array([1.0, 1.0, 1.0, 0.5])
        fing[:, :3] = np.maximum(fing[:, :3], np.radians(-8.0))
        thumb = np.clip(thumb + rng.normal(0.0, j, 5), _THUMB_LO, _THUMB_HI)
    p = np.concatenate([fing.ravel(), thumb])
    if "target" in g:
        p[16:] = _solve_thumb(p, g["target"])
    return p


def _solve_thumb(p: np.ndarray, target) -> np.ndarray:
    from scipy.optimize import least_squares

    kp = gesture_keypoints(p)
    kind, finger = target
    i = _FINGER_MCP[finger]
    rt, rf = 0.0093, 0.0085
    if kind == "tip":  # pads touching: the thumb's tip beside the finger's tip, on its palmar side
        d = kp[i + 3] - kp[i + 2]
        d /= np.linalg.norm(d)
        n = _X - (_X @ d) * d
        goal = kp[i + 3] + (rt + rf) * 0.8 * n / np.linalg.norm(n) - 0.004 * d
    else:  # lying over the finger's middle phalanx, on its outer (dorsal, in a fist palmar-facing) side
        mid = 0.5 * (kp[i + 1] + kp[i + 2])
        d = kp[i + 2] - kp[i + 1]
        d /= np.linalg.norm(d)
        out = _X - (_X @ d) * d
        goal = mid + (rt + rf + 0.002) * out / np.linalg.norm(out)
    c = np.asarray(_PALM[1][1]) * _PALM[1][0]
    prior = p[16:].copy()

    def res(th):
        return np.concatenate([(_thumb_chain(c, th)[2] - goal) / 0.001, 0.05 * (th - prior)])

    sol = least_squares(res, np.clip(prior, _THUMB_LO + 1e-6, _THUMB_HI - 1e-6), bounds=(_THUMB_LO, _THUMB_HI))
    return sol.x


def gesture_keypoints(p: np.ndarray) -> np.ndarray:
    """(21, 3) keypoints in the hand's data frame (scale 1) of gesture parameters ``p``."""
    p = np.asarray(p, dtype=float)
    kp = np.zeros((21, 3))
    for f, name in enumerate(_FINGER_ORDER):
        mcp_f, pip, dip, abd = p[4 * f:4 * f + 4]
        base, d0, n = _finger_frames(name, np.degrees(abd))
        i = _FINGER_MCP[name]
        kp[i] = base
        th = 0.0
        for k, (ang, L) in enumerate(zip((mcp_f, pip, dip), _PHALANX[name])):
            th += ang
            kp[i + k + 1] = kp[i + k] + L * (np.cos(th) * d0 + np.sin(th) * n)
    c = np.asarray(_PALM[1][1]) * _PALM[1][0]
    kp[1] = c
    kp[2:5] = _thumb_chain(c, p[16:21])
    return kp


def mirror(kp: np.ndarray) -> np.ndarray:
    """A right hand's data-frame keypoints as a left hand's (y -> -y)."""
    out = np.array(kp, dtype=float, copy=True)
    out[..., 1] *= -1.0
    return out


# ----------------------------------------------------------------------------- poses

def _frame_from(x_img, z_img) -> np.ndarray:
    x, z = np.asarray(x_img, float), np.asarray(z_img, float)
    return np.column_stack([x, np.cross(z, x), z])


def base_rotation(name: str) -> np.ndarray:
    """Hand data frame -> camera for an orientation class (fingers up unless towards the camera)."""
    up = (0.0, -1.0, 0.0)
    if name == "palm":
        return _frame_from((0, 0, -1), up)
    if name == "back":
        return _frame_from((0, 0, 1), up)
    if name == "side_thumb":  # the thumb's side towards the camera
        return _frame_from((-1, 0, 0), up)
    if name == "side_pinky":
        return _frame_from((1, 0, 0), up)
    if name == "fingers":  # fingers towards the camera, palm down
        return _frame_from((0, 1, 0), (0, 0, -1))
    raise ValueError(f"unknown orientation {name!r}")


def random_rotation(name: str, rng: np.random.Generator, tilt_deg: float = 25.0, roll_deg: float = 40.0) -> np.ndarray:
    a, b = np.radians(rng.uniform(-tilt_deg, tilt_deg, 2))
    c = np.radians(rng.uniform(-roll_deg, roll_deg))
    tilt = Rotation.from_euler("zxy", [c, a, b]).as_matrix()
    return tilt @ base_rotation(name)


def smooth_motion(n: int, rng: np.random.Generator, amp_t, amp_r_deg) -> tuple[np.ndarray, np.ndarray]:
    """(n, 3) translation offsets (metres) and (n, 3, 3) rotations: sums of slow sines (0.08-0.3 Hz)."""
    t = np.arange(n) / 30.0
    ph = rng.uniform(0.0, 2 * np.pi, 6)
    fr = rng.uniform(0.08, 0.3, 6)
    trans = np.asarray(amp_t, float)[None] * np.sin(2 * np.pi * fr[None, :3] * t[:, None] + ph[None, :3])
    # start at rest (offset 0 at the first frame) so that the entry ends where the hand was placed
    trans -= trans[:1]
    rv = np.radians(np.asarray(amp_r_deg, float))[None] * np.sin(2 * np.pi * fr[None, 3:] * t[:, None] + ph[None, 3:])
    rv -= rv[:1]
    return trans, Rotation.from_rotvec(rv).as_matrix()


def _palm_centre(kp: np.ndarray) -> np.ndarray:
    """The mean of the wrist and the four finger MCPs of (..., 21, 3) keypoints."""
    return kp[..., _PALM_CENTRE_KP, :].mean(axis=-2)


def _smoothstep(x):
    x = np.clip(x, 0.0, 1.0)
    return x * x * (3 - 2 * x)


def _skin_tone(base, rng: np.random.Generator) -> tuple:
    k = rng.uniform(0.94, 1.05)
    return tuple(float(np.clip(c * k + rng.uniform(-4, 4), 0, 255)) for c in base)


def _inside_ellipsoid(P: np.ndarray, c, radii, margin: float = 0.01) -> bool:
    q = (P - np.asarray(c)) / (np.asarray(radii) + margin)
    return bool((np.sum(q * q, axis=-1) < 1.0).any())


# ----------------------------------------------------------------------------- sequences

@dataclass
class Sequence:
    """One sequence's plan: everything but the per-frame noise."""

    seed: int
    n: int
    keypoints: np.ndarray  # (n, 21, 3) camera frame; NaN where there is no hand at all
    rendered: np.ndarray  # (n,) bool: the hand is drawn
    visible: np.ndarray  # (n,) bool: the hand in view (the frame adds: and not hidden behind something)
    rotation: np.ndarray  # (n, 3, 3) data frame -> camera
    geometry: HandGeometry
    palette: dict
    static: Primitives
    meta: dict
    source_frame: np.ndarray | None = None  # motion: index into the 621 frames
    gesture: list | None = None
    shoulder: np.ndarray | None = None  # the upper arm runs from the elbow to here (scenes)
    in_view: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=int))
    entering: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=bool))


class _Placer:
    def __init__(self, intr: Intrinsics, margin: float = 18.0) -> None:
        self.intr = intr
        self.margin = margin

    def in_view(self, kp: np.ndarray) -> np.ndarray:
        """(n,) keypoints of each frame that project into the image (in front of the camera)."""
        i = self.intr
        z = kp[..., 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            u = i.fx * kp[..., 0] / z + i.cx
            v = i.fy * kp[..., 1] / z + i.cy
        ok = (z > 0.05) & (u >= 0) & (u < i.width) & (v >= 0) & (v < i.height)
        return ok.sum(axis=-1)

    def fit(self, local: np.ndarray, p: np.ndarray, avoid=()) -> np.ndarray:
        """Move the placement ``p`` (3,) of camera-frame offsets ``local`` (n, 21, 3) until every
        keypoint of every frame lies in the image (with a margin), no nearer than MIN_KEYPOINT_Z,
        and outside the ellipsoids ``avoid`` [(centre, radii)]."""
        i, m = self.intr, self.margin
        p = np.array(p, dtype=float)
        for _ in range(40):
            kp = local + p
            zmin = kp[..., 2].min()
            if zmin < MIN_KEYPOINT_Z:
                p[2] += MIN_KEYPOINT_Z - zmin + 1e-3
                continue
            if zmin - 0.02 >= MIN_KEYPOINT_Z and any(_inside_ellipsoid(kp, c, r) for c, r in avoid):
                p[2] -= 0.02  # inside the body or the head: bring the hand forwards
                continue
            u = i.fx * kp[..., 0] / kp[..., 2] + i.cx
            v = i.fy * kp[..., 1] / kp[..., 2] + i.cy
            (u0, u1), (v0, v1) = (u.min(), u.max()), (v.min(), v.max())
            if u1 - u0 > i.width - 2 * m or v1 - v0 > i.height - 2 * m:
                p[2] *= 1.08  # too large for the image at this distance
                continue
            du = max(m - u0, 0.0) - max(u1 - (i.width - m), 0.0)
            dv = max(m - v0, 0.0) - max(v1 - (i.height - m), 0.0)
            if du == 0.0 and dv == 0.0:
                return p
            zc = float(np.median(kp[..., 2]))
            p[0] += du * zc / i.fx * 1.05
            p[1] += dv * zc / i.fy * 1.05
        log.debug("held-out placement did not converge; using the last placement")
        return p

    def entry_shift(self, kp0: np.ndarray, direction=None) -> np.ndarray:
        """A shift (3,) in the image plane, along the forearm (or ``direction``, image x/y), that
        takes the hand at ``kp0`` out of view."""
        f = kp0[0] - kp0[9]
        e = f[:2].copy() if direction is None else np.asarray(direction, dtype=float)
        if direction is None and np.linalg.norm(e) < 0.35 * np.linalg.norm(f):
            e = np.array([0.0, 1.0])  # the forearm points along the ray: enter from below
        e /= np.linalg.norm(e)
        step = np.array([e[0], e[1], 0.0]) * 0.01
        s = np.zeros(3)
        for _ in range(400):
            if self.in_view(kp0 + s) == 0:
                # a little more, so that the fingertip capsules are out of view as well
                return s + step * 3
            s = s + step
        return s


class HeldoutSource:
    """Frames of one held-out suite and split (see the module doc for the options)."""

    def __init__(self, suite: str = "motion", split: str = "dev", sequences: int = 0, frames: int = 0,
                 seed: int = 0, noise: bool = True, color: str = "auto", entry: bool = True,
                 side: str = "right", intrinsics: Intrinsics = KINECT_V1,
                 motion_path: str | Path | None = None) -> None:
        if suite not in SUITES:
            raise InputError(f"held-out source: suite must be one of {', '.join(SUITES)}, got {suite!r}")
        if split not in SPLIT_BASE:
            raise InputError(f"held-out source: split must be dev or test, got {split!r}")
        if color not in ("auto",) + COLORS:
            raise InputError(f"held-out source: color must be auto, {', '.join(COLORS)}; got {color!r}")
        if side not in ("right", "left"):
            raise InputError(f"held-out source: side must be right or left, got {side!r}")
        self.suite, self.split, self.color, self.entry, self.side = suite, split, color, bool(entry), side
        self.sequences = int(sequences) if sequences else DEFAULT_SEQUENCES[suite]
        self.frames = int(frames) if frames else DEFAULT_FRAMES[suite]
        self.seed = int(seed)
        if self.sequences < 1 or self.frames < 1:
            raise InputError(f"held-out source: sequences and frames must be >= 1, got {self.sequences}, {self.frames}")
        if self.seed < 0 or self.seed + self.sequences > SPLIT_SIZE:
            raise InputError(f"held-out source: seed + sequences must lie within 0..{SPLIT_SIZE} "
                             f"(the {split} split's seeds are {SPLIT_BASE[split]}-"
                             f"{SPLIT_BASE[split] + SPLIT_SIZE - 1})")
        # A left hand is the right hand's scene mirrored in the image: u -> W - 1 - u is x -> -x
        # with the principal point mirrored too (the same intrinsics when it lies at the centre).
        self._render_intrinsics = intrinsics
        self.intrinsics = intrinsics if side == "right" else replace(intrinsics, cx=intrinsics.width - 1 - intrinsics.cx)
        self.noise = bool(noise)
        self.renderer = KeypointRenderer(self._render_intrinsics, KinectNoiseModel(enabled=self.noise))
        self._placer = _Placer(self._render_intrinsics)
        self._motion = None
        self._lengths = None
        if suite == "motion":
            self._motion = load_motion(motion_path)
            self._lengths = bone_lengths(self._motion)
            lo, hi = MOTION_RANGES[split]
            if hi > len(self._motion):
                raise InputError(f"held-out motion: {len(self._motion)} frames, expected at least {hi}")
        self.sequence_seeds = [SPLIT_BASE[split] + self.seed + k for k in range(self.sequences)]
        self.plans = [self._plan(s) for s in self.sequence_seeds]
        self._layer_cache: tuple[int, Layer] | None = None

    # ---- planning

    def _entry_counts(self, rng) -> tuple[int, int]:
        n_empty, n_enter = int(rng.integers(3, 7)), int(rng.integers(8, 13))
        if not self.entry:
            return 0, 0
        n_empty = min(n_empty, self.frames // 6)
        n_enter = min(n_enter, self.frames // 4)
        return n_empty, n_enter

    def _hand_color(self, seed: int, rng) -> tuple[str, tuple, tuple]:
        """(name, hand rgb, skin rgb of the rest of the person)."""
        name = self.color
        if name == "auto":
            name = COLORS[(seed // 4 + seed) % 4] if self.suite == "scenes" else "skin"
        choices = HAND_COLORS[name]
        base = choices[int(rng.integers(len(choices)))]
        if name == "glove":
            skin = _skin_tone(_SKIN_BASE, rng)
            hand = tuple(float(np.clip(c + rng.uniform(-6, 6), 0, 255)) for c in base)
        else:
            hand = skin = _skin_tone(base, rng)
        return name, hand, skin

    def _plan(self, seed: int) -> Sequence:
        rng = np.random.default_rng([_SUITE_CODE[self.suite], seed])
        if self.suite == "scenes":
            return self._plan_scene(seed, rng)
        n = self.frames
        n_empty, n_enter = self._entry_counts(rng)
        scale = float(rng.uniform(0.85, 1.15))
        orient = ORIENTATIONS[seed % len(ORIENTATIONS)] if self.suite == "motion" else \
            ORIENTATIONS[(seed // len(GESTURE_NAMES) + seed) % len(ORIENTATIONS)]
        R0 = random_rotation(orient, rng)
        meta = {"orientation": orient, "hand_scale": round(scale, 4)}
        source_frame, gesture = None, None
        if self.suite == "motion":
            lo, hi = MOTION_RANGES[self.split]
            start = int(rng.integers(lo, max(hi - n, lo) + 1))
            source_frame = lo + _pingpong(np.arange(n) + (start - lo), hi - lo)
            data = rechain(self._motion[source_frame], self._lengths * scale)
            amp_t = np.array([0.04, 0.03, 0.06]) * rng.uniform(0.5, 1.0)
            amp_r = np.array([10.0, 15.0, 10.0]) * rng.uniform(0.5, 1.0)
        else:
            name = GESTURE_NAMES[seed % len(GESTURE_NAMES)]
            p = gesture_params(name, rng, jitter_deg=5.0)
            data = np.repeat(gesture_keypoints(p)[None] * scale, n, axis=0)
            gesture = [name] * n
            still = bool(rng.random() < 0.5)
            meta["held_still"] = still
            amp_t, amp_r = (np.array([0.002, 0.002, 0.002]), np.array([1.0, 1.0, 1.0])) if still else \
                (np.array([0.035, 0.025, 0.05]), np.array([8.0, 12.0, 8.0]))
        trans, wob = smooth_motion(n, rng, amp_t, amp_r)
        rot = wob @ R0
        pc = _palm_centre(data[n_empty if n_empty < n else 0])
        local = np.einsum("nij,nkj->nki", rot, data - pc) + trans[:, None]
        z = rng.uniform(0.5, 1.15)
        intr = self._render_intrinsics  # the right hand's scene is planned, a left one mirrored from it
        uv = np.array([intr.cx, intr.cy]) + rng.uniform(-1, 1, 2) * [110, 70]
        p0 = np.array([(uv[0] - intr.cx) / intr.fx * z, (uv[1] - intr.cy) / intr.fy * z, z])
        hand = slice(n_empty, n)
        p = self._placer.fit(local[hand] if n_empty < n else local, p0)
        kp = local + p
        walls = Primitives()
        wz = float(rng.uniform(1.5, 2.6))
        yaw = np.radians(rng.uniform(-20, 20))
        walls.quad((0.0, 0.0, wz), (4.0 * np.cos(yaw), 0.0, 4.0 * np.sin(yaw)), (0.0, 4.0, 0.0), LABEL_WALL)
        cname, hand_rgb, skin = self._hand_color(seed, rng)
        palette = {LABEL_HAND: hand_rgb, LABEL_ARM: skin, LABEL_WALL: _WALLS[int(rng.integers(len(_WALLS)))]}
        meta.update({"hand_color": cname, "layout": "free", "wall_z": round(wz, 3)})
        return self._finish(seed, n, kp, rot, n_empty, n_enter, HandGeometry().with_scale(scale), palette, walls,
                            meta, source_frame, gesture)

    def _finish(self, seed, n, kp, rot, n_empty, n_enter, geometry, palette, static, meta, source_frame=None,
                gesture=None, shoulder=None) -> Sequence:
        rendered = np.ones(n, dtype=bool)
        if n_empty + n_enter > 0 and n_empty < n:
            # a person's (right) hand comes in from their right, the image's left, a little from
            # below; a free hand slides in along its forearm
            direction = (-0.95, 0.3) if shoulder is not None else None
            s = self._placer.entry_shift(kp[min(n_empty + n_enter, n - 1)], direction)
            for j in range(min(n_empty + n_enter, n)):
                q = (j - n_empty + 1) / (n_enter + 1) if j >= n_empty else 0.0
                kp[j] = kp[j] + (1.0 - _smoothstep(q)) * s
            rendered[:n_empty] = False
        inv = self._placer.in_view(kp)
        visible = rendered & (inv >= MIN_IN_VIEW)
        entering = np.zeros(n, dtype=bool)
        entering[n_empty:n_empty + n_enter] = True
        return Sequence(seed, n, kp, rendered, visible, rot, geometry, palette, static, meta, source_frame, gesture,
                        shoulder, inv, entering)

    def _plan_scene(self, seed: int, rng) -> Sequence:
        n = self.frames
        layout = LAYOUTS[seed % len(LAYOUTS)]
        intr = self._render_intrinsics  # planned as the right hand's scene (side=left mirrors it)
        # The person: torso, neck, head; a wall behind, maybe a table in front.
        tz = float(rng.uniform(1.05, 1.55))
        half_h = intr.cy / intr.fy * tz
        trad = np.array([rng.uniform(0.19, 0.23), rng.uniform(0.30, 0.34), rng.uniform(0.11, 0.13)])
        hrad = np.array([0.08, 0.11, 0.095]) * rng.uniform(0.95, 1.05)
        ty = float(rng.uniform(0.02, 0.16))
        # the head must fit below the image's top edge
        ty = max(ty, -half_h + trad[1] + 0.05 + 2 * hrad[1] + 0.02)
        tx = float(rng.uniform(-0.12, 0.12)) * tz
        torso_c = np.array([tx, ty, tz])
        # their right shoulder (the image's left) and their left one
        shoulder_r = torso_c + [-trad[0] * 0.8, -trad[1] * 0.78, 0.0]
        shoulder_l = torso_c + [trad[0] * 0.8, -trad[1] * 0.78, 0.0]
        head_c = np.array([tx + rng.uniform(-0.02, 0.02), ty - trad[1] - 0.05 - hrad[1], tz - 0.02])
        head_R = Rotation.from_euler("yz", [rng.uniform(-15, 15), rng.uniform(-8, 8)], degrees=True).as_matrix()
        static = Primitives()
        wz = tz + float(rng.uniform(0.3, 0.9))
        static.quad((0.0, 0.0, wz), (4.0, 0.0, 0.0), (0.0, 4.0, 0.0), LABEL_WALL)
        static.ellipsoid(torso_c, trad, LABEL_BODY)
        # shoulders: a bar across the torso's top, so that the arms hang from a person's shoulders
        static.capsule(shoulder_r, shoulder_l, 0.06, LABEL_BODY)
        static.capsule(torso_c + [0, -trad[1] + 0.04, 0.0], head_c + [0, 0.07, 0.01], 0.055, LABEL_HEAD)
        static.ellipsoid(head_c, hrad, LABEL_HEAD, head_R)
        table = bool(rng.random() < 0.4)
        if table:
            ty_tab = ty + rng.uniform(0.15, 0.3)
            static.quad((tx, ty_tab, tz - 0.45), (0.7, 0.0, 0.0), (0.0, 0.0, 0.35), LABEL_TABLE)
        cname, hand_rgb, skin = self._hand_color(seed, rng)
        shirt = _SHIRTS[int(rng.integers(len(_SHIRTS)))]
        sleeves = bool(rng.random() < 0.3)
        arm_rgb = shirt if sleeves else skin
        palette = {LABEL_HAND: hand_rgb, LABEL_ARM: arm_rgb, LABEL_BODY: shirt, LABEL_HEAD: skin,
                   LABEL_WALL: _WALLS[int(rng.integers(len(_WALLS)))],
                   LABEL_TABLE: _TABLES[int(rng.integers(len(_TABLES)))],
                   LABEL_OTHER_HAND: hand_rgb, LABEL_OTHER_ARM: arm_rgb, LABEL_SLEEVE: shirt}
        meta = {"layout": layout, "hand_color": cname, "table": table, "sleeves": sleeves, "torso_z": round(tz, 3)}
        avoid = [(torso_c, trad), (head_c, hrad)]
        # The person's other (left) hand, relaxed, hanging at their side: lower in the image.
        if layout != "nohand" and rng.random() < 0.6:
            lp = gesture_params("relaxed", rng, jitter_deg=6.0)
            lscale = float(rng.uniform(0.9, 1.1))
            lkp = mirror(gesture_keypoints(lp)) * lscale
            tilt = Rotation.from_euler("xz", rng.uniform(-15, 15, 2), degrees=True).as_matrix()
            Rl = tilt @ _frame_from((-1, 0, 0), (0, 1, 0))  # hanging: fingers down, palm towards the body
            wrist = np.array([tx + trad[0] + 0.05, ty + rng.uniform(0.08, 0.16), tz - rng.uniform(0.0, 0.08)])
            lcam = (Rl @ lkp.T).T + wrist
            lg = HandGeometry().with_scale(lscale)
            hand_primitives(lcam, lg, LABEL_OTHER_HAND, LABEL_OTHER_ARM, static)
            static.capsule(forearm_end(lcam, lg), shoulder_l, 0.042, LABEL_SLEEVE)
            meta["second_hand"] = True
        else:
            meta["second_hand"] = False
        if layout == "nohand":
            kp = np.full((n, 21, 3), np.nan)
            meta["orientation"] = None
            seq = Sequence(seed, n, kp, np.zeros(n, bool), np.zeros(n, bool), np.full((n, 3, 3), np.nan),
                           HandGeometry(), palette, static, meta, None, None, None, np.zeros(n, dtype=int),
                           np.zeros(n, dtype=bool))
            return seq
        n_empty, n_enter = self._entry_counts(rng)
        scale = float(rng.uniform(0.85, 1.15))
        # Posture: slow blends between random gestures (hold 15-30 frames, move 12-20).
        params, names = [], []
        cur_name = GESTURE_NAMES[int(rng.integers(len(GESTURE_NAMES)))]
        cur = gesture_params(cur_name, rng, 5.0)
        while len(params) < n:
            for _ in range(int(rng.integers(15, 31))):
                params.append(cur)
                names.append(cur_name)
            nxt_name = GESTURE_NAMES[int(rng.integers(len(GESTURE_NAMES)))]
            nxt = gesture_params(nxt_name, rng, 5.0)
            k = int(rng.integers(12, 21))
            for i in range(k):
                s = _smoothstep((i + 1) / k)
                params.append((1 - s) * cur + s * nxt)
                names.append(f"{cur_name}->{nxt_name}")
            cur, cur_name = nxt, nxt_name
        data = np.stack([gesture_keypoints(q) for q in params[:n]]) * scale
        trans, wob = smooth_motion(n, rng, [0.03, 0.025, 0.04], [8.0, 12.0, 8.0])
        j0 = min(n_empty, n - 1)
        pc = _palm_centre(data[j0])
        if layout == "front":
            target = [tx + rng.uniform(-0.1, 0.1), ty + rng.uniform(-0.25, 0.05), tz - trad[2] - rng.uniform(0.25, 0.5)]
        elif layout == "side":
            target = [tx - trad[0] - rng.uniform(0.1, 0.2), ty + rng.uniform(-0.2, 0.1), tz - rng.uniform(0.1, 0.3)]
        else:  # near the face, beside it and a little in front
            target = [head_c[0] - rng.uniform(0.13, 0.2), head_c[1] + rng.uniform(-0.04, 0.06),
                      head_c[2] - rng.uniform(0.05, 0.15)]
        target = np.array(target, dtype=float)
        target[2] = float(np.clip(target[2], 0.5, 1.2))
        geometry = HandGeometry().with_scale(scale)
        shoulder = shoulder_r
        cover = (head_c, hrad) if layout == "face" else None
        orient, rot, kp = self._reach(rng, data, pc, trans, wob, j0, geometry, shoulder, target, avoid, cover)
        meta.update({"orientation": orient, "hand_scale": round(scale, 4)})
        return self._finish(seed, n, kp, rot, n_empty, n_enter, geometry, palette, static, meta, None, names[:n],
                            shoulder)

    def _reach(self, rng, data, pc, trans, wob, j0, geometry, shoulder, target, avoid, cover=None, tries: int = 160):
        """An orientation of the hand and an upper-arm direction such that the arm (upper arm
        ``UPPER_ARM`` long from ``shoulder``, the forearm, the hand) brings the palm centre nearest
        to ``target`` with the hand in view, in front of the body and head, and preferably not
        over the ellipsoid ``cover`` (the face: beside it rather than in front of it); returns
        (orientation name, (n, 3, 3) rotations, (n, 21, 3) camera-frame keypoints)."""
        sel = np.arange(j0, len(data), 3)
        best = None
        for _ in range(tries):
            orient = ("palm", "back", "side_thumb", "side_pinky", "palm", "fingers")[int(rng.integers(6))]
            R0 = random_rotation(orient, rng)
            u = rng.normal(size=3)
            u[1] = abs(u[1]) + 0.3  # the elbow below the shoulder, or level with it
            u[2] = -abs(u[2])  # and not behind the body
            u /= np.linalg.norm(u)
            rot = wob @ R0
            local = np.einsum("nij,nkj->nki", rot, data - pc) + trans[:, None]
            ref = local[j0]
            f = ref[0] - ref[9]
            f /= np.linalg.norm(f)
            elbow = shoulder + UPPER_ARM * u
            p = elbow - geometry.forearm_length * geometry.scale * f - ref[0]
            kp = local + p
            pts = kp[sel]
            pcen = _palm_centre(kp[j0])
            score = float(np.linalg.norm(pcen - target))
            zmin = float(pts[..., 2].min())
            palm_z = pts[:, _PALM_CENTRE_KP, 2].mean(axis=1)
            if zmin < MIN_KEYPOINT_Z or palm_z.min() < 0.5 or palm_z.max() > 1.2:
                score += 1.0
            if any(_inside_ellipsoid(pts, c, r, 0.015) for c, r in avoid):
                score += 0.5
            if (self._placer.in_view(pts) < 21).any():
                score += 0.5
            if cover is not None:  # the palm's centre in front of the face, as the camera sees it
                c, r = cover
                ray = pcen / pcen[2] * c[2]
                if np.sum(((ray - c)[:2] / np.asarray(r)[:2]) ** 2) < 1.0:
                    score += 0.1
            if best is None or score < best[0]:
                best = (score, orient, rot, kp)
        if best[0] > 0.4:
            log.debug("held-out scene: no arm pose reaches the target well (score %.2f)", best[0])
        return best[1], best[2], best[3]

    # ---- frames

    def __len__(self) -> int:
        return self.sequences * self.frames

    def _layer(self, k: int) -> Layer:
        if self._layer_cache is None or self._layer_cache[0] != k:
            self._layer_cache = (k, self.renderer.layer(self.plans[k].static))
        return self._layer_cache[1]

    def hand_primitives(self, i: int) -> Primitives:
        """The moving primitives of frame i (the hand, its forearm and upper arm)."""
        k, j = divmod(i, self.frames)
        seq = self.plans[k]
        prims = Primitives()
        if seq.rendered[j]:
            hand_primitives(seq.keypoints[j], seq.geometry, LABEL_HAND, LABEL_ARM, prims)
            if seq.shoulder is not None:
                prims.capsule(forearm_end(seq.keypoints[j], seq.geometry), seq.shoulder, 0.042, LABEL_SLEEVE)
        return prims

    def frame(self, i: int) -> Frame:
        if not 0 <= i < len(self):
            raise IndexError(f"held-out source has {len(self)} frames, asked for {i}")
        k, j = divmod(i, self.frames)
        seq = self.plans[k]
        rng = np.random.default_rng([_SUITE_CODE[self.suite], seq.seed, j, 1])
        r = self.renderer.render(self.hand_primitives(i), seq.palette, rng, self._layer(k))
        depth, color, label, raw = r.depth, r.color, r.label, r.raw
        keypoints, rotation = seq.keypoints[j].copy(), seq.rotation[j].copy()
        if self.side == "left":
            depth, color, label, raw = (np.ascontiguousarray(a[:, ::-1]) if a is not None else None
                                        for a in (depth, color, label, raw))
            keypoints[:, 0] *= -1.0
            # hand data frame -> camera for the mirrored hand, whose data frame is mirrored (y -> -y)
            rotation = _FLIP_X @ rotation @ _FLIP_Y
        hand_pixels = int(np.count_nonzero(label == LABEL_HAND))
        gt = GroundTruth(None, keypoints, bool(seq.visible[j]) and hand_pixels >= MIN_HAND_PIXELS)
        meta = {"suite": self.suite, "split": self.split, "sequence": k, "sequence_seed": seq.seed,
                "sequence_frame": j, "entering": bool(seq.entering[j]), "side": self.side,
                "in_view": int(seq.in_view[j]), "hand_pixels": hand_pixels, "rotation": rotation,
                "gesture": seq.gesture[j] if seq.gesture else None,
                "source_frame": int(seq.source_frame[j]) if seq.source_frame is not None else None,
                "label": label, "raw": raw, "disparity_ab": (self.renderer.noise.a, self.renderer.noise.b),
                **seq.meta}
        return Frame(i, depth, self.intrinsics, color, i * FRAME_PERIOD_NS, gt, meta)

    def __iter__(self) -> Iterator[Frame]:
        for i in range(len(self)):
            yield self.frame(i)


#: ``heldout[:...]`` options and their types
SPEC_OPTIONS = {"suite": str, "split": str, "sequences": int, "frames": int, "seed": int, "noise": bool,
                "color": str, "entry": bool, "side": str}


def open_heldout(spec: str, **overrides) -> HeldoutSource:
    """The ``heldout[:key=value,...]`` scheme (also ``heldout_motion``, ``heldout_gestures``,
    ``heldout_scenes``, whose name gives the suite) for ``tracker.sources.open_source``."""
    from tracker.sources.registry import parse_spec_options

    name = spec.partition(":")[0].strip()
    opts = parse_spec_options(spec, SPEC_OPTIONS)
    if name.startswith("heldout_"):
        suite = name[len("heldout_"):]
        if "suite" in opts and opts["suite"] != suite:
            raise InputError(f"source '{spec}': the name says suite {suite!r} but the options say {opts['suite']!r}")
        opts["suite"] = suite
    elif name != "heldout":
        raise InputError(f"source '{spec}': not a held-out spec (heldout[:...] or heldout_<suite>[:...])")
    opts.update(overrides)
    return HeldoutSource(**opts)


def _suite_options(suite: str, split: str, sequences: int | None = None, frames: int | None = None,
                   side: str = "right") -> dict:
    """``HeldoutSource``'s options for one suite (only those set), in the order its name lists them."""
    opts = {"suite": suite, "split": split}
    if sequences:
        opts["sequences"] = sequences
    if frames:
        opts["frames"] = frames
    if side != "right":
        opts["side"] = side
    return opts


def _source_name(opts: dict) -> str:
    """The source spec (``open_heldout``'s form) that the options make."""
    return "heldout:" + ",".join(f"{k}={v}" for k, v in opts.items())


def evaluate_suites(make_tracker, split: str = "dev", sequences: int | None = None, frames: int | None = None,
                    suites: tuple = ("motion", "gestures", "scenes"), progress=None, side: str = "right") -> dict:
    """Every held-out suite of ``split`` through ``make_tracker()`` (a fresh tracker per sequence;
    it must track ``side``, the hand the suites show): {suite: figures} as
    ``tracker.fit.evaluation.evaluate_sequences`` gives them."""
    from tracker.fit.evaluation import evaluate_sequences

    out = {}
    for suite in suites:
        opts = _suite_options(suite, split, sequences, frames, side)
        figures, _ = evaluate_sequences(HeldoutSource(**opts), make_tracker, progress)
        out[suite] = {"source": _source_name(opts), **figures}
    return out


def segmentation_suites(split: str = "dev", sequences: int | None = None, every: int = 1,
                        suites: tuple = ("motion", "gestures", "scenes"), segmenter=None,
                        side: str = "right", on_frame=None) -> dict:
    """Every held-out suite's frames of ``split`` (every ``every``-th of each sequence, the others
    not rendered) through a segmentation alone (``segmenter``; None: the tracker's default
    ``HandSegmenter``), judged by the renderer's labels: {suite: figures} as
    ``tracker.fit.evaluation.evaluate_segmentation`` gives them. ``side`` left: the suites
    mirrored. ``on_frame(suite, frame, segmentation, palm_mm)``: as ``evaluate_segmentation``'s."""
    from tracker.fit.evaluation import evaluate_segmentation
    from tracker.fit.segmentation import HandSegmenter

    if not isinstance(every, int) or isinstance(every, bool) or every < 1:
        raise InputError(f"segmentation_suites: every must be a whole number of frames, 1 or more, got {every!r}")
    segmenter = segmenter or HandSegmenter()
    out = {}
    for suite in suites:
        opts = _suite_options(suite, split, sequences, side=side)
        src = HeldoutSource(**opts)
        frames = (src.frame(i) for i in range(len(src)) if i % src.frames % every == 0)
        each = None if on_frame is None else (lambda fr, seg, mm, suite=suite: on_frame(suite, fr, seg, mm))
        figures = evaluate_segmentation(frames, segmenter, LABEL_NAMES, LABEL_HAND, on_frame=each)
        out[suite] = {"source": _source_name(opts), "every": every, **figures}
    return out
