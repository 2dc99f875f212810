"""The tracker over a whole source, offline: the hand-state file of the DESIGN.md contract (one JSON
object per frame, keypoints in the source's camera frame), with optional PNG overlays."""
from __future__ import annotations

import json
import logging
from pathlib import Path
from typing import Callable, Iterable

from tracker.fit.tracker import HandTracker
from tracker.frame import Frame

log = logging.getLogger(__name__)


def track_to_file(frames: Iterable[Frame], tracker: HandTracker, out: str | Path, max_frames: int | None = None,
                  overlay_dir: str | Path | None = None, overlay_every: int = 10,
                  progress: Callable | None = None) -> dict[str, int]:
    """Track every frame (the first ``max_frames``), write the states to ``out`` (.jsonl) and, every
    ``overlay_every`` frames, the fitted model over the depth image to ``overlay_dir``; returns the
    count of each status."""
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    counts: dict[str, int] = {}
    with open(out, "w") as fh:
        for k, fr in enumerate(frames):
            if max_frames is not None and k >= max_frames:
                break
            st = tracker.step(fr)
            counts[st.status] = counts.get(st.status, 0) + 1
            fh.write(json.dumps(st.to_json()) + "\n")
            if overlay_dir and st.theta is not None and k % overlay_every == 0:
                from tracker.preview import model_overlay, save_png

                save_png(Path(overlay_dir) / f"{fr.index:06d}.png", model_overlay(fr, tracker.model, st.theta))
            if progress:
                progress()
    log.info("wrote %s: %s", out, counts)
    return counts
