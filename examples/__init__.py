"""Worked examples run by tests/examples (see docs/own-system.md)."""
