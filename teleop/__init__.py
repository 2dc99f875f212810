"""The application: the teleop command line, the pipeline and its robot bridge, the Zenoh bus, MCAP
session logs, replay and latency tests.

Importing it registers session recordings (``*.mcap``) as a frame source scheme of
``tracker.sources.open_source``.
"""

import tracker as _tracker  # noqa: F401 - first: its BLAS set-up must precede numpy's import
from tracker.sources.registry import register_source as _register_source


def _open_mcap(spec: str, **overrides):
    """The ``*.mcap`` scheme: a session recording written by ``teleop.recorder``."""
    from teleop.replay import McapSource

    return McapSource(spec, **overrides)


_register_source("mcap", _open_mcap, suffix=".mcap")
