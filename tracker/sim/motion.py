"""Hand motion for synthetic sessions: scripted grasps and gestures, real human motion, hand exits.

A motion is a (n, 28) array of θ at 30 Hz plus a per-frame visibility flag (the hand leaves the
view and comes back). Postures are given by name in degrees; the global pose moves the hand in
front of the camera (palm towards it, fingers up) with a slow drift and wrist rotation.
"""
from __future__ import annotations

import hashlib
import logging
from pathlib import Path
from typing import NamedTuple

import numpy as np

from tracker.model.hand_model import N_PARAMS, N_POSE, HandModel, posture_index
from tracker.model.postures import GESTURES
from tracker.paths import cache_dir, shared_path
from tracker.model.rotations import exp_so3, log_so3, rot_x

log = logging.getLogger(__name__)

REAL_MOTION_PATH = shared_path("data", "postures", "mediapipe_right_hand_621.npy")


class Motion(NamedTuple):
    theta: np.ndarray  # (n, 28)
    visible: np.ndarray  # (n,) bool: the hand is in the scene
    segment: list  # (n,) name of the part of the motion each frame belongs to


def base_orientation(side: str = "right") -> np.ndarray:
    """Root rotation with the palm towards the camera and the fingers pointing up (camera frame)."""
    # columns: hand x (distal) = -y_cam (up), hand y (radial) = +x_cam, hand z (dorsal) = +z_cam (away)
    R = np.stack([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]], axis=1)
    # A left hand is the model's mirror image (y → -y in the hand frame): the same rotation
    # shows its palm to the camera with the thumb on the image's left.
    # Fingers tilted 30 degrees towards the camera: the elbow lies further away (a reach forward).
    return rot_x(np.radians(30.0)) @ R


def global_path(n: int, rng: np.random.Generator, center=(0.0, 0.0, 0.72), side: str = "right",
                amplitude: float = 1.0) -> np.ndarray:
    """(n, 6) smooth global pose: translation drift (metres) and a wobbling wrist rotation."""
    t = np.arange(n) / 30.0
    ph = rng.uniform(0, 2 * np.pi, 6)
    fr = rng.uniform(0.08, 0.25, 6)
    out = np.zeros((n, 6))
    amp_t = np.array([0.06, 0.04, 0.08]) * amplitude
    amp_r = np.radians([12.0, 25.0, 15.0]) * amplitude  # pitch, roll, yaw about the camera's axes
    R0 = base_orientation(side)
    for i in range(n):
        out[i, 0:3] = np.asarray(center) + amp_t * np.sin(2 * np.pi * fr[:3] * t[i] + ph[:3])
        wob = amp_r * np.sin(2 * np.pi * fr[3:] * t[i] + ph[3:])
        out[i, 3:6] = log_so3(exp_so3(wob) @ R0)
    return out


def scripted_postures(n: int, rng: np.random.Generator, hold: int = 12, move: int = 18) -> np.ndarray:
    """(n, 22) postures moving smoothly between randomly ordered gestures (smoothstep blends)."""
    names = list(GESTURES)
    out = np.zeros((n, 22))
    cur = GESTURES["open"]
    i = 0
    while i < n:
        nxt = GESTURES[names[int(rng.integers(len(names)))]]
        for k in range(move):
            if i >= n:
                break
            s = (k + 1) / move
            s = s * s * (3 - 2 * s)
            out[i] = (1 - s) * cur + s * nxt
            i += 1
        for _ in range(hold):
            if i >= n:
                break
            out[i] = nxt
            i += 1
        cur = nxt
    return out


def real_postures(path: str | Path | None = None) -> np.ndarray:
    """(n, 22) postures fitted by IK to a real keypoint sequence (n, 21, 3), cached on disk.

    Default: the MediaPipe right-hand motion in ``../shared/data/postures`` (621 frames).
    """
    from tracker.fit.keypoint_fit import fit_keypoints

    path = Path(path) if path else REAL_MOTION_PATH
    if not path.is_file():
        raise FileNotFoundError(f"real hand motion file not found: {path}")
    blob = path.read_bytes()
    key = hashlib.sha1(blob + b"fit-v3").hexdigest()[:16]
    cache = cache_dir() / f"postures-{key}.npy"
    if cache.is_file():
        try:
            return np.load(cache)
        except (OSError, ValueError):
            log.warning("ignoring unreadable cache %s", cache)
    try:
        kp = np.load(path)
    except (OSError, ValueError) as e:
        raise ValueError(f"{path}: not a readable NPY array of keypoints ({e})") from e
    from scipy.ndimage import gaussian_filter1d

    # MediaPipe keypoints carry per-frame detection jitter (jumps of several cm): a light temporal
    # smoothing (Gaussian, sigma 1 frame) removes it and keeps the motion.
    kp = gaussian_filter1d(np.asarray(kp, dtype=float), 1.0, axis=0, mode="nearest")
    fit = fit_keypoints(kp)
    post = fit.theta[:, N_POSE:]
    try:
        cache.parent.mkdir(parents=True, exist_ok=True)
        np.save(cache, post)
    except OSError:
        pass
    return post


def real_motion_available() -> bool:
    return REAL_MOTION_PATH.is_file()


def make_motion(n: int, seed: int = 0, kind: str = "mixed", side: str = "right",
                exit_every: int = 0, exit_frames: int = 10, model: HandModel | None = None) -> Motion:
    """A synthetic session of n frames.

    ``kind``: "gestures" (scripted), "real" (the real human motion, looped), "mixed" (gestures
    first, then the real motion; falls back to gestures when the real data is absent).
    ``exit_every``: every so many frames the hand leaves the view for ``exit_frames`` frames.
    """
    rng = np.random.default_rng(seed)
    model = model or HandModel(side=side)
    if kind not in ("gestures", "real", "mixed"):
        raise ValueError(f"motion kind must be gestures, real or mixed, got {kind!r}")
    seg = []
    if kind == "gestures" or (kind == "mixed" and not real_motion_available()):
        if kind == "mixed":
            log.warning("real motion data not found at %s: using scripted gestures only", REAL_MOTION_PATH)
        post = scripted_postures(n, rng)
        seg = ["gestures"] * n
    elif kind == "real":
        real = real_postures()
        post = real[np.arange(n) % len(real)]
        seg = ["real"] * n
    else:
        real = real_postures()
        n_g = min(n // 3, 150)
        g = scripted_postures(n_g, rng)
        # Blend from the last gesture into the first real posture over 15 frames.
        r = real[np.arange(n - n_g) % len(real)]
        k = min(15, len(r))
        w = np.linspace(0, 1, k)[:, None] if n_g else np.ones((k, 1))
        if n_g:
            r[:k] = (1 - w) * g[-1] + w * r[:k]
        post = np.concatenate([g, r])
        seg = ["gestures"] * n_g + ["real"] * (n - n_g)
    theta = np.zeros((n, N_PARAMS))
    theta[:, :N_POSE] = global_path(n, rng, side=side)
    theta[:, N_POSE:] = post
    theta = np.clip(theta, model.lower, model.upper)
    visible = np.ones(n, dtype=bool)
    if exit_every > 0:
        for start in range(exit_every, n, exit_every):
            visible[start:start + exit_frames] = False
            for j in range(start, min(start + exit_frames, n)):
                seg[j] = "away"
    return Motion(theta, visible, seg)


__all__ = ["Motion", "make_motion", "real_postures", "global_path", "base_orientation",
           "scripted_postures", "real_motion_available", "posture_index"]
