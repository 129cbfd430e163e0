"""Thin command-line entry points: parse flags, build a frozen config, call the library, report."""
