# Charter: The command line and its plots: argument parsing, tables, JSON, one line per error.
"""The commands."""
