"""Frame sources: sensors (Kinect v1 through libfreenect), frames directories, the camera process,
pacing, and the registry of source specs (``open_source``)."""

from tracker.sources.registry import open_source, register_source

__all__ = ["open_source", "register_source"]
