"""Application layer: config, CLI, runner, logs, plots (I/O lives here)."""
