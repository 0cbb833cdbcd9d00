"""Command-line tools: simulate, calibrate, review, play."""
