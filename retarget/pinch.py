"""Human pinch postures and how close a robot hand's fingertips come in them.

``human_pinch(finger, gap)``: the human hand model's posture (θ, 28) with its thumb tip ``gap``
metres from the tip of ``finger`` (index, middle, ring or pinky), found from the "pinch" gesture by
moving only the thumb and that finger (bounded least squares, near the gesture). Used by the pinch
benchmark (benchmarks/retarget.py), the tests and ``teleop hands check``.
"""
from __future__ import annotations

import numpy as np

from tracker.model.hand_model import FINGERS, N_PARAMS, N_POSE, HandModel
from tracker.model.postures import GESTURES

from .calibration import HUMAN_TIP


def _finger_params(finger: str) -> list[int]:
    i = FINGERS.index(finger)
    return [N_POSE + 2 + 4 * i + k for k in range(4)]


def human_pinch(finger: str, gap: float = 0.005, model: HandModel | None = None) -> np.ndarray:
    from scipy.optimize import least_squares

    model = model or HandModel()
    if finger == "thumb" or finger not in FINGERS:
        raise ValueError(f"a pinch is the thumb against index, middle, ring or pinky, got {finger!r}")
    theta = np.zeros(N_PARAMS)
    theta[N_POSE:] = GESTURES["pinch"]
    free = _finger_params("thumb") + _finger_params(finger)
    x0 = theta[free].copy()
    lo, hi = model.lower[free], model.upper[free]
    x0 = np.clip(x0, lo, hi)

    def res(x):
        th = theta.copy()
        th[free] = x
        kp = model.keypoints(th)
        d = np.linalg.norm(kp[4] - kp[HUMAN_TIP[finger]])
        return np.concatenate([[(d - gap) * 100.0], 0.05 * (x - x0)])

    sol = least_squares(res, x0, bounds=(lo, hi), xtol=1e-10, ftol=1e-10)
    theta[free] = sol.x
    return theta


def tip_gaps(robot_tips: np.ndarray, human_fingers: list[str]) -> dict[str, float]:
    """Robot thumb tip to each other fingertip (m), by the human finger it follows."""
    t = human_fingers.index("thumb")
    return {h: float(np.linalg.norm(robot_tips[t] - robot_tips[i])) for i, h in enumerate(human_fingers) if i != t}
