"""Frame sources by spec string, looked up in a registry of schemes.

A scheme is a name (``synthetic``, ``kinect``) or a file suffix (``.mcap``) and an opener
``opener(spec, **overrides) -> FrameSource``. The tracker's own schemes are registered here; a
higher layer adds its own (``teleop`` registers ``.mcap`` recordings) with ``register_source``, so
that no module of ``tracker`` names a package above it. A spec that matches no scheme is a frames
directory. Openers are module-level functions: ``SourceProcess`` carries the registry into its
child process by reference.
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Callable

from tracker.errors import InputError


@dataclass(frozen=True)
class SourceScheme:
    """``name`` matches ``name`` and ``name:options``; ``suffix`` matches specs that end in it."""

    name: str
    opener: Callable
    suffix: str | None = None

    def matches(self, spec: str) -> bool:
        if self.suffix is not None:
            return spec.endswith(self.suffix)
        return spec == self.name or spec.startswith(self.name + ":")


def _open_kinect(spec: str, **overrides):
    from tracker.sources.kinect import KinectSource

    opts = parse_spec_options(spec, {"frames": int, "index": int, "timeout": float, "fakenect": str, "camera": str})
    opts.update(overrides)
    return KinectSource(**opts)


def _open_synthetic(spec: str, **overrides):
    from tracker.sim.source import open_synthetic

    return open_synthetic(spec, **overrides)


def _open_realsense(spec: str, **overrides):
    from tracker.sources.realsense import open_realsense

    return open_realsense(spec, **overrides)


def _open_heldout(spec: str, **overrides):
    from tracker.sim.heldout import open_heldout

    return open_heldout(spec, **overrides)


_BUILTIN = (SourceScheme("synthetic", _open_synthetic), SourceScheme("kinect", _open_kinect),
            SourceScheme("realsense", _open_realsense),
            SourceScheme("heldout", _open_heldout), SourceScheme("heldout_motion", _open_heldout),
            SourceScheme("heldout_gestures", _open_heldout), SourceScheme("heldout_scenes", _open_heldout))
_SCHEMES: dict[str, SourceScheme] = {s.name: s for s in _BUILTIN}


def register_source(name: str, opener: Callable, suffix: str | None = None) -> None:
    """Add (or replace) a scheme; ``opener`` must be a module-level function."""
    import pickle

    if not callable(opener):
        raise TypeError(f"frame source scheme '{name}': opener must be callable")
    try:  # SourceProcess carries the registry into its child: a lambda would break every spec there
        pickle.dumps(opener)
    except (pickle.PicklingError, AttributeError, TypeError) as e:
        raise TypeError(f"frame source scheme '{name}': the opener must be a module-level function ({e})") from e
    _SCHEMES[name] = SourceScheme(name, opener, suffix)


def schemes() -> dict[str, SourceScheme]:
    """The registered schemes (a copy)."""
    return dict(_SCHEMES)


def install(extra: dict[str, SourceScheme]) -> None:
    """Register the given schemes (a child process takes over its parent's registry)."""
    _SCHEMES.update(extra)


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


def open_source(spec: str, **overrides):
    """Open a frame source by spec: a registered scheme (``synthetic[:...]``, ``kinect[:...]``,
    ``realsense[:...]``, the
    held-out suites ``heldout[:suite=motion|gestures|scenes,split=dev|test,...]``, and
    what higher layers add, e.g. ``*.mcap``) or else a frames directory path."""
    for scheme in _SCHEMES.values():
        if scheme.matches(spec):
            return scheme.opener(spec, **overrides)
    from tracker.sources.frames_dir import FramesDirSource

    return FramesDirSource(Path(spec), **overrides)
