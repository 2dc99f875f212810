"""The fit: segmentation, correspondences, energy terms, the damped least-squares solver, Horn's
initialisation, synergies, the per-sequence ``HandTracker`` with its monitor, and evaluation."""

#: frames every run; gestures, then the real human motion; the hand leaves the view twice.
BENCHMARK_SPEC = "synthetic:frames=330,seed=0,motion=mixed,exit_every=120,exit_frames=10"
