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
# a third of a core), the loaded BLAS is limited to one thread now, by threadpoolctl, for the rest
# of the process, unless the user set a thread count of their own.
_THREAD_VARIABLES = ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS", "BLIS_NUM_THREADS")
_threads_set_by_user = any(v in _os.environ for v in _THREAD_VARIABLES)
_os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
_os.environ.setdefault("OMP_NUM_THREADS", "1")
if "numpy" in _sys.modules and not _threads_set_by_user:
    try:
        from threadpoolctl import threadpool_limits as _threadpool_limits
    except ImportError:  # an install without the dependencies: the variables above are all there is
        import logging as _logging

        _logging.getLogger(__name__).warning(
            "numpy was imported before tracker and threadpoolctl is missing: its BLAS may run several threads "
            "(import tracker first, or set OPENBLAS_NUM_THREADS=1)")
    else:
        _threadpool_limits(limits=1, user_api="blas")

# Compiled kernels in a cache folder per version of the sources (numba's own cache misses edits of
# helpers that a kernel of another file compiles in: tracker/numba_cache.py).
from tracker import numba_cache as _numba_cache  # noqa: E402

_numba_cache.configure()
