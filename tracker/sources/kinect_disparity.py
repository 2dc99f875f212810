"""Kinect v1 raw disparity ↔ depth: the sensor's 11-bit values and Burrus' calibration.

The Kinect v1 measures disparity d (11-bit integer, 2047 = no data); depth in metres is
z = 1 / (a·d + b) with a < 0. Used by the live driver, by recordings of raw disparity and by the
synthetic sensor model (``tracker.sim.kinect_noise``), which adds noise and dropouts on top.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

RAW_INVALID = 2047


@dataclass(frozen=True)
class DisparityModel:
    a: float = -0.0030711016  # 1/m per disparity unit
    b: float = 3.3309495161  # 1/m

    def depth_to_raw(self, z: np.ndarray) -> np.ndarray:
        """Continuous disparity of depth z (metres)."""
        return (1.0 / z - self.b) / self.a

    def raw_to_depth(self, raw: np.ndarray) -> np.ndarray:
        """Depth in metres of raw 11-bit disparity values; 0 where raw is 2047 or out of range."""
        raw = np.asarray(raw, dtype=np.float64)
        with np.errstate(divide="ignore"):
            z = 1.0 / (self.a * raw + self.b)
        bad = (raw >= RAW_INVALID) | ~np.isfinite(z) | (z <= 0)
        return np.where(bad, 0.0, z)

    def quantisation_step(self, z: float) -> float:
        """Depth difference (metres) between adjacent disparity levels at depth z."""
        return abs(self.a) * z * z
