"""The fit: segmentation, correspondences, energy terms, the damped least-squares solver, Horn's
initialisation, synergies, the per-sequence ``HandTracker`` with its monitor, and evaluation."""
