"""A live camera's frames as they come, newest first: a reader thread takes every frame the source
produces and keeps only the latest, so a pipeline that falls behind works on the newest frame
instead of a queue of old ones, and counts the frames it never saw. (A live camera is paced by the
camera itself: pacing it again would only add waiting.)"""
from __future__ import annotations

import threading
import time
from typing import Iterator

from tracker.frame import Frame


class NewestFrames:
    """Iterate ``source`` through a one-frame mailbox; ``skipped`` counts frames overwritten before
    the consumer took them. Each frame's ``arrival_ns`` is set when the reader received it."""

    def __init__(self, source, stop=None) -> None:
        """``stop`` (a threading.Event): the consumer's iteration ends soon after it is set, even
        while the camera sends nothing."""
        self.source = source
        self._consumer_stop = stop
        self.intrinsics = getattr(source, "intrinsics", None)
        self.skipped = 0
        self._cv = threading.Condition()
        self._latest: Frame | None = None
        self._done = False
        self._error: BaseException | None = None
        self._stop = threading.Event()

    def _read(self) -> None:
        try:
            for fr in self.source:
                if not fr.arrival_ns:
                    fr.arrival_ns = time.time_ns()
                with self._cv:
                    if self._latest is not None:
                        self.skipped += 1
                    self._latest = fr
                    self._cv.notify()
                if self._stop.is_set():
                    break
        except BaseException as e:  # noqa: BLE001 - handed to the consumer
            self._error = e
        finally:
            with self._cv:
                self._done = True
                self._cv.notify()

    def __iter__(self) -> Iterator[Frame]:
        reader = self._reader = threading.Thread(target=self._read, name="newest-frames", daemon=True)
        reader.start()
        try:
            while True:
                with self._cv:
                    while self._latest is None and not self._done and not self._stopping():
                        self._cv.wait(0.05)
                    fr, self._latest = self._latest, None
                    if fr is None:
                        if self._error is not None:
                            raise self._error
                        return
                yield fr
        finally:
            self.close()

    def _stopping(self) -> bool:
        return self._consumer_stop is not None and self._consumer_stop.is_set()

    def close(self, timeout_s: float = 1.0) -> None:
        """Stop reading: the source is closed when it can be (a Kinect's driver process is killed,
        which ends its stream) and the reader thread is given ``timeout_s`` to end. Idempotent."""
        self._stop.set()
        close = getattr(self.source, "close", None)
        if callable(close):
            try:
                close()
            except Exception:  # noqa: BLE001 - closing must not raise on the way out
                pass
        reader = getattr(self, "_reader", None)
        if reader is not None and reader is not threading.current_thread():
            reader.join(timeout=timeout_s)
