"""Pinhole camera intrinsics and the depth ↔ point conversions (OpenCV frame: x right, y down, z forward)."""
from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

from tracker.errors import InputError


@dataclass(frozen=True)
class Intrinsics:
    """Pinhole intrinsics in pixels for an image of ``width`` x ``height``."""

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float

    def __post_init__(self) -> None:
        for name in ("width", "height", "fx", "fy"):
            v = getattr(self, name)
            if not (np.isfinite(v) and v > 0):
                raise InputError(f"camera intrinsics: '{name}' must be a positive number, got {v!r}")
        for name in ("cx", "cy"):
            if not np.isfinite(getattr(self, name)):
                raise InputError(f"camera intrinsics: '{name}' must be a finite number")

    @property
    def K(self) -> np.ndarray:
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    def to_dict(self) -> dict:
        return asdict(self)

    def project(self, points: np.ndarray) -> np.ndarray:
        """Pixel coordinates (N, 2) (u right, v down) of camera-frame points (N, 3), metres."""
        p = np.asarray(points, dtype=float)
        z = p[:, 2]
        return np.stack([self.fx * p[:, 0] / z + self.cx, self.fy * p[:, 1] / z + self.cy], axis=1)

    def ray_grid(self) -> tuple[np.ndarray, np.ndarray]:
        """Per-pixel x/z and y/z factors (H, W), so that a pixel at depth z is (z·rx, z·ry, z)."""
        u = (np.arange(self.width, dtype=np.float32) - self.cx) / self.fx
        v = (np.arange(self.height, dtype=np.float32) - self.cy) / self.fy
        return np.broadcast_to(u[None, :], (self.height, self.width)), np.broadcast_to(v[:, None], (self.height, self.width))


#: Kinect v1 depth camera (640x480, the OpenNI default focal length), to which colour is registered.
KINECT_V1 = Intrinsics(width=640, height=480, fx=575.8157, fy=575.8157, cx=319.5, cy=239.5)


def depth_to_points(depth_m: np.ndarray, intr: Intrinsics, mask: np.ndarray | None = None) -> np.ndarray:
    """Back-project a depth image (H, W) in metres (0 = no measurement) to camera-frame points (N, 3).

    Only pixels with a finite, positive depth (and inside ``mask`` when given) are returned, in
    row-major pixel order.
    """
    valid = np.isfinite(depth_m) & (depth_m > 0)
    if mask is not None:
        valid &= mask
    vs, us = np.nonzero(valid)
    z = depth_m[vs, us].astype(np.float64)
    x = (us - intr.cx) / intr.fx * z
    y = (vs - intr.cy) / intr.fy * z
    return np.stack([x, y, z], axis=1)
