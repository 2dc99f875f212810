"""Intel RealSense depth cameras through the vendor SDK ``pyrealsense2`` (librealsense), live or
from a recording.

Spec: ``realsense[:key=value,...]``, options (all optional):

==============  ==========================================================================
``serial=S``    the device with this serial number (default: the first one connected)
``bag=FILE``    play a recording (``.db3``: rosbag2/SQLite, what librealsense 2.59 records;
                ``.bag``: ROS1, what older versions record) instead of a live device
``color=1|0``   colour on (required: an error if there is none) or off; default: colour when
                the device or recording has a colour stream
``align=1|0``   1 (default): register colour to the depth image with ``rs.align(rs.stream.depth)``;
                0: use colour as it comes, only allowed when it already has the depth's size
                (a stream that is registered already, e.g. a recording made after alignment)
``frames=N``    stop after N frames
``timeout=S``   seconds to wait for a frame before the stream counts as ended (default 3)
``width=W``,    depth stream resolution and rate of a live device (0, the default: the SDK's
``height=H``,   default profile, e.g. 848x480 at 30 Hz on a D435). Colour is asked for in rgb8
``fps=F``       at the same rate, at the SDK's default resolution
``realtime=1``  play a recording at its recorded pace, skipping frames when behind (default 0:
                every frame, as fast as the consumer takes them)
``host_clock``  1: map capture times onto this host's clock (``Frame.host_capture_ns``); the
                default is 1 for a live device, 0 for a recording (real-time or not: its
                capture times are of the day it was recorded, not of this host's present)
==============  ==========================================================================

Each frame's ``t_ns`` is the device's (or the recording's) timestamp in ns (a hardware clock is
unwrapped to 64 bits); ``meta`` carries ``timestamp_domain``, ``timestamp_ms``, ``frame_number``
and ``depth_units``. ``host_capture_ns`` / ``clock`` follow the frame's timestamp domain:

* ``global_time``: librealsense has already mapped the device's clock onto the host's system clock
  (ms since the epoch): ``clock="camera"``.
* ``system_time``: the host's time at which the SDK's backend received the frame (no device
  timestamp was available, e.g. no UVC metadata): ``clock="host_receive"``.
* ``hardware_clock``: the device's own clock, mapped onto the host clock by the least-delayed
  offset: the minimum over recent frames (a 30 s window of device time, so that clock drift is
  followed) of host receive time − device time (receive time: the frame's ``time_of_arrival``
  metadata when present, else the moment the frame reached Python): ``clock="camera"``.
* no usable timestamp (0, or an unknown domain): the host receive time, ``clock="host_receive"``.

Depth is in metres (the frame's depth units, i.e. the device's own depth scale); ``intrinsics`` are
the depth stream's. ``pyrealsense2`` is imported lazily: this module imports without it.
"""
from __future__ import annotations

import logging
import time
from pathlib import Path
from typing import Iterator

import numpy as np

from tracker.camera import Intrinsics
from tracker.errors import InputError
from tracker.sources.host_clock import HostClockMapper
from tracker.frame import Frame

log = logging.getLogger(__name__)

INSTALL_HINT = ("pip install pyrealsense2 (Intel RealSense SDK; wheels for Linux x86_64 and Windows "
                "x64 only; elsewhere build librealsense with its Python bindings)")

#: ``realsense[:...]`` options and their types
SPEC_OPTIONS = {"serial": str, "bag": str, "color": bool, "align": bool, "frames": int, "timeout": float,
                "width": int, "height": int, "fps": int, "realtime": bool, "host_clock": bool}

BAG_SUFFIXES = (".db3", ".bag")

#: a hardware clock in µs, as librealsense reports it in ms, wraps at 2^32 µs (~71.6 minutes)
HW_WRAP_NS = (1 << 32) * 1000

_COLOR_FORMATS = ("rgb8", "bgr8", "rgba8", "bgra8")


def import_pyrealsense2():
    """The ``pyrealsense2`` module, or an InputError that says how to install it."""
    try:
        import pyrealsense2 as rs
    except ImportError as e:
        raise InputError(f"realsense source: the Intel RealSense SDK's Python module 'pyrealsense2' is not "
                         f"installed ({e}); {INSTALL_HINT}") from e
    if not hasattr(rs, "pipeline"):  # a namespace package or a broken install
        raise InputError(f"realsense source: 'pyrealsense2' at {getattr(rs, '__path__', '?')} has no pipeline API; "
                         f"reinstall it: {INSTALL_HINT}")
    return rs


def _check_positive(name: str, value, allow_zero: bool = False) -> None:
    if value is None:
        return
    if not (value > 0 or (allow_zero and value == 0)):
        raise InputError(f"realsense source: '{name}' must be {'>= 0' if allow_zero else 'positive'}, got {value!r}")


class RealSenseSource:
    """Frames from an Intel RealSense camera, or a librealsense recording (``bag=``); see the module
    docstring for the options. Construction checks the device or file and reads the depth stream's
    intrinsics (``intrinsics``) and depth scale (``depth_scale``, metres per unit); the SDK's objects
    live only while the source is iterated, so that an unstarted source pickles."""

    def __init__(self, serial: str | None = None, bag: str | Path | None = None, color: bool | None = None,
                 align: bool = True, frames: int | None = None, timeout: float = 3.0, width: int = 0,
                 height: int = 0, fps: int = 0, realtime: bool = False, host_clock: bool | None = None) -> None:
        if serial is not None and bag is not None:
            raise InputError("realsense source: give either 'serial' (a live device) or 'bag' (a recording), not both")
        _check_positive("frames", frames)
        _check_positive("timeout", timeout)
        for name, v in (("width", width), ("height", height), ("fps", fps)):
            _check_positive(name, v, allow_zero=True)
        if bag is not None and (width or height or fps):
            raise InputError("realsense source: 'width', 'height' and 'fps' choose a live device's stream; "
                             "a recording plays what it holds")
        self.serial = None if serial is None else str(serial).strip()
        self.bag = None if bag is None else str(bag)
        self.want_color = color
        self.align = bool(align)
        self.frames = frames
        self.timeout = float(timeout)
        self.width, self.height, self.fps = int(width), int(height), int(fps)
        self.realtime = bool(realtime)
        # a recording's times are of the day it was recorded: only a live device's map onto now
        self.host_clock = (self.bag is None) if host_clock is None else bool(host_clock)
        # a device (or a recording played at its pace) paces itself: the pipeline takes its frames
        # as they come, the newest when behind (tracker.sources.newest); a recording played as fast
        # as possible is paced by the pipeline like any replay
        self.live = self.bag is None or self.realtime
        if self.bag is not None:
            p = Path(self.bag)
            if p.suffix.lower() not in BAG_SUFFIXES:
                raise InputError(f"realsense source: bag '{p}' is not a librealsense recording "
                                 f"(expected a {' or '.join(BAG_SUFFIXES)} file)")
            if not p.is_file():
                raise InputError(f"realsense source: bag file not found: {p}")
        rs = import_pyrealsense2()
        self._probe(rs)

    # -- set-up --------------------------------------------------------------------------------

    def _config(self, rs, with_color: bool):
        cfg = rs.config()
        if self.bag is not None:
            cfg.enable_device_from_file(self.bag, repeat_playback=False)
            cfg.enable_stream(rs.stream.depth)
            if with_color:
                cfg.enable_stream(rs.stream.color)
        else:
            if self.serial:
                cfg.enable_device(self.serial)
            cfg.enable_stream(rs.stream.depth, self.width, self.height, rs.format.z16, self.fps)
            if with_color:
                cfg.enable_stream(rs.stream.color, 0, 0, rs.format.rgb8, self.fps)
        return cfg

    def _what(self) -> str:
        return f"bag {self.bag}" if self.bag is not None else f"RealSense {self.serial or '(first device)'}"

    def _check_device(self, rs) -> None:
        try:
            devices = list(rs.context().query_devices())
        except RuntimeError as e:
            raise InputError(f"realsense source: cannot list RealSense devices: {e}") from e
        serials = []
        for d in devices:
            try:
                serials.append(d.get_info(rs.camera_info.serial_number))
            except RuntimeError:
                serials.append("?")
        if not devices:
            raise InputError("realsense source: no RealSense device connected"
                             + (f" (asked for serial {self.serial})" if self.serial else "")
                             + "; to play a recording give bag=FILE")
        if self.serial and self.serial not in serials:
            raise InputError(f"realsense source: no RealSense device with serial '{self.serial}' "
                             f"(connected: {', '.join(serials)})")

    def _resolve(self, rs, with_color: bool):
        pipe = rs.pipeline()
        return pipe, self._config(rs, with_color).resolve(rs.pipeline_wrapper(pipe))

    def _probe(self, rs) -> None:
        if self.bag is None:
            self._check_device(rs)
        with_color = self.want_color is not False
        try:
            pipe, prof = self._resolve(rs, with_color)
        except RuntimeError as e:
            if not with_color:
                raise self._resolve_error(e) from e
            try:
                pipe, prof = self._resolve(rs, False)
            except RuntimeError as e2:
                raise self._resolve_error(e2) from e2
            if self.want_color:
                raise InputError(f"realsense source: {self._what()} has no colour stream"
                                 + (" in rgb8" if self.bag is None else "") + f" ({e}); color=0 for depth only") from e
            log.info("realsense: %s has no colour stream: depth only", self._what())
            with_color = False
        try:
            dprof = prof.get_stream(rs.stream.depth).as_video_stream_profile()
            di = dprof.get_intrinsics()
            self.intrinsics = Intrinsics(int(di.width), int(di.height), float(di.fx), float(di.fy),
                                         float(di.ppx), float(di.ppy))
            self.distortion = (str(di.model).split(".")[-1], [float(c) for c in di.coeffs])
            if any(self.distortion[1]):
                log.warning("realsense: the depth stream has %s distortion %s; the tracker uses the pinhole "
                            "model only", *self.distortion)
            self.depth_fps = int(dprof.fps())
            dev = prof.get_device()
            self.device_info = {}
            for key in ("name", "serial_number", "firmware_version", "product_line"):
                info = getattr(rs.camera_info, key)
                if dev.supports(info):
                    self.device_info[key] = dev.get_info(info)
            try:
                self.depth_scale = float(dev.first_depth_sensor().get_depth_scale())
            except RuntimeError:
                self.depth_scale = 0.0  # then each frame's own depth units
            self.color_format = self.color_size = None
            if with_color:
                cprof = prof.get_stream(rs.stream.color).as_video_stream_profile()
                fmt = str(cprof.format()).split(".")[-1]
                size = (int(cprof.width()), int(cprof.height()))
                if fmt not in _COLOR_FORMATS:
                    msg = f"{self._what()}: colour stream in {fmt}, not one of {', '.join(_COLOR_FORMATS)}"
                    if self.want_color:
                        raise InputError(f"realsense source: {msg}; color=0 for depth only")
                    log.warning("realsense: %s: depth only", msg)
                    with_color = False
                elif not self.align and size != (self.intrinsics.width, self.intrinsics.height):
                    raise InputError(f"realsense source: align=0 needs a colour stream registered to depth "
                                     f"({self.intrinsics.width}x{self.intrinsics.height}); {self._what()}'s is "
                                     f"{size[0]}x{size[1]}: use align=1")
                else:
                    self.color_format, self.color_size = fmt, size
            self.color = with_color
        finally:
            del prof, pipe
        log.info("realsense: %s: depth %dx%d fx=%.2f fy=%.2f, depth scale %s m, colour %s",
                 self._what(), self.intrinsics.width, self.intrinsics.height, self.intrinsics.fx, self.intrinsics.fy,
                 self.depth_scale or "per frame",
                 f"{self.color_format} {self.color_size}" + (" aligned" if self.align else "") if self.color else "off")

    def _resolve_error(self, e: Exception) -> InputError:
        if self.bag is not None:
            return InputError(f"realsense source: cannot read bag {self.bag}: {e}")
        return InputError(f"realsense source: {self._what()} offers no z16 depth stream "
                          f"{self.width or 'any'}x{self.height or 'any'} at {self.fps or 'any'} Hz: {e}")

    # -- streaming -----------------------------------------------------------------------------

    def __iter__(self) -> Iterator[Frame]:
        rs = import_pyrealsense2()
        cfg = self._config(rs, self.color)
        pipe = rs.pipeline()
        playback = None
        prof = None
        try:
            if self.bag is not None:
                # Non-real-time before the start: set after it, the first frames are lost while the
                # playback runs in real time (seen with depth + colour). Paused until every stream
                # has started: else one stream's first frames can run ahead of the other's.
                playback = cfg.resolve(rs.pipeline_wrapper(pipe)).get_device().as_playback()
                playback.set_real_time(self.realtime)
                playback.pause()
            prof = pipe.start(cfg)
            if playback is not None:
                playback = prof.get_device().as_playback()
                playback.set_real_time(self.realtime)
                playback.resume()
        except RuntimeError as e:
            if prof is not None:
                pipe.stop()
            if self.bag is not None:
                raise InputError(f"realsense source: cannot play bag {self.bag}: {e}") from e
            raise OSError(f"realsense source: cannot start {self._what()}: {e}") from e
        aligner = rs.align(rs.stream.depth) if self.color and self.align else None
        state = _StreamState(HostClockMapper() if self.host_clock else None)
        # A pipeline's frameset holds the newest frame of each stream, so a depth frame comes once
        # with each colour frame around it. Playing a recording, the one whose colour is nearest in
        # time is kept (it is known only when the next depth frame comes); live, the first is taken.
        hold = playback is not None and self.color and not self.realtime
        pending = None  # (depth frame number, frameset, |Δt| colour-depth ms, receive time ns)
        last_number = None
        n = 0
        poll_ms = 50
        waited = 0.0
        first_wait = self.timeout + (0.0 if playback is not None else 5.0)  # a device needs a moment to start
        try:
            while self.frames is None or n < self.frames:
                ok, fs = pipe.try_wait_for_frames(poll_ms)
                if not ok:
                    waited += poll_ms / 1000.0
                    ended = playback is not None and playback.current_status() == rs.playback_status.stopped
                    if ended:
                        ok, fs = pipe.try_wait_for_frames(poll_ms)  # frames still on their way
                    if not ok:
                        if ended or waited >= (first_wait if n == 0 and pending is None else self.timeout):
                            if not ended:
                                log.warning("realsense: no frame from %s within %.1f s: end of stream after %d frames",
                                            self._what(), waited, n)
                            break
                        continue
                waited = 0.0
                receive_ns = time.time_ns()
                d = fs.get_depth_frame()
                if not d:
                    continue
                number = d.get_frame_number()
                dt = 0.0
                if self.color:
                    c = fs.get_color_frame()
                    dt = abs(c.get_timestamp() - d.get_timestamp()) if c else float("inf")
                if hold:
                    if pending is not None and number == pending[0]:
                        if dt < pending[2]:
                            pending = (number, fs, dt, receive_ns)
                        continue
                    if pending is not None:
                        yield self._frame(rs, pending[1], aligner, state, n, pending[3])
                        n += 1
                    pending = (number, fs, dt, receive_ns)
                    continue
                if number == last_number:
                    continue
                last_number = number
                yield self._frame(rs, fs, aligner, state, n, receive_ns)
                n += 1
            if pending is not None and (self.frames is None or n < self.frames):
                yield self._frame(rs, pending[1], aligner, state, n, pending[3])
                n += 1
        finally:
            pending = None
            try:
                pipe.stop()
            except RuntimeError as e:
                log.debug("realsense: pipeline stop: %s", e)
        log.info("realsense: %s: %d frames", self._what(), n)

    def _frame(self, rs, fs, aligner, state: "_StreamState", index: int, receive_ns: int) -> Frame:
        if aligner is not None:
            fs = aligner.process(fs)
        d = fs.get_depth_frame()
        units = float(d.get_units()) or self.depth_scale
        if units <= 0:
            raise OSError(f"realsense source: {self._what()} gives no depth units")
        raw = np.asanyarray(d.get_data())
        depth = raw.astype(np.float32) * np.float32(units)
        rgb = None
        if self.color:
            c = fs.get_color_frame()
            if c:
                rgb = _to_rgb(np.asanyarray(c.get_data()), self.color_format)
        ts_ms = float(d.get_timestamp())
        domain = d.get_frame_timestamp_domain()
        dname = getattr(domain, "name", str(domain).split(".")[-1])
        arrival = None
        if d.supports_frame_metadata(rs.frame_metadata_value.time_of_arrival):
            arrival = int(d.get_frame_metadata(rs.frame_metadata_value.time_of_arrival)) * 1_000_000
        t_ns, host_ns, clock = state.times(ts_ms, dname, arrival or receive_ns)
        meta = {"frame_number": int(d.get_frame_number()), "timestamp_ms": ts_ms, "timestamp_domain": dname,
                "depth_units": units, "source": "realsense"}
        if self.bag is not None:
            meta["bag"] = self.bag
        return Frame(index, depth, self.intrinsics, rgb, t_ns, None, meta, host_ns if self.host_clock else 0,
                     clock if self.host_clock else "")


def _to_rgb(img: np.ndarray, fmt: str) -> np.ndarray:
    if fmt == "rgb8":
        return np.array(img, dtype=np.uint8, copy=True)
    if fmt == "bgr8":
        return np.ascontiguousarray(img[..., ::-1], dtype=np.uint8)
    if fmt == "rgba8":
        return np.ascontiguousarray(img[..., :3], dtype=np.uint8)
    return np.ascontiguousarray(img[..., 2::-1], dtype=np.uint8)  # bgra8


class _StreamState:
    """Per stream: the unwrapped device time and the device → host clock mapping."""

    def __init__(self, mapper: HostClockMapper | None) -> None:
        self.mapper = mapper or HostClockMapper()
        self.prev_ns: int | None = None
        self.wraps = 0

    def times(self, ts_ms: float, domain: str, receive_ns: int) -> tuple[int, int, str]:
        """(t_ns, host_capture_ns, clock) of a frame with timestamp ``ts_ms`` in ``domain``."""
        if not (np.isfinite(ts_ms) and ts_ms > 0):
            return int(receive_ns), int(receive_ns), "host_receive"
        dev_ns = int(round(ts_ms * 1e6))
        if domain == "hardware_clock":
            if self.prev_ns is not None and dev_ns + self.wraps * HW_WRAP_NS < self.prev_ns:
                if self.prev_ns - (dev_ns + self.wraps * HW_WRAP_NS) > HW_WRAP_NS // 2:
                    self.wraps += 1
                else:
                    log.warning("realsense: the device clock went back %.3f ms: clock mapping restarted",
                                (self.prev_ns - dev_ns - self.wraps * HW_WRAP_NS) / 1e6)
                    self.mapper.reset()
            t_ns = dev_ns + self.wraps * HW_WRAP_NS
            self.prev_ns = t_ns
            return t_ns, self.mapper.map(t_ns, receive_ns), "camera"
        self.prev_ns = dev_ns
        if domain == "global_time":
            return dev_ns, dev_ns, "camera"
        if domain == "system_time":
            return dev_ns, dev_ns, "host_receive"
        return dev_ns, int(receive_ns), "host_receive"


def open_realsense(spec: str, **overrides) -> RealSenseSource:
    """``realsense[:serial=...,bag=FILE,color=1|0,align=1|0,frames=N,timeout=S,...]`` → a source."""
    from tracker.sources.registry import parse_spec_options

    name = spec.partition(":")[0]
    if name != "realsense":
        raise InputError(f"source '{spec}': not a realsense spec (realsense[:key=value,...])")
    opts = parse_spec_options(spec, SPEC_OPTIONS)
    opts.update(overrides)
    unknown = sorted(set(opts) - set(SPEC_OPTIONS))
    if unknown:
        raise InputError(f"source '{spec}': unknown option(s) {unknown} (known: {', '.join(sorted(SPEC_OPTIONS))})")
    return RealSenseSource(**opts)
