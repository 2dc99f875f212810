"""Frames and frame sources: the synthetic Kinect, a frames directory, live Kinect, by one spec string."""
from __future__ import annotations

import logging
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Iterator, Protocol

import numpy as np

from .camera import KINECT_V1, Intrinsics
from .errors import FrameError, InputError
from .hand_model import HandModel, HandShape

log = logging.getLogger(__name__)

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
    registered to depth, or None; ``t_ns`` the capture time in integer nanoseconds."""

    index: int
    depth: np.ndarray
    intrinsics: Intrinsics
    color: np.ndarray | None = None
    t_ns: int = 0
    groundtruth: GroundTruth | None = None
    meta: dict = field(default_factory=dict)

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
        from .kinect_noise import KinectNoiseModel
        from .motion import make_motion
        from .synthetic_render import SyntheticKinect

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


def parse_spec_options(spec: str, allowed: dict[str, type]) -> dict:
    """``name:key=value,key=value`` → {key: value} typed by ``allowed``; unknown keys are an error."""
    opts: dict = {}
    _, _, rest = spec.partition(":")
    for item in filter(None, rest.split(",")):
        key, eq, value = item.partition("=")
        key = key.strip()
        if not eq:
            raise InputError(f"source '{spec}': option '{item}' is not key=value")
        if key not in allowed:
            raise InputError(f"source '{spec}': unknown option '{key}' (known: {', '.join(sorted(allowed))})")
        typ = allowed[key]
        try:
            opts[key] = bool(int(value)) if typ is bool else typ(value)
        except ValueError as e:
            raise InputError(f"source '{spec}': option '{key}' needs a {typ.__name__}, got '{value}'") from e
    return opts


def open_source(spec: str, **overrides) -> FrameSource:
    """Open a frame source by spec: ``synthetic[:...]``, ``kinect[:...]``, a session recording
    (``*.mcap``) or a frames directory path."""
    if spec == "synthetic" or spec.startswith("synthetic:"):
        allowed = {"frames": int, "seed": int, "motion": str, "side": str, "noise": bool,
                   "exit_every": int, "exit_frames": int, "shape": str, "incomplete": str}
        opts = parse_spec_options(spec, allowed)
        opts.update(overrides)
        return SyntheticSource(**opts)
    if spec == "kinect" or spec.startswith("kinect:"):
        from .kinect import KinectSource

        opts = parse_spec_options(spec, {"frames": int, "index": int, "timeout": float, "fakenect": str})
        opts.update(overrides)
        return KinectSource(**opts)
    if spec.endswith(".mcap"):
        # a session recording (written by teleop's recorder; read by its replay module)
        from teleop.replay import McapSource

        return McapSource(spec, **overrides)
    from .frames_dir import FramesDirSource

    return FramesDirSource(Path(spec), **overrides)


class Pacer:
    """Releases frames at a fixed rate (real-time playback); ``rate_hz <= 0`` means as fast as possible.

    Sleeps until ``spin`` seconds before each deadline and spins the rest, for an exact release
    time. (Work right after a long sleep runs slower on these machines, because the idle vCPU
    halts: the tracker's median was 3.0 ms back to back and 5.7 ms paced at 30 Hz, and spinning
    longer did not help. The pipeline's CPU latency request, ``teleop.realtime``, keeps idle CPUs
    polling: paced, 3.4 ms.)"""

    def __init__(self, rate_hz: float, spin: float = 0.002) -> None:
        self.period = 1.0 / rate_hz if rate_hz > 0 else 0.0
        self.spin = spin
        self.next = None

    def wait(self) -> None:
        if self.period <= 0:
            return
        now = time.monotonic()
        if self.next is None:
            self.next = now
        delay = self.next - now - self.spin
        if delay > 0:
            time.sleep(delay)
        while time.monotonic() < self.next:
            pass
        self.next = max(self.next + self.period, time.monotonic() - self.period)


def _slot_arrays(shm, slots: int, H: int, W: int):
    """The shared-memory ring's views: depth (float32 m), colour (uint8 RGB), raw sensor image (uint16)."""
    depth = np.ndarray((slots, H, W), dtype=np.float32, buffer=shm.buf)
    color = np.ndarray((slots, H, W, 3), dtype=np.uint8, buffer=shm.buf, offset=depth.nbytes)
    raw = np.ndarray((slots, H, W), dtype=np.uint16, buffer=shm.buf, offset=depth.nbytes + color.nbytes)
    return depth, color, raw


def _source_process_main(spec: str, shm_name: str, slots: int, shape: tuple, ready, free, stop,
                         parent_pid: int) -> None:
    import os
    import threading
    from multiprocessing import shared_memory

    def watch_parent() -> None:
        # a killed parent (SIGKILL: no clean-up ran) must not leave the camera process behind
        while not stop.is_set():
            if os.getppid() != parent_pid:
                os._exit(0)
            time.sleep(0.2)

    threading.Thread(target=watch_parent, daemon=True).start()

    shm = shared_memory.SharedMemory(name=shm_name)
    H, W = shape
    depth, color, raw = _slot_arrays(shm, slots, H, W)
    try:
        for fr in open_source(spec):
            slot = None
            while slot is None and not stop.is_set():
                try:
                    slot = free.get(timeout=0.2)
                except Exception:  # queue.Empty: the consumer is behind
                    continue
            if stop.is_set():
                return
            if fr.depth.shape != (H, W):
                raise InputError(f"frame {fr.index}: size changed to {fr.depth.shape}")
            depth[slot] = fr.depth
            has_color = fr.color is not None
            if has_color:
                color[slot] = fr.color
            r = fr.meta.pop("raw", None)  # the sensor's raw image travels through shared memory too
            has_raw = r is not None and r.shape == (H, W)
            if has_raw:
                raw[slot] = r
            ready.put((slot, fr.index, fr.intrinsics, (has_color, has_raw), fr.t_ns, fr.groundtruth, fr.meta))
        ready.put(None)
    except BaseException as e:  # noqa: BLE001 - reported to the consumer
        ready.put(InputError(f"frame source '{spec}' failed: {type(e).__name__}: {e}"))
    finally:
        del depth, color, raw
        shm.close()


class SourceProcess:
    """A frame source (by spec) run in its own process, a few frames ahead of the consumer, as a
    camera driver would be: producing frames (here: rendering) then costs the consumer nothing.
    Images travel through a ring of shared-memory slots (no pickling of megabytes per frame)."""

    def __init__(self, spec: str, slots: int = 4, shape: tuple = (480, 640)) -> None:
        import multiprocessing as mp
        import os
        from multiprocessing import shared_memory

        self.spec = spec
        self.shape = shape
        H, W = shape
        self._shm = shared_memory.SharedMemory(create=True, size=slots * H * W * (4 + 3 + 2))
        self._depth, self._color, self._raw = _slot_arrays(self._shm, slots, H, W)
        ctx = mp.get_context("spawn")
        self._ready = ctx.Queue()
        self._free = ctx.Queue()
        for k in range(slots):
            self._free.put(k)
        self._stop = ctx.Event()
        self._proc = ctx.Process(target=_source_process_main,
                                 args=(spec, self._shm.name, slots, shape, self._ready, self._free, self._stop,
                                       os.getpid()),
                                 daemon=True)
        # One BLAS/OpenMP thread in the camera process: it must not compete with the consumer's.
        saved = {k: os.environ.get(k) for k in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "NUMBA_NUM_THREADS")}
        os.environ.update({k: "1" for k in saved})
        try:
            self._proc.start()
        finally:
            for k, v in saved.items():
                if v is None:
                    os.environ.pop(k, None)
                else:
                    os.environ[k] = v

    def __iter__(self) -> Iterator[Frame]:
        import queue

        try:
            while True:
                try:
                    item = self._ready.get(timeout=60.0)
                except queue.Empty:
                    raise InputError(f"frame source '{self.spec}' produced no frame for 60 s") from None
                if item is None:
                    return
                if isinstance(item, BaseException):
                    raise item
                slot, index, intr, (has_color, has_raw), t_ns, gt, meta = item
                depth = self._depth[slot].copy()
                color = self._color[slot].copy() if has_color else None
                if has_raw:
                    meta["raw"] = self._raw[slot].copy()
                self._free.put(slot)
                yield Frame(index, depth, intr, color, t_ns, gt, meta)
        finally:
            self._stop.set()
            self._proc.join(timeout=3.0)
            if self._proc.is_alive():
                self._proc.kill()
            del self._depth, self._color, self._raw  # views must go before the mapping closes
            self._shm.close()
            try:
                self._shm.unlink()
            except FileNotFoundError:
                pass
