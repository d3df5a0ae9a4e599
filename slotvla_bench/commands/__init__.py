"""The `slotvla bench` and `slotvla eval-bench` subcommands (registered in `slotvla/cli.py`)."""
