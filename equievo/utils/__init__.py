"""Pipeline utilities: checkpoints, configuration, loggers and per-iteration metrics."""
