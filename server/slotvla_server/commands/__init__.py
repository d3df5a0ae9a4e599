"""`slotvla serve` and `slotvla bench` (registered in slotvla/cli.py); standard library at top level."""
