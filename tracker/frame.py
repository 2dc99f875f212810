"""The frame type that every source yields and the tracker consumes: depth (metres), registered
colour, capture time, and the ground truth of synthetic frames."""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Iterator, Protocol

import numpy as np

from tracker.camera import Intrinsics
from tracker.errors import FrameError

FRAME_PERIOD_NS = 33_333_333  # 30 Hz


@dataclass
class GroundTruth:
    """Known hand state of a synthetic frame: θ (28) and the 21 keypoints (camera frame, metres)."""

    theta: np.ndarray
    keypoints_m: np.ndarray
    visible: bool = True


@dataclass
class Frame:
    """One depth frame: ``depth`` (H, W) float32 metres, 0 = no measurement; ``color`` (H, W, 3) uint8
    registered to depth, or None; ``t_ns`` the capture time in integer nanoseconds on the source's
    own clock (a camera's clock unwrapped to 64 bits, a recording's time, i·period when synthetic).

    For latency from capture: ``host_capture_ns`` is the capture time on this host's wall clock
    (``time.time_ns()``), and ``clock`` says what it is: ``"camera"`` (the device's own timestamp
    mapped onto the host clock), ``"host_receive"`` (the host's time of receipt: the sensor gives no
    usable clock) or ``""`` (unknown: 0). ``arrival_ns`` (host wall clock) is when the frame
    reached the process that consumes it; 0 until then."""

    index: int
    depth: np.ndarray
    intrinsics: Intrinsics
    color: np.ndarray | None = None
    t_ns: int = 0
    groundtruth: GroundTruth | None = None
    meta: dict = field(default_factory=dict)
    host_capture_ns: int = 0
    clock: str = ""
    arrival_ns: int = 0

    def __post_init__(self) -> None:
        d = np.asarray(self.depth)
        if d.ndim != 2:
            raise FrameError(f"frame {self.index}: depth must be a 2-D image, got shape {d.shape}")
        if not np.issubdtype(d.dtype, np.floating):
            raise FrameError(f"frame {self.index}: depth must be float metres, got dtype {d.dtype}")
        if d.shape != (self.intrinsics.height, self.intrinsics.width):
            raise FrameError(f"frame {self.index}: depth is {d.shape[1]}x{d.shape[0]} but the camera says "
                             f"{self.intrinsics.width}x{self.intrinsics.height}")
        bad = ~np.isfinite(d) | (d < 0)
        if bad.any():  # NaN, inf or negative depth means "no measurement", as 0 does
            d = np.where(bad, 0.0, d)
            self.meta["invalid_depth_pixels"] = int(bad.sum())
        self.depth = d.astype(np.float32, copy=False)
        if self.color is not None:
            c = np.asarray(self.color)
            if c.shape != d.shape + (3,) or c.dtype != np.uint8:
                raise FrameError(f"frame {self.index}: colour must be uint8 {d.shape + (3,)}, got {c.dtype} {c.shape}")

    @property
    def valid_pixels(self) -> int:
        return int(np.count_nonzero(self.depth))


class FrameSource(Protocol):
    """Anything that yields frames; ``intrinsics`` is the depth camera's."""

    intrinsics: Intrinsics

    def __iter__(self) -> Iterator[Frame]: ...
