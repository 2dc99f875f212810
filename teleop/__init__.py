"""The application: the teleop command line (messages, Zenoh bus, MCAP logs and the pipeline to come)."""

import os as _os

# The per-frame linear algebra is tiny (28 x 28 systems): BLAS threads only cost wake-up time
# (tracker at 30 Hz: 5.9 vs 7.1 ms median with them). Takes effect when numpy is not imported yet.
_os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
_os.environ.setdefault("OMP_NUM_THREADS", "1")
