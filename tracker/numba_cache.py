"""Where numba keeps the compiled kernels: a folder per version of the project's sources.

numba's own cache (``cache=True``, beside each source file) watches only the file that defines a
kernel. A kernel that compiles in a helper from another file (rigid_icp.py's ICP calls
correspondences.py's matching and horn.py's fit; energies.py's collision term calls segments.py;
the held-out renderer calls kinect_noise.py) keeps the helper's old machine code after the helper
is edited, until its own file changes. Measured: a checkout's benchmark gave 13.6 mm on the
held-out test motion where a fresh clone gives 17.6 mm. So the cache lives under
``tracker.paths.cache_dir()/numba/<digest>``, the digest over the sources of the project's packages
(tracker, retarget, teleop): any edit compiles afresh, and unchanged sources reuse their kernels.
A ``NUMBA_CACHE_DIR`` set by the user is left as it is; otherwise it is set (so that numba's
reloads of its configuration keep the folder, and child processes use it without hashing again).
"""
from __future__ import annotations

import hashlib
import logging
import os
import shutil
from pathlib import Path

log = logging.getLogger(__name__)

PACKAGES = ("tracker", "retarget", "teleop")  # the project's packages beside this one
KEEP = 4  # cache folders kept (the most recently used): a few checkouts or branches side by side


def sources_digest(root: Path, packages: tuple = PACKAGES) -> str:
    """A digest (16 hex digits) of the contents of every .py file of ``packages`` under ``root``."""
    h = hashlib.sha1()
    for pkg in packages:
        base = root / pkg
        if not base.is_dir():
            continue
        for p in sorted(base.rglob("*.py")):
            h.update(str(p.relative_to(root)).encode())
            h.update(p.read_bytes())
    return h.hexdigest()[:16]


def configure(cache_root: Path | None = None) -> Path | None:
    """Point numba's cache at the folder of this version of the sources: through
    ``NUMBA_CACHE_DIR`` (numba reads it when it is imported, and again whenever it reloads its
    configuration; child processes inherit it), and numba's configuration itself when numba is
    already imported. Before any kernel is defined: numba reads the setting when a ``cache=True``
    kernel is decorated. Returns the folder, or None when ``NUMBA_CACHE_DIR`` is set already
    (the user's choice, or a parent process's) or no folder can be made."""
    import sys

    if os.environ.get("NUMBA_CACHE_DIR"):
        return None
    from tracker.paths import cache_dir

    root = Path(__file__).resolve().parent.parent
    base = (cache_root or cache_dir()) / "numba"
    folder = base / sources_digest(root)
    try:
        folder.mkdir(parents=True, exist_ok=True)
        os.utime(folder)  # most recently used
        _prune(base, folder)
    except OSError as e:
        log.warning("numba cache folder %s not usable (%s): numba caches beside the sources, where an "
                    "edit of a helper in another file than its kernel is not noticed", folder, e)
        return None
    os.environ["NUMBA_CACHE_DIR"] = str(folder)
    if "numba" in sys.modules:
        sys.modules["numba"].config.CACHE_DIR = str(folder)
    return folder


def _prune(base: Path, current: Path) -> None:
    """Remove all but the ``KEEP`` most recently used cache folders."""
    folders = sorted((p for p in base.iterdir() if p.is_dir() and p != current),
                     key=lambda p: p.stat().st_mtime, reverse=True)
    for p in folders[KEEP - 1:]:
        shutil.rmtree(p, ignore_errors=True)
