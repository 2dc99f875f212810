"""The hand model: kinematics (28 parameters), shape, surface mesh, named postures and the grasp corpus."""
