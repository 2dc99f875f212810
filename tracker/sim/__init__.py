"""The synthetic world, for tests, benchmarks and the demo: scene renderer, Kinect sensor model,
scripted and real motion, the synthetic frame source. The tracker's core never imports it."""
