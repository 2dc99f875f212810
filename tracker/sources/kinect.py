"""Kinect v1 through libfreenect's sync API (Debian ``libfreenect0.5``), by ctypes.

Live: a plugged Kinect, through ``libfreenect_sync.so.0.5``. Without hardware, the same code path
runs against Debian's fakenect replay library: it is loaded first (by absolute path, globally), so
that ``libfreenect_sync`` binds to it instead of the real driver, and it replays a dump directory
(``FAKENECT_PATH``): ``INDEX.txt`` plus ``d-SECONDS-TIMESTAMP-*.pgm`` (640x480 11-bit raw disparity,
little-endian 16-bit) and ``r-SECONDS-TIMESTAMP-*.ppm`` (640x480 RGB). ``write_fakenect_dump``
writes such a directory from any frames. Both libraries are loaded lazily (RTLD_LAZY): fakenect
lacks ``freenect_camera_to_world``, so an eager load fails.

When a dump runs out, fakenect's sync call blocks for ever, so each call runs in a worker thread
with a timeout; a timeout ends the stream.
"""
from __future__ import annotations

import ctypes
import logging
import os
import subprocess
import threading
from pathlib import Path
from typing import Iterable, Iterator

import numpy as np

from tracker.camera import KINECT_V1, Intrinsics
from tracker.errors import InputError
from tracker.frame import Frame
from tracker.sources.kinect_disparity import RAW_INVALID, DisparityModel
from tracker.pointcloud import register_color_to_depth

log = logging.getLogger(__name__)

FREENECT_DEPTH_11BIT = 0
FREENECT_VIDEO_RGB = 0
W, H = 640, 480

#: Kinect v1 colour camera and its offset from the depth camera (metres), for live registration.
KINECT_V1_COLOR = Intrinsics(640, 480, 525.0, 525.0, 319.5, 239.5)
KINECT_V1_DEPTH_TO_COLOR = np.array([[1.0, 0, 0, -0.025], [0, 1.0, 0, 0], [0, 0, 1.0, 0], [0, 0, 0, 1.0]])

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
        buf, ts = ctypes.c_void_p(), ctypes.c_uint32()
        rc = self.lib.freenect_sync_get_depth(ctypes.byref(buf), ctypes.byref(ts), index, FREENECT_DEPTH_11BIT)
        if rc != 0 or not buf.value:
            raise OSError(f"freenect_sync_get_depth failed (rc={rc}): is a Kinect connected?")
        arr = np.ctypeslib.as_array(ctypes.cast(buf, ctypes.POINTER(ctypes.c_uint16)), shape=(H, W)).copy()
        return arr, ts.value

    def get_video(self, index: int = 0) -> tuple[np.ndarray, int]:
        buf, ts = ctypes.c_void_p(), ctypes.c_uint32()
        rc = self.lib.freenect_sync_get_video(ctypes.byref(buf), ctypes.byref(ts), index, FREENECT_VIDEO_RGB)
        if rc != 0 or not buf.value:
            raise OSError(f"freenect_sync_get_video failed (rc={rc})")
        arr = np.ctypeslib.as_array(ctypes.cast(buf, ctypes.POINTER(ctypes.c_uint8)), shape=(H, W, 3)).copy()
        return arr, ts.value

    def stop(self) -> None:
        self.lib.freenect_sync_stop()


def _call_with_timeout(fn, timeout: float):
    box: dict = {}

    def run():
        try:
            box["value"] = fn()
        except BaseException as e:  # noqa: BLE001 - handed to the caller's thread
            box["error"] = e

    t = threading.Thread(target=run, daemon=True)
    t.start()
    t.join(timeout)
    if t.is_alive():
        return None
    if "error" in box:
        raise box["error"]
    return box["value"]


def _reader_main(conn, fakenect, index: int, color: bool, timeout: float, pair_tolerance: int) -> None:
    """Driver process: read depth (and the colour frame of the same timestamp) and send them on.

    The driver lives in its own process so that a hung or crashing driver (fakenect blocks for
    ever at the end of a dump, and aborts on interpreter exit) cannot take the tracker with it.
    """
    try:
        drv = FreenectSync(fakenect)
        videos: dict[int, np.ndarray] = {}
        while True:
            got = _call_with_timeout(lambda: drv.get_depth(index), timeout)
            if got is None:
                conn.send(("end", f"no depth frame within {timeout:.1f} s"))
                return
            raw, ts = got
            rgb = None
            if color:
                for _ in range(3):  # the video stream may run a frame ahead or behind
                    if videos and max(videos) >= ts:
                        break
                    vid = _call_with_timeout(lambda: drv.get_video(index), timeout)
                    if vid is None:
                        break
                    videos[vid[1]] = vid[0]
                if videos:
                    best = min(videos, key=lambda t: abs(t - ts))
                    if abs(best - ts) <= pair_tolerance:
                        rgb = videos[best]
                videos = {t: v for t, v in videos.items() if t >= ts}
            conn.send(("frame", raw, rgb, ts))
    except Exception as e:  # noqa: BLE001 - reported to the parent, which raises it
        conn.send(("error", f"{type(e).__name__}: {e}"))
    finally:
        conn.close()
        os._exit(0)  # skip the driver's own teardown, which can block or abort


class KinectSource:
    """Frames from a Kinect v1 (or a fakenect dump): depth from 11-bit disparity, colour optional.

    The driver runs in a child process (see ``_reader_main``). ``registered``: whether the RGB
    images are already registered to depth (true for dumps that ``write_fakenect_dump`` makes); if
    not, they are registered with the Kinect v1's default calibration. ``timeout``: seconds to wait
    for a frame before the stream counts as ended. Colour is paired with depth by timestamp; a
    depth frame without a colour frame within ``pair_tolerance`` timestamp units comes without colour.
    """

    def __init__(self, frames: int | None = None, index: int = 0, timeout: float = 3.0,
                 fakenect: str | None = None, color: bool = True, registered: bool | None = None,
                 pair_tolerance: int = 16000) -> None:
        if fakenect is not None and not (Path(fakenect) / "INDEX.txt").is_file():
            raise InputError(f"fakenect dump directory has no INDEX.txt: {fakenect}")
        if _find("libfreenect_sync.so.0.5") is None:
            raise InputError("libfreenect_sync.so.0.5 not found: install Debian's libfreenect0.5")
        self.frames = frames
        self.index = index
        self.timeout = timeout
        self.fakenect = str(fakenect) if fakenect is not None else None
        self.color = color
        self.pair_tolerance = pair_tolerance
        self.registered = (fakenect is not None) if registered is None else registered
        self.sensor = DisparityModel()
        self.intrinsics = KINECT_V1

    def __iter__(self) -> Iterator[Frame]:
        import multiprocessing as mp

        ctx = mp.get_context("spawn")
        parent, child = ctx.Pipe(duplex=False)
        proc = ctx.Process(target=_reader_main, args=(child, self.fakenect, self.index, self.color,
                                                      self.timeout, self.pair_tolerance), daemon=True)
        proc.start()
        child.close()
        n = 0
        try:
            while self.frames is None or n < self.frames:
                # The child needs a moment to start (imports) before its first frame.
                if not parent.poll(self.timeout * 2 + (10.0 if n == 0 else 0.0)):
                    log.info("kinect: no frame from the driver process: end of stream after %d frames", n)
                    return
                try:
                    msg = parent.recv()
                except EOFError:
                    return
                if msg[0] == "end":
                    log.info("kinect: %s: end of stream after %d frames", msg[1], n)
                    return
                if msg[0] == "error":
                    raise OSError(f"kinect driver: {msg[1]}")
                _, raw, rgb, ts = msg
                depth = self.sensor.raw_to_depth(raw).astype(np.float32)
                if rgb is not None and not self.registered:
                    rgb = register_color_to_depth(depth, KINECT_V1, rgb, KINECT_V1_COLOR, KINECT_V1_DEPTH_TO_COLOR)
                yield Frame(n, depth, self.intrinsics, rgb, int(ts) * 1000, None, {"raw": raw, "timestamp": ts,
                                                                     "disparity_ab": (self.sensor.a, self.sensor.b)})
                n += 1
        finally:
            if proc.is_alive():
                proc.kill()
            proc.join(timeout=2.0)
            parent.close()


def write_fakenect_dump(frames: Iterable[Frame], out: str | Path, rate_hz: float = 30.0,
                        tail_frames: int = 0) -> int:
    """Write frames as a fakenect dump directory (INDEX.txt, PGM raw depth, PPM RGB); returns the count.

    Depth is written as Kinect 11-bit raw disparity: the frame's own raw data when it has it
    (synthetic frames do), else converted from metres with the Kinect v1 calibration.
    ``tail_frames`` repeats the last frame so that a reader can ask for a few more without blocking.
    """
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    sensor = DisparityModel()
    names: list[str] = []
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
        t = 1.0 + i / rate_hz
        ts = int(i * (1e6 / rate_hz)) & 0xFFFFFFFF  # microseconds
        dname = f"d-{t:.6f}-{ts}-depth.pgm"
        with open(out / dname, "wb") as f:
            f.write(f"P5 {W} {H} 65535\n".encode())
            f.write(np.asarray(raw, dtype="<u2").tobytes())
        names.append(dname)
        if fr.color is not None:
            rname = f"r-{t + 0.001:.6f}-{ts}-rgb.ppm"
            with open(out / rname, "wb") as f:
                f.write(f"P6 {W} {H} 255\n".encode())
                f.write(np.ascontiguousarray(fr.color, dtype=np.uint8).tobytes())
            names.append(rname)
    (out / "INDEX.txt").write_text("\n".join(names) + "\n")
    return len(frames)
