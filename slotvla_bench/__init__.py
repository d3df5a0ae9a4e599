"""Benchmarks of SlotVLA Serve: scripts run as `python -m benchmarks.NAME` or `python benchmarks/NAME.py`."""
