"""Checks of a fit against the frame that the fit itself does not optimise: whether the model puts a
finger where the depth image shows nothing (free space in front of what the camera sees).

The data term only pulls model points towards data points, and the silhouette term only sees the
hand's own mask: a fit with the fingers one slot off (the model's pinky beside the hand, the data's
index finger unexplained) can leave a small residual. The camera, though, sees *through* the place
where the model's extra finger is: the depth there lies behind it, or there is none. This is the
model-to-data half of htrack's tracking-failure test, on the raw depth image.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numba import njit

from tracker.model.hand_model import FINGERS

#: MediaPipe keypoints of each finger, from its base joint to its tip
FINGER_CHAINS = {"thumb": (1, 2, 3, 4), "index": (5, 6, 7, 8), "middle": (9, 10, 11, 12), "ring": (13, 14, 15, 16),
                 "pinky": (17, 18, 19, 20)}


@dataclass(frozen=True)
class FreeSpaceConfig:
    margin: float = 0.025  # metres: the depth seen more than this behind a finger's axis is free space
    window_px: int = 2  # half-size of the pixel window searched for the nearest surface (edge tolerance)
    fraction: float = 0.6  # a finger with more of its samples in free space is not there
    samples: tuple = (0.5, 1.0)  # along each of the finger's three segments (0: its base joint)


_CHAIN = np.array([FINGER_CHAINS[f] for f in FINGERS], dtype=np.int64)  # (5, 4)


@njit(cache=True, nogil=True)
def _free_space(kp, chain, samples, depth, fx, fy, cx, cy, w, margin, out):
    """Per finger: the fraction of its samples (in the image) in free space (``free_space``)."""
    H, W = depth.shape
    for f in range(chain.shape[0]):
        seen_n = 0
        free_n = 0
        for j in range(chain.shape[1] - 1):
            a, b = chain[f, j], chain[f, j + 1]
            for s in samples:
                x = kp[a, 0] + s * (kp[b, 0] - kp[a, 0])
                y = kp[a, 1] + s * (kp[b, 1] - kp[a, 1])
                z = kp[a, 2] + s * (kp[b, 2] - kp[a, 2])
                if z <= 0.05:
                    continue
                u = int(np.rint(x / z * fx + cx))
                v = int(np.rint(y / z * fy + cy))
                if u < w or u >= W - w or v < w or v >= H - w:
                    continue
                seen_n += 1
                nearest = np.inf
                for vv in range(v - w, v + w + 1):
                    for uu in range(u - w, u + w + 1):
                        d = depth[vv, uu]
                        if d > 0 and d < nearest:
                            nearest = d
                if nearest > z + margin:  # nothing seen near, or only what lies behind the finger
                    free_n += 1
        out[f] = free_n / seen_n if seen_n > 0 else 0.0


def finger_samples(keypoints: np.ndarray, samples: tuple = (0.5, 1.0)) -> tuple[np.ndarray, np.ndarray]:
    """Points along each finger's three segments (base → tip), camera frame, and their finger index."""
    pts, owner = [], []
    for fi, f in enumerate(FINGERS):
        chain = FINGER_CHAINS[f]
        for a, b in zip(chain[:-1], chain[1:]):
            for s in samples:
                pts.append(keypoints[a] + s * (keypoints[b] - keypoints[a]))
                owner.append(fi)
    return np.asarray(pts), np.asarray(owner)


def free_space(keypoints: np.ndarray, depth: np.ndarray, intr, config: FreeSpaceConfig = FreeSpaceConfig()) -> dict:
    """{finger: fraction of its samples (in the image) where the nearest surface the camera sees
    within a small window lies more than ``margin`` behind the sample, or nothing is seen at all}
    (samples: ``finger_samples``; one compiled pass)."""
    out = np.zeros(len(FINGERS))
    _free_space(np.ascontiguousarray(keypoints, dtype=np.float64), _CHAIN, np.asarray(config.samples, dtype=np.float64),
                depth, float(intr.fx), float(intr.fy), float(intr.cx), float(intr.cy), int(config.window_px),
                float(config.margin), out)
    return {f: float(x) for f, x in zip(FINGERS, out)}


def fingers_in_free_space(keypoints: np.ndarray, depth: np.ndarray, intr,
                          config: FreeSpaceConfig = FreeSpaceConfig()) -> list[str]:
    """The fingers that the fit puts where the depth image shows none."""
    return [f for f, x in free_space(keypoints, depth, intr, config).items() if x > config.fraction]
