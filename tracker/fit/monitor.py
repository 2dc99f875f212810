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
    within a small window lies more than ``margin`` behind the sample, or nothing is seen at all}."""
    P, owner = finger_samples(keypoints, config.samples)
    z = P[:, 2]
    ok = z > 0.05
    u = np.full(len(P), -1, dtype=int)
    v = np.full(len(P), -1, dtype=int)
    u[ok] = np.rint(P[ok, 0] / z[ok] * intr.fx + intr.cx).astype(int)
    v[ok] = np.rint(P[ok, 1] / z[ok] * intr.fy + intr.cy).astype(int)
    H, W = depth.shape
    w = config.window_px
    inside = ok & (u >= w) & (u < W - w) & (v >= w) & (v < H - w)
    out = {}
    free = np.zeros(len(P), dtype=bool)
    for k in np.nonzero(inside)[0]:
        win = depth[v[k] - w:v[k] + w + 1, u[k] - w:u[k] + w + 1]
        seen = win[win > 0]
        free[k] = seen.size == 0 or float(seen.min()) > z[k] + config.margin
    for fi, f in enumerate(FINGERS):
        m = inside & (owner == fi)
        out[f] = float(free[m].mean()) if m.any() else 0.0
    return out


def fingers_in_free_space(keypoints: np.ndarray, depth: np.ndarray, intr,
                          config: FreeSpaceConfig = FreeSpaceConfig()) -> list[str]:
    """The fingers that the fit puts where the depth image shows none."""
    return [f for f, x in free_space(keypoints, depth, intr, config).items() if x > config.fraction]
