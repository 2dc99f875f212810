"""Fit the hand model's angles to 21 keypoints (MediaPipe order) by damped Gauss-Newton.

Used to turn real human motion given as keypoint sequences (e.g. MediaPipe output in a wrist frame)
into posture parameter sequences θ for the synthetic renderer and for synergy fitting.
"""
from __future__ import annotations

import logging
from typing import NamedTuple

import numpy as np

from tracker.model.hand_model import N_PARAMS, N_POSE, HandModel, HandShape
from tracker.model.rotations import log_so3

log = logging.getLogger(__name__)


class KeypointFit(NamedTuple):
    theta: np.ndarray  # (n, 28)
    rms_mm: np.ndarray  # (n,) RMS keypoint distance after the fit, millimetres
    scale: float  # the model scale used for the fit


def _palm_frame(kp: np.ndarray) -> np.ndarray:
    """Rotation (3x3, columns x distal, y radial, z dorsal) of a right hand's palm from its keypoints."""
    x = kp[9] - kp[0]
    x /= np.linalg.norm(x)
    across = kp[5] - kp[17]  # pinky MCP → index MCP: radial
    z = np.cross(x, across)
    z /= np.linalg.norm(z)
    y = np.cross(z, x)
    return np.stack([x, y, z], axis=1)


def fit_keypoints(targets: np.ndarray, shape: HandShape | None = None, side: str = "right",
                  iterations: int = 30, damping: float = 1e-3, fit_wrist: bool = False,
                  fit_scale: bool = True, temporal: float = 3e-4) -> KeypointFit:
    """Fit θ to each frame of ``targets`` (n, 21, 3), metres, warm-starting from the previous frame.

    Translation is fitted too; the wrist's two DoF are held at zero unless ``fit_wrist`` (keypoints
    alone do not see the forearm). With ``fit_scale`` the model is first scaled so that its palm
    length (wrist → middle MCP) matches the data's median. ``temporal`` (m² per rad²) penalises
    posture change from the previous frame, so that the fit follows the motion instead of jumping
    between the equally good solutions a skeleton of other proportions allows.
    """
    targets = np.asarray(targets, dtype=float)
    if targets.ndim != 3 or targets.shape[1:] != (21, 3):
        raise ValueError(f"keypoint targets must have shape (n, 21, 3), got {targets.shape}")
    if not np.all(np.isfinite(targets)):
        raise ValueError("keypoint targets hold NaN or inf")
    shape = shape or HandShape()
    model = HandModel(shape, side)
    scale = 1.0
    if fit_scale:
        data_palm = float(np.median(np.linalg.norm(targets[:, 9] - targets[:, 0], axis=1)))
        model_palm = float(np.linalg.norm(model.keypoints(np.zeros(N_PARAMS))[9]))
        scale = data_palm / model_palm
        from dataclasses import replace

        model = HandModel(replace(shape, scale=shape.scale * scale), side)
    free = np.ones(N_PARAMS, dtype=bool)
    if not fit_wrist:
        free[N_POSE:N_POSE + 2] = False
    idx = np.nonzero(free)[0]
    thetas = np.zeros((len(targets), N_PARAMS))
    rms = np.zeros(len(targets))
    theta = np.zeros(N_PARAMS)
    mirror = model.mirror
    prev = theta.copy()
    for i, kp in enumerate(targets):
        prev = theta.copy()
        if i == 0:
            Rp = _palm_frame(kp @ mirror) if side == "left" else _palm_frame(kp)
            theta[0:3] = kp[0]
            theta[3:6] = log_so3(Rp)
        lam = damping
        err_prev = None
        for _ in range(iterations):
            pose = model.forward(theta)
            r = (kp - model.keypoints(pose)).ravel()
            e = float(r @ r) + (float(temporal * np.sum((theta[N_POSE:] - prev[N_POSE:]) ** 2)) if i else 0.0)
            if err_prev is not None and e > err_prev:
                theta = theta_prev
                lam *= 10.0
                if lam > 1e3:
                    break
                pose = model.forward(theta)
                r = (kp - model.keypoints(pose)).ravel()
                e = err_prev
            else:
                lam = max(lam * 0.5, 1e-6)
            J = model.jacobian(pose, model.keypoint_bones, model.keypoint_local).reshape(63, N_PARAMS)[:, idx]
            A = J.T @ J
            g = J.T @ r
            if i:  # temporal rows: sqrt(temporal) (θ_prev - θ) on the posture
                post = idx >= N_POSE
                A[np.diag_indices_from(A)] += np.where(post, temporal, 0.0)
                g += np.where(post, temporal * (prev[idx] - theta[idx]), 0.0)
            A[np.diag_indices_from(A)] += lam + 1e-6
            step = np.linalg.solve(A, g)
            theta_prev = theta.copy()
            err_prev = e
            theta = theta.copy()
            theta[idx] += step
            theta = model.clamp(theta)
            if np.linalg.norm(step) < 1e-7:
                break
        pose = model.forward(theta)
        res = kp - model.keypoints(pose)
        thetas[i] = theta
        rms[i] = 1000.0 * float(np.sqrt(np.mean(np.sum(res ** 2, axis=1))))
    log.info("keypoint fit: %d frames, RMS %.1f mm median, scale %.3f", len(targets), np.median(rms), scale)
    return KeypointFit(thetas, rms, scale)
