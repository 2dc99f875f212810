"""The application: the teleop command line (messages, Zenoh bus, MCAP logs and the pipeline to come)."""
