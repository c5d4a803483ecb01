"""Subcommands of the egolake CLI, one module each."""
