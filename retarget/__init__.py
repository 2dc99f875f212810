"""Robot side: URDF hands through Pinocchio, robot synergies, the human-to-robot mapping."""

import tracker as _tracker  # noqa: F401 - first: its BLAS set-up must precede numpy's import
