"""Human side: depth frames to hand state (hand model, mesh, camera, segmentation, sources)."""
