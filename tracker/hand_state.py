"""The tracker's per-frame output (DESIGN.md hand-state contract)."""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

STATUSES = ("tracking", "lost", "init")


def drives_robot(status: str | None) -> bool:
    """Whether a hand state of this status may move a robot: only ``tracking``. An ``init`` state is
    a cold start's first fit, not yet confirmed by a tracked frame (on held-out gestures some are
    50-80 mm off), and ``lost`` has no pose; for both the robot holds its last command."""
    return status == "tracking"


@dataclass
class HandState:
    """One frame's estimate. ``keypoints_m`` (21, 3) in the source's camera frame, metres;
    ``theta`` (28); ``alpha`` (6 + l) in PC-space modes; ``residual_mm`` the RMS distance of the
    target points to the model surface; ``ms`` time per stage in milliseconds. With no estimate
    (no hand seen yet) keypoints, theta and residual are None."""

    frame: int
    t_ns: int
    status: str
    keypoints_m: np.ndarray | None
    theta: np.ndarray | None
    alpha: np.ndarray | None = None
    residual_mm: float | None = None
    iterations: int = 0
    ms: dict = field(default_factory=dict)
    reason: str = ""
    points: int = 0
    scale: float = 1.0

    def __post_init__(self) -> None:
        if self.status not in STATUSES:
            raise ValueError(f"status must be one of {STATUSES}, got {self.status!r}")

    def to_json(self) -> dict:
        def arr(a, nd):
            return None if a is None else np.round(np.asarray(a, dtype=float), nd).tolist()

        out = {"frame": int(self.frame), "t_ns": int(self.t_ns), "status": self.status,
               "keypoints_m": arr(self.keypoints_m, 6), "theta": arr(self.theta, 6), "alpha": arr(self.alpha, 6),
               "residual_mm": None if self.residual_mm is None else round(float(self.residual_mm), 3),
               "iterations": int(self.iterations), "ms": {k: round(float(v), 3) for k, v in self.ms.items()}}
        if self.reason:
            out["reason"] = self.reason
        out["points"] = int(self.points)
        out["scale"] = round(float(self.scale), 5)
        return out
