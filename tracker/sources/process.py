"""A frame source run in its own process (as a camera driver would be), frames handed over through a
ring of shared-memory slots."""
from __future__ import annotations

import time
from typing import Iterator

import numpy as np

from tracker.errors import InputError
from tracker.frame import Frame
from tracker.sources import registry


def _slot_arrays(shm, slots: int, H: int, W: int):
    """The shared-memory ring's views: depth (float32 m), colour (uint8 RGB), raw sensor image (uint16)."""
    depth = np.ndarray((slots, H, W), dtype=np.float32, buffer=shm.buf)
    color = np.ndarray((slots, H, W, 3), dtype=np.uint8, buffer=shm.buf, offset=depth.nbytes)
    raw = np.ndarray((slots, H, W), dtype=np.uint16, buffer=shm.buf, offset=depth.nbytes + color.nbytes)
    return depth, color, raw


def _source_process_main(spec: str, schemes: dict, shm_name: str, slots: int, shape: tuple, ready, free, stop,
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

    registry.install(schemes)  # the parent's schemes (e.g. teleop's .mcap), openers by reference
    shm = shared_memory.SharedMemory(name=shm_name)
    H, W = shape
    depth, color, raw = _slot_arrays(shm, slots, H, W)
    try:
        for fr in registry.open_source(spec):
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
            ready.put((slot, fr.index, fr.intrinsics, (has_color, has_raw), (fr.t_ns, fr.host_capture_ns, fr.clock),
                       fr.groundtruth, fr.meta))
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
                                 args=(spec, registry.schemes(), self._shm.name, slots, shape, self._ready, self._free, self._stop,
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
                slot, index, intr, (has_color, has_raw), (t_ns, host_capture_ns, clock), gt, meta = item
                depth = self._depth[slot].copy()
                color = self._color[slot].copy() if has_color else None
                if has_raw:
                    meta["raw"] = self._raw[slot].copy()
                self._free.put(slot)
                yield Frame(index, depth, intr, color, t_ns, gt, meta, host_capture_ns, clock, time.time_ns())
        finally:
            self.close()

    def close(self, timeout_s: float = 1.0) -> None:
        """Stop the camera process (killed when it does not end within ``timeout_s``) and release
        the shared memory; idempotent. Iterating to the end closes it too."""
        if getattr(self, "_closed", False):
            return
        self._closed = True
        self._stop.set()
        self._proc.join(timeout=timeout_s)
        if self._proc.is_alive():
            self._proc.kill()
            self._proc.join(timeout=1.0)
        del self._depth, self._color, self._raw  # views must go before the mapping closes
        self._shm.close()
        try:
            self._shm.unlink()
        except FileNotFoundError:
            pass
