"""Motion-capture sources and the pose injector (no control, no global state reaches agents)."""
