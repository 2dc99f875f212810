"""Kinect v1 through libfreenect's sync API (Debian ``libfreenect0.5``), by ctypes.

Live: a plugged Kinect, through ``libfreenect_sync.so.0.5``. Without hardware, the same code path
runs against Debian's fakenect replay library: it is loaded first (by absolute path, globally), so
that ``libfreenect_sync`` binds to it instead of the real driver, and it replays a dump directory
(``FAKENECT_PATH``): ``INDEX.txt`` plus ``d-SECONDS-TICKS-*.pgm`` (640x480 11-bit raw disparity,
little-endian 16-bit) and ``r-SECONDS-TICKS-*.ppm`` (640x480 RGB), where SECONDS is the host clock
at recording (fakenect's playback follows it) and TICKS the camera's 60 MHz clock as a wrapping
uint32 (see ``kinect_clock``). ``write_fakenect_dump`` writes such a directory from any frames.
Both libraries are loaded lazily (RTLD_LAZY): fakenect lacks ``freenect_camera_to_world``, so an
eager load fails.

Frame times: ``t_ns`` is the camera clock unwrapped to 64 bits, in ns; ``host_capture_ns`` that time
mapped onto the host wall clock by the least-delayed frame so far (``clock="camera"``);
``meta["host_receive_ns"]`` the host wall clock when the driver process got the depth frame,
``meta["timestamp"]`` the raw uint32 ticks of the depth frame (``meta["color_timestamp"]``: of the
colour frame paired with it, by camera time).

Each stream is read by its own thread as it comes (the sync API keeps only the newest frame).
When a dump runs out, fakenect's sync call blocks for ever: no depth frame within ``timeout``
seconds ends the stream.
"""
from __future__ import annotations

import ctypes
import logging
import os
import queue
import subprocess
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Iterable, Iterator

import numpy as np

from tracker.camera import KINECT_V1, Intrinsics
from tracker.errors import InputError, load_yaml_mapping
from tracker.frame import Frame
from tracker.sources.kinect_clock import (PAIR_TOLERANCE_NS, TICK_MASK, TICKS_PER_SECOND, CameraClock, HostClockMap,
                                          ns_to_ticks, pair_color, ticks_to_ns)
from tracker.sources.kinect_disparity import RAW_INVALID, DisparityModel
from tracker.pointcloud import register_color_to_depth

log = logging.getLogger(__name__)

FREENECT_DEPTH_11BIT = 0
FREENECT_VIDEO_RGB = 0
W, H = 640, 480

#: Kinect v1 colour camera and its offset from the depth camera (metres), for live registration.
KINECT_V1_COLOR = Intrinsics(640, 480, 525.0, 525.0, 319.5, 239.5)
KINECT_V1_DEPTH_TO_COLOR = np.array([[1.0, 0, 0, -0.025], [0, 1.0, 0, 0], [0, 0, 1.0, 0], [0, 0, 0, 1.0]])

#: Ticks from a depth frame to its colour frame in the dumps ``write_fakenect_dump`` makes (0.83 ms).
DUMP_COLOR_OFFSET_TICKS = 50_000

_LIB_DIRS = ("/usr/lib/x86_64-linux-gnu", "/usr/lib/aarch64-linux-gnu", "/usr/lib", "/usr/local/lib")


def _find(name: str, sub: str = "") -> Path | None:
    for d in _LIB_DIRS:
        p = Path(d) / sub / name
        if p.exists():
            return p
    try:
        out = subprocess.run(["dpkg", "-L", "libfreenect0.5"], capture_output=True, text=True, timeout=10).stdout
        for line in out.splitlines():
            if line.endswith(name) and (not sub or f"/{sub}/" in line):
                return Path(line)
    except (OSError, subprocess.SubprocessError):
        pass
    return None


@dataclass(frozen=True)
class KinectCalibration:
    """A Kinect's depth and colour cameras: intrinsics, depth→colour transform (metres), and whether
    its colour images come registered to depth (None: the source decides)."""

    depth: Intrinsics = KINECT_V1
    color: Intrinsics = KINECT_V1_COLOR
    depth_to_color: np.ndarray = field(default_factory=lambda: KINECT_V1_DEPTH_TO_COLOR.copy())
    registered: bool | None = None


def load_kinect_camera(path: str | Path) -> KinectCalibration:
    """A camera YAML (the frames-directory camera file format, docs/configuration.md) for a
    calibrated Kinect v1: the depth intrinsics, and the optional ``color`` intrinsics and
    ``depth_to_color`` transform, which default to the Kinect v1's (``KINECT_V1_COLOR``,
    ``KINECT_V1_DEPTH_TO_COLOR``) when absent. ``registered``, when the file sets it, says whether
    the colour images arrive registered to depth. ``depth_scale`` is required by the format but
    unused: the Kinect's depth comes from its disparity model. Errors name the file and the field."""
    from tracker.sources.frames_dir import load_camera_yaml

    path = Path(path)
    cam = load_camera_yaml(path)
    for where, intr in (("", cam.depth), ("color: ", cam.color)):
        if intr is not None and (intr.width, intr.height) != (W, H):
            key = "width" if intr.width != W else "height"
            raise InputError(f"{path}: {where}field '{key}': a Kinect v1 streams {W}x{H}, "
                             f"the file says {intr.width}x{intr.height}")
    doc = load_yaml_mapping(path, "camera file")
    if (cam.color is None) != (cam.depth_to_color is None):
        missing = "depth_to_color" if cam.depth_to_color is None else "color"
        log.info("%s: no '%s': the Kinect v1 default is used for it", path, missing)
    return KinectCalibration(cam.depth, cam.color if cam.color is not None else KINECT_V1_COLOR,
                             cam.depth_to_color if cam.depth_to_color is not None else KINECT_V1_DEPTH_TO_COLOR,
                             bool(doc["registered"]) if "registered" in doc else None)


class FreenectSync:
    """The loaded ``libfreenect_sync`` (real driver, or fakenect when ``fakenect_dir`` is given)."""

    _loaded: dict = {}

    def __init__(self, fakenect_dir: str | Path | None = None) -> None:
        mode = os.RTLD_LAZY | os.RTLD_GLOBAL
        if fakenect_dir is not None:
            fdir = Path(fakenect_dir)
            if not (fdir / "INDEX.txt").is_file():
                raise InputError(f"fakenect dump directory has no INDEX.txt: {fdir}")
            os.environ["FAKENECT_PATH"] = str(fdir.resolve())
            fake = _find("libfreenect.so.0.5", "fakenect")
            if fake is None:
                raise InputError("fakenect library not found: install Debian's libfreenect0.5")
            key = ("fake", str(fake))
            if "real" in self._loaded:
                raise InputError("the real libfreenect is already loaded in this process; fakenect needs its own")
            self._loaded.setdefault(key, ctypes.CDLL(str(fake), mode=mode))
        sync = _find("libfreenect_sync.so.0.5")
        if sync is None:
            raise InputError("libfreenect_sync.so.0.5 not found: install Debian's libfreenect0.5")
        if fakenect_dir is None:
            self._loaded.setdefault("real", True)
        self.lib = ctypes.CDLL(str(sync), mode=mode)
        self.lib.freenect_sync_get_depth.argtypes = [ctypes.POINTER(ctypes.c_void_p), ctypes.POINTER(ctypes.c_uint32),
                                                     ctypes.c_int, ctypes.c_int]
        self.lib.freenect_sync_get_depth.restype = ctypes.c_int
        self.lib.freenect_sync_get_video.argtypes = self.lib.freenect_sync_get_depth.argtypes
        self.lib.freenect_sync_get_video.restype = ctypes.c_int
        self.lib.freenect_sync_stop.restype = None

    def get_depth(self, index: int = 0) -> tuple[np.ndarray, int]:
        """The next depth frame (11-bit raw disparity) and its camera timestamp (uint32 60 MHz ticks)."""
        buf, ts = ctypes.c_void_p(), ctypes.c_uint32()
        rc = self.lib.freenect_sync_get_depth(ctypes.byref(buf), ctypes.byref(ts), index, FREENECT_DEPTH_11BIT)
        if rc != 0 or not buf.value:
            raise OSError(f"freenect_sync_get_depth failed (rc={rc}): is a Kinect connected?")
        arr = np.ctypeslib.as_array(ctypes.cast(buf, ctypes.POINTER(ctypes.c_uint16)), shape=(H, W)).copy()
        return arr, ts.value

    def get_video(self, index: int = 0) -> tuple[np.ndarray, int]:
        """The next RGB frame and its camera timestamp (uint32 60 MHz ticks)."""
        buf, ts = ctypes.c_void_p(), ctypes.c_uint32()
        rc = self.lib.freenect_sync_get_video(ctypes.byref(buf), ctypes.byref(ts), index, FREENECT_VIDEO_RGB)
        if rc != 0 or not buf.value:
            raise OSError(f"freenect_sync_get_video failed (rc={rc})")
        arr = np.ctypeslib.as_array(ctypes.cast(buf, ctypes.POINTER(ctypes.c_uint8)), shape=(H, W, 3)).copy()
        return arr, ts.value

    def stop(self) -> None:
        self.lib.freenect_sync_stop()


def _stamped(get):
    """``get()`` (image, ticks) with the host's wall-clock and monotonic times of its return."""
    img, ticks = get()
    return img, ticks, time.time_ns(), time.monotonic_ns()


class _StreamReader:
    """One stream (depth or colour) read by its own thread as the driver delivers it: the sync API
    keeps only the newest frame, so a reader that waits (on the consumer, on a loaded machine)
    would lose frames. Up to ``buffer`` frames wait here; beyond, the oldest is dropped (and
    counted). A driver error ends the stream: the error is handed on as an item."""

    def __init__(self, name: str, get, buffer: int = 30) -> None:
        self.name = name
        self.get = get
        self.queue: queue.Queue = queue.Queue(maxsize=buffer)
        self.dropped = 0
        self.thread = threading.Thread(target=self._run, name=f"kinect-{name}", daemon=True)

    def start(self) -> "_StreamReader":
        self.thread.start()
        return self

    def _put(self, item) -> None:
        while True:
            try:
                self.queue.put_nowait(item)
                return
            except queue.Full:
                try:
                    self.queue.get_nowait()
                    self.dropped += 1
                    if self.dropped in (1, 10, 100) or self.dropped % 1000 == 0:
                        log.warning("kinect: %s frames dropped: %d (the reader is behind)", self.name, self.dropped)
                except queue.Empty:
                    pass

    def _run(self) -> None:
        try:
            while True:
                self._put(_stamped(self.get))
        except Exception as e:  # noqa: BLE001 - handed to the reading loop
            self._put(e)


class _ColorPairer:
    """Colour frames waiting for their depth frame, on the camera's unwrapped time line."""

    def __init__(self, clock: CameraClock, tolerance_ns: int, wait_s: float) -> None:
        self.clock = clock
        self.tolerance_ns = tolerance_ns
        self.tol_ticks = ns_to_ticks(tolerance_ns)
        self.wait_ns = int(wait_s * 1e9)
        self.reader: _StreamReader | None = None
        self.pending: dict[int, tuple[int, np.ndarray]] = {}  # unwrapped ticks -> (raw ticks, rgb)
        self.failed = False

    def start(self, drv: FreenectSync, index: int) -> None:
        """Start reading colour (once; after the first depth frame, when the runloop is up)."""
        if self.reader is None:
            self.reader = _StreamReader("colour", lambda: drv.get_video(index)).start()

    def _take(self, item) -> None:
        if isinstance(item, Exception):
            if not self.failed:
                log.warning("kinect: colour stream failed (%s): depth goes on without colour", item)
            self.failed = True
            return
        rgb, ticks, _wall, mono = item
        self.pending[self.clock.color(ticks, mono)] = (ticks, rgb)

    def _settled(self, d: int) -> bool:
        """Whether waiting longer cannot give ``d`` a (better) colour frame."""
        return self.failed or pair_color(d, self.pending, self.tolerance_ns) is not None or \
            any(c > d + self.tol_ticks for c in self.pending)

    def pair(self, d: int, received_mono_ns: int) -> tuple[int, np.ndarray] | None:
        """The colour frame (raw ticks, rgb) of depth time ``d`` (unwrapped ticks), waiting for it
        up to ``wait_s`` after the depth frame's receipt; None if there is none within tolerance."""
        deadline = received_mono_ns + self.wait_ns
        while True:
            try:
                while True:
                    self._take(self.reader.queue.get_nowait())
            except queue.Empty:
                pass
            if self._settled(d):
                break
            remaining = (deadline - time.monotonic_ns()) / 1e9
            if remaining <= 0:
                break
            try:
                self._take(self.reader.queue.get(timeout=remaining))
            except queue.Empty:
                break
        best = pair_color(d, self.pending, self.tolerance_ns)
        got = self.pending.pop(best) if best is not None else None
        # What is not newer than this depth frame's window can pair with no later one.
        for c in [c for c in self.pending if c <= d + self.tol_ticks]:
            del self.pending[c]
        while len(self.pending) > 60:  # colour far ahead of depth (a depth stream that stalls)
            del self.pending[min(self.pending)]
        return got


def _reader_main(conn, fakenect, index: int, color: bool, timeout: float, pair_tolerance_ns: int,
                 color_wait: float) -> None:
    """Driver process: read depth (and the colour frame of the same camera time) and send them on.

    The driver lives in its own process so that a hung or crashing driver (fakenect blocks for
    ever at the end of a dump, and aborts on interpreter exit) cannot take the tracker with it.
    """
    try:
        drv = FreenectSync(fakenect)
        clock = CameraClock()
        pairer = _ColorPairer(clock, pair_tolerance_ns, color_wait) if color else None
        depth = _StreamReader("depth", lambda: drv.get_depth(index)).start()
        while True:
            try:
                got = depth.queue.get(timeout=timeout)
            except queue.Empty:
                conn.send(("end", f"no depth frame within {timeout:.1f} s"))
                return
            if isinstance(got, Exception):
                raise got
            raw, ticks, wall_ns, mono_ns = got
            d = clock.depth(ticks, mono_ns)
            rgb = color_ticks = None
            if pairer is not None:
                pairer.start(drv, index)
                paired = pairer.pair(d, mono_ns)
                if paired is not None:
                    color_ticks, rgb = paired
            conn.send(("frame", raw, rgb, ticks, d, wall_ns, color_ticks))
    except Exception as e:  # noqa: BLE001 - reported to the parent, which raises it
        conn.send(("error", f"{type(e).__name__}: {e}"))
    finally:
        conn.close()
        os._exit(0)  # skip the driver's own teardown, which can block or abort


class KinectSource:
    """Frames from a Kinect v1 (or a fakenect dump): depth from 11-bit disparity, colour optional.

    The driver runs in a child process (see ``_reader_main``). ``camera``: a camera YAML of a
    calibrated Kinect (``load_kinect_camera``), replacing the default depth intrinsics
    (``KINECT_V1``), colour intrinsics and depth→colour transform. ``registered``: whether the RGB
    images are already registered to depth (default: the camera file's ``registered`` if it sets
    it, else true for fakenect dumps, which ``write_fakenect_dump`` writes registered, and false
    live); if not, they are registered with the colour calibration. ``timeout``: seconds to wait for
    a depth frame before the stream counts as ended. Colour is paired with depth by camera time: a
    depth frame without a colour frame within ``pair_tolerance_ns`` nanoseconds (default 8 ms;
    the two streams of one instant lie within ~2 ms) comes without colour; the colour frame is
    waited for at most ``color_wait`` seconds after the depth frame arrived.
    """

    #: a camera paces itself (a fakenect dump follows its recorded times): the pipeline takes its
    #: frames as they come, the newest when behind (tracker.sources.newest)
    live = True

    def __init__(self, frames: int | None = None, index: int = 0, timeout: float = 3.0,
                 fakenect: str | None = None, color: bool = True, registered: bool | None = None,
                 pair_tolerance_ns: int = PAIR_TOLERANCE_NS, color_wait: float = 0.15,
                 camera: str | Path | None = None) -> None:
        if fakenect is not None and not (Path(fakenect) / "INDEX.txt").is_file():
            raise InputError(f"fakenect dump directory has no INDEX.txt: {fakenect}")
        if not pair_tolerance_ns >= 0:
            raise InputError(f"kinect: pair_tolerance_ns must be >= 0 ns, got {pair_tolerance_ns}")
        calib = load_kinect_camera(camera) if camera is not None else KinectCalibration()
        if _find("libfreenect_sync.so.0.5") is None:
            raise InputError("libfreenect_sync.so.0.5 not found: install Debian's libfreenect0.5")
        self.frames = frames
        self.index = index
        self.timeout = timeout
        self.fakenect = str(fakenect) if fakenect is not None else None
        self.color = color
        self.pair_tolerance_ns = int(pair_tolerance_ns)
        self.color_wait = color_wait
        if registered is None:
            registered = calib.registered if calib.registered is not None else fakenect is not None
        self.registered = registered
        self.calibration = calib
        self.sensor = DisparityModel()
        self.intrinsics = calib.depth

    def __iter__(self) -> Iterator[Frame]:
        import multiprocessing as mp

        ctx = mp.get_context("spawn")
        parent, child = ctx.Pipe(duplex=False)
        proc = ctx.Process(target=_reader_main, args=(child, self.fakenect, self.index, self.color, self.timeout,
                                                      self.pair_tolerance_ns, self.color_wait), daemon=True)
        proc.start()
        child.close()
        self._proc = proc  # close() from another thread ends the stream (the pipe then reports EOF)
        host = HostClockMap()
        n = 0
        try:
            while self.frames is None or n < self.frames:
                # The child needs a moment to start (imports) before its first frame.
                if not parent.poll(self.timeout * 2 + (10.0 if n == 0 else 0.0)):
                    log.info("kinect: no frame from the driver process: end of stream after %d frames", n)
                    return
                try:
                    msg = parent.recv()
                except (EOFError, OSError) as e:
                    # The driver process died (mid-message, too): at the end of a fakenect dump its
                    # runloop frees the frame buffers under a reader still copying one.
                    proc.join(timeout=1.0)
                    (log.info if self.fakenect else log.warning)(
                        "kinect: the driver process ended (%s, exit code %s): end of stream after %d frames",
                        e or type(e).__name__, proc.exitcode, n)
                    return
                if msg[0] == "end":
                    log.info("kinect: %s: end of stream after %d frames", msg[1], n)
                    return
                if msg[0] == "error":
                    raise OSError(f"kinect driver: {msg[1]}")
                _, raw, rgb, ticks, unwrapped, receive_ns, color_ticks = msg
                depth = self.sensor.raw_to_depth(raw).astype(np.float32)
                if rgb is not None and not self.registered:
                    c = self.calibration
                    rgb = register_color_to_depth(depth, self.intrinsics, rgb, c.color, c.depth_to_color)
                t_ns = ticks_to_ns(unwrapped)
                meta = {"raw": raw, "timestamp": ticks, "host_receive_ns": receive_ns,
                        "disparity_ab": (self.sensor.a, self.sensor.b)}
                if color_ticks is not None:
                    meta["color_timestamp"] = color_ticks
                yield Frame(n, depth, self.intrinsics, rgb, t_ns, None, meta,
                            host_capture_ns=host.update(t_ns, receive_ns), clock="camera")
                n += 1
        finally:
            if proc.is_alive():
                proc.kill()
            proc.join(timeout=2.0)
            parent.close()
            self._proc = None

    def close(self) -> None:
        """End a running stream now (from any thread): the driver process is killed, which releases
        the device; the iteration then ends. Idempotent."""
        proc = getattr(self, "_proc", None)
        if proc is not None and proc.is_alive():
            proc.kill()


def write_fakenect_dump(frames: Iterable[Frame], out: str | Path, rate_hz: float = 30.0,
                        tail_frames: int = 0, start_ticks: int = 0,
                        color_offset_ticks: int = DUMP_COLOR_OFFSET_TICKS, host_start_s: float = 1.0) -> int:
    """Write frames as a fakenect dump directory (INDEX.txt, PGM raw depth, PPM RGB); returns the count.

    File names are those of ``fakenect-record``: ``d-SECONDS-TICKS-depth.pgm`` and
    ``r-SECONDS-TICKS-rgb.ppm``, SECONDS the host clock (from ``host_start_s``, one period per frame;
    fakenect's playback follows it) and TICKS the Kinect's 60 MHz camera clock as a uint32 that
    wraps (from ``start_ticks``; e.g. ``2**32 - 30 * 2_000_000`` puts a wrap one second in). A
    colour frame lies ``color_offset_ticks`` after its depth frame, on both clocks.

    Depth is written as Kinect 11-bit raw disparity: the frame's own raw data when it has it
    (synthetic frames do), else converted from metres with the Kinect v1 calibration.
    ``tail_frames`` repeats the last frame so that a reader can ask for a few more without blocking.
    """
    out = Path(out)
    if rate_hz <= 0:
        raise InputError(f"write_fakenect_dump: rate_hz must be positive, got {rate_hz}")
    if not 0 <= int(start_ticks) <= TICK_MASK:
        raise InputError(f"write_fakenect_dump: start_ticks must be a uint32 (0 .. {TICK_MASK}), got {start_ticks}")
    out.mkdir(parents=True, exist_ok=True)
    sensor = DisparityModel()
    entries: list[tuple[float, int, str]] = []  # (host seconds, order, name)
    frames = list(frames)
    if not frames:
        raise InputError("write_fakenect_dump: no frames")
    seq = frames + [frames[-1]] * tail_frames
    for i, fr in enumerate(seq):
        if fr.depth.shape != (H, W):
            raise InputError(f"fakenect dumps are 640x480; frame {fr.index} is {fr.depth.shape[1]}x{fr.depth.shape[0]}")
        raw = fr.meta.get("raw")
        if raw is None:
            d = fr.depth.astype(np.float64)
            raw = np.full(d.shape, RAW_INVALID, dtype=np.uint16)
            ok = d > 0
            raw[ok] = np.clip(np.rint(sensor.depth_to_raw(d[ok])), 0, RAW_INVALID - 1).astype(np.uint16)
        ticks = int(start_ticks) + round(i * TICKS_PER_SECOND / rate_hz)
        t = host_start_s + i / rate_hz
        dname = f"d-{t:.6f}-{ticks & TICK_MASK}-depth.pgm"
        with open(out / dname, "wb") as f:
            f.write(f"P5 {W} {H} 65535\n".encode())
            f.write(np.asarray(raw, dtype="<u2").tobytes())
        entries.append((t, 2 * i, dname))
        if fr.color is not None:
            tc = t + color_offset_ticks / TICKS_PER_SECOND
            rname = f"r-{tc:.6f}-{(ticks + color_offset_ticks) & TICK_MASK}-rgb.ppm"
            with open(out / rname, "wb") as f:
                f.write(f"P6 {W} {H} 255\n".encode())
                f.write(np.ascontiguousarray(fr.color, dtype=np.uint8).tobytes())
            entries.append((tc, 2 * i + 1, rname))
    entries.sort()  # fakenect plays the index in order, on its host times
    (out / "INDEX.txt").write_text("\n".join(name for _, _, name in entries) + "\n")
    return len(frames)
