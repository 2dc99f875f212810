"""Human side: depth frames to hand state.

Sub-packages, one job each (imports run downwards only):

- ``tracker.model``: the hand model (kinematics, shape, surface, named postures, grasp corpus);
- ``tracker.fit``: segmentation, correspondences, energies, solver, synergies, ``HandTracker``, evaluation;
- ``tracker.sources``: sensors and frame sources (Kinect, frames directories, camera process, pacing);
- ``tracker.sim``: the synthetic world (renderer, sensor noise, scripted and real motion).

The core (``model``, ``fit`` and the shared modules here: ``frame``, ``camera``, ``hand_state``,
``errors``, ``paths``, ``stats``) never imports ``sources`` or ``sim``; nothing in ``tracker`` imports
``retarget`` or ``teleop``.
"""

import os as _os
import sys as _sys

# The one BLAS set-up of the project (``teleop`` imports this package first). The per-frame linear
# algebra is tiny (28 x 28 systems): BLAS threads only cost wake-up time (tracker at 30 Hz: 5.9 vs
# 7.1 ms median with them). The variables take effect when numpy is not imported yet; where it is (a
# script that imports numpy first: the benchmarks did, and ran with a second BLAS thread that took
# a third of a core), its BLAS is limited now, by threadpoolctl, unless the user set the variable.
_blas_set_by_user = "OPENBLAS_NUM_THREADS" in _os.environ
_os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
_os.environ.setdefault("OMP_NUM_THREADS", "1")
if "numpy" in _sys.modules and not _blas_set_by_user:
    from threadpoolctl import threadpool_limits as _threadpool_limits

    _threadpool_limits(limits=1, user_api="blas")

# Compiled kernels in a cache folder per version of the sources (numba's own cache misses edits of
# helpers that a kernel of another file compiles in: tracker/numba_cache.py).
from tracker import numba_cache as _numba_cache  # noqa: E402

_numba_cache.configure()
