"""The synthetic Kinect as a frame source: rendered frames of a scripted or real motion, with ground truth."""
from __future__ import annotations

from dataclasses import dataclass
from typing import Iterator

import numpy as np

from tracker.camera import KINECT_V1, Intrinsics
from tracker.errors import InputError
from tracker.frame import FRAME_PERIOD_NS, Frame, GroundTruth
from tracker.model.hand_model import HandModel, HandShape
from tracker.sim.kinect_noise import KinectNoiseModel
from tracker.sim.motion import make_motion
from tracker.sim.render import SyntheticKinect

#: Incomplete-data scenarios of the synthetic source: (bones without depth, bones merged).
_RING, _PINKY = (11, 12, 13), (14, 15, 16)
INCOMPLETE = {"none": ((), ()), "occlude_ring_pinky": (_RING + _PINKY, ()), "occlude_pinky": (_PINKY, ()),
              "merge_ring_pinky": ((), _RING + _PINKY)}

#: The rendered hand of the synthetic benchmark: another size and proportion than the tracker's default.
RENDER_SHAPE = HandShape().variant(scale=1.05, length_factors={"index": 1.04, "pinky": 0.95, "thumb": 1.03},
                                   width_factor=1.08, splay_offset_deg=3.0)


@dataclass
class SyntheticSource:
    """Synthetic Kinect v1 frames of a moving hand, with ground truth.

    Spec: ``synthetic[:key=value,...]`` with keys frames (n), seed, motion (gestures|real|mixed),
    side (right|left), noise (1|0), exit_every (frames; 0: the hand never leaves), exit_frames,
    shape (render|default: the rendered hand's shape).
    """

    frames: int = 300
    seed: int = 0
    motion: str = "mixed"
    side: str = "right"
    noise: bool = True
    exit_every: int = 0
    exit_frames: int = 10
    shape: str = "render"
    incomplete: str = "none"  # none | occlude_ring_pinky | occlude_pinky | merge_ring_pinky
    intrinsics: Intrinsics = KINECT_V1

    def __post_init__(self) -> None:
        if self.frames < 1:
            raise InputError(f"synthetic source: frames must be >= 1, got {self.frames}")
        if self.incomplete not in INCOMPLETE:
            raise InputError(f"synthetic source: incomplete must be one of {', '.join(INCOMPLETE)}, got {self.incomplete!r}")
        if self.shape not in ("render", "default"):
            raise InputError(f"synthetic source: shape must be render or default, got {self.shape!r}")
        shape = RENDER_SHAPE if self.shape == "render" else HandShape()
        self.model = HandModel(shape, self.side)
        self.renderer = SyntheticKinect(self.model, self.intrinsics, KinectNoiseModel(enabled=bool(self.noise)))
        self.motion_data = make_motion(self.frames, self.seed, self.motion, self.side, self.exit_every,
                                       self.exit_frames, self.model)

    def __len__(self) -> int:
        return self.frames

    def frame(self, i: int) -> Frame:
        rng = np.random.default_rng([self.seed, i])
        th = self.motion_data.theta[i]
        vis = bool(self.motion_data.visible[i])
        occlude, merge = INCOMPLETE[self.incomplete]
        r = self.renderer.render(th if vis else None, rng, occlude, merge)
        gt = GroundTruth(th.copy(), self.model.keypoints(th), vis)
        return Frame(i, r.depth, self.intrinsics, r.color, i * FRAME_PERIOD_NS, gt,
                     {"segment": self.motion_data.segment[i], "raw": r.raw,
                      "disparity_ab": (self.renderer.noise.a, self.renderer.noise.b)})

    def __iter__(self) -> Iterator[Frame]:
        for i in range(self.frames):
            yield self.frame(i)


#: ``synthetic[:...]`` options and their types
SPEC_OPTIONS = {"frames": int, "seed": int, "motion": str, "side": str, "noise": bool,
                "exit_every": int, "exit_frames": int, "shape": str, "incomplete": str}


def open_synthetic(spec: str, **overrides) -> SyntheticSource:
    """The ``synthetic[:key=value,...]`` scheme of ``tracker.sources.open_source``."""
    from tracker.sources.registry import parse_spec_options

    opts = parse_spec_options(spec, SPEC_OPTIONS)
    opts.update(overrides)
    return SyntheticSource(**opts)
