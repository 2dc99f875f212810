"""Where the project's optional third-party data lives (``../shared`` beside the checkout)."""
from __future__ import annotations

import os
from pathlib import Path

REPO_ROOT = Path(__file__).resolve().parents[1]


def shared_dir() -> Path:
    """The shared data folder: $TELEOP_SHARED_DIR, else ``../shared`` beside the repository."""
    env = os.environ.get("TELEOP_SHARED_DIR")
    return Path(env) if env else (REPO_ROOT.parent / "shared").resolve()


def cache_dir() -> Path:
    """Where derived data is cached (fitted real postures, retargeting maps): $XDG_CACHE_HOME or
    ~/.cache, under synergy-teleop/."""
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "synergy-teleop"


def shared_path(*parts: str) -> Path:
    return shared_dir().joinpath(*parts)
