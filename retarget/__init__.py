"""Robot side: URDF hands through Pinocchio, robot synergies, the human-to-robot mapping."""
