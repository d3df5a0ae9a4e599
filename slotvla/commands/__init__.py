"""Subcommands of `slotvla` that live in the model library (see slotvla.cli)."""
